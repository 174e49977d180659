"""Heat maps of a two-parameter map (snake map): Delta d, mean speed, d_p with the reversal contour,
slip % per wheel, how many wheels slip, the dominant Floquet multiplier; regime boundaries on each.

Failed and non-converged points are left blank (white) and counted in the title, never interpolated.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib
import numpy as np

from snake_mj.report.plotting import save, subplots
from snake_mj.studies.params import axis_label


def _num(v) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x if math.isfinite(x) else math.nan


def _ok(r: dict) -> bool:
    return str(r.get("converged")) == "True" and not r.get("error")


def _dominant_multiplier(r: dict) -> float:
    try:
        mus = json.loads(r.get("floquet") or "null")
    except ValueError:
        return math.nan
    if not mus:
        return math.nan
    return max(abs(complex(*m)) if isinstance(m, list) else abs(float(m)) for m in mus)


def map_fields(rows: list[dict], x: str, y: str) -> dict:
    """Grid axes and the per-point fields (NaN where a point failed) as 2-D arrays [y, x]."""
    xs = sorted({_num(r[x]) for r in rows})
    ys = sorted({_num(r[y]) for r in rows})
    ix, iy = {v: i for i, v in enumerate(xs)}, {v: i for i, v in enumerate(ys)}
    wheels = sorted(int(k.rsplit("_", 1)[1]) for k in rows[0] if k.startswith("slip_percent_"))
    names = ["delta_d_over_l", "mean_speed", "d_p_over_l"] + [f"slip_percent_{i}" for i in wheels]
    f = {k: np.full((len(ys), len(xs)), np.nan) for k in names + ["slipping_wheels", "floquet_max"]}
    failed = 0
    for r in rows:
        j, i = iy[_num(r[y])], ix[_num(r[x])]
        if not _ok(r):
            failed += 1
            continue
        for k in names:
            f[k][j, i] = _num(r.get(k))
        slips = [_num(r.get(f"slip_percent_{w}")) for w in wheels]  # NaN: a wheel a soft engine cannot resolve
        f["slipping_wheels"][j, i] = math.nan if any(math.isnan(v) for v in slips) else sum(v > 0 for v in slips)
        f["floquet_max"][j, i] = _dominant_multiplier(r)
    return {"x": np.array(xs), "y": np.array(ys), "fields": f, "failed": failed, "wheels": wheels}


def _boundaries(ax, m: dict) -> None:
    """Regime boundaries: slip onset (some wheel slips), all wheels slip, reversal of net motion (d_p = 0)."""
    X, Y = np.meshgrid(m["x"], m["y"])
    f, n = m["fields"], len(m["wheels"])
    if min(X.shape) < 2:
        return
    for field, level, style, label in ((f["slipping_wheels"], 0.5, "w--", "slip onset"),
                                       (f["slipping_wheels"], n - 0.5, "w:", "all wheels slip"),
                                       (f["d_p_over_l"], 0.0, "k-", "reversal d_p = 0")):
        if np.all(np.isnan(field)) or not (np.nanmin(field) < level < np.nanmax(field)):
            continue
        cs = ax.contour(X, Y, field, levels=[level], colors=style[0], linestyles=style[1:] or "-", linewidths=1.2)
        cs.set_label(label)


def map_figures(rows: list[dict], x: str, y: str, out_dir: Path, title: str = "") -> list[Path]:
    """Write the map's figures into out_dir; returns their paths."""
    m = map_fields(rows, x, y)
    f, paths = m["fields"], []
    note = f" ({m['failed']} failed or not converged: blank)" if m["failed"] else ""
    panels = [("delta_d_over_l", "Delta d / l", "viridis"), ("mean_speed", "mean speed [m/s]", "viridis"),
              ("d_p_over_l", "d_p / l (black: reversal d_p = 0)", "RdBu_r"),
              ("slipping_wheels", "wheels that slip", "magma"), ("floquet_max", "max |Floquet multiplier|", "cividis")]
    slip = [(f"slip_percent_{w}", f"slip % of wheel {w}", "inferno") for w in m["wheels"]]
    for name, group in (("map_metrics.png", panels), ("map_slip.png", slip)):
        cols = min(3, len(group))
        rows_n = math.ceil(len(group) / cols)
        fig, axs = subplots(rows_n, cols, figsize=(5 * cols, 4 * rows_n), squeeze=False)
        for ax, (key, label, cmap) in zip(axs.flat, group):
            z = f[key]
            kw = {}
            if key == "d_p_over_l" and not np.all(np.isnan(z)):
                lim = np.nanmax(np.abs(z)) or 1.0
                kw = {"vmin": -lim, "vmax": lim}
            if key == "slipping_wheels":  # a count: one colour per number of wheels, a tick at each
                n = len(m["wheels"])
                kw = {"cmap": matplotlib.colormaps[cmap].resampled(n + 1), "vmin": -0.5, "vmax": n + 0.5}
            pc = ax.pcolormesh(m["x"], m["y"], np.ma.masked_invalid(z), shading="nearest", **({"cmap": cmap} | kw))
            bar = fig.colorbar(pc, ax=ax)
            if key == "slipping_wheels":
                bar.set_ticks(range(len(m["wheels"]) + 1))
            _boundaries(ax, m)
            ax.set(xlabel=axis_label(x), ylabel=axis_label(y), title=label)
        for ax in list(axs.flat)[len(group):]:
            ax.set_visible(False)
        fig.suptitle(f"{title}{note}; dashed: slip onset, dotted: all wheels slip")
        paths.append(save(fig, Path(out_dir) / name))
    return paths
