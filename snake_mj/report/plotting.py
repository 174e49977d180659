"""Matplotlib helpers shared by the paper reproduction and the report (Agg backend, no display)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from snake_mj.studies.store import atomic_output  # noqa: E402

WHEEL_COLORS = ("tab:red", "tab:blue", "tab:green")
#: Styles that tell the (at most five) curves of one panel apart: colour and marker both differ.
CURVE_STYLES = (("tab:blue", "o"), ("tab:orange", "s"), ("tab:green", "^"), ("tab:red", "D"), ("tab:purple", "v"))


def save(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` (format from its suffix) atomically: a temp file beside it renamed over it, so
    a killed or failed save leaves the old figure (or none), never a truncated one; the figure is closed."""
    path = Path(path)
    try:
        if fig.get_layout_engine() is None:  # a figure made with layout="constrained" (a legend outside) keeps it
            fig.tight_layout()
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".").lower() or "png")
    finally:
        plt.close(fig)
    return path


def legend_below(ax, **kw) -> None:
    """The axes' legend under it, outside the plotting area (off the data; save's tight layout makes room)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**{"fontsize": 7, "loc": "upper center", "bbox_to_anchor": (0.5, -0.16), "frameon": False, **kw})


def subplots(*args, **kw):
    return plt.subplots(*args, **kw)


def plot_floquet(ax, rows: list[dict], key: str = "omega") -> None:
    """|Floquet multipliers| against ``key`` on a matplotlib axes, from sweep rows.

    Each row needs ``key`` and ``floquet`` (a list as in PeriodicResult.info, or its JSON text);
    rows without multipliers are skipped. The unit circle |mu| = 1 is drawn as the stability border.
    """
    xs, ys = [], []
    for r in rows:
        mu = r.get("floquet")
        if isinstance(mu, str):
            mu = json.loads(mu) if mu.strip() else None
        if not mu:
            continue
        for m in mu:
            xs.append(float(r[key]))
            ys.append(math.hypot(*m) if isinstance(m, list) else abs(m))
    ax.plot(xs, ys, ".", ms=3, color="C0", label=r"$|\mu_j|$")
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="stability border")
    ax.set_xlabel(r"$\omega$ [rad/s]" if key == "omega" else key)
    ax.set_ylabel(r"$|\mu|$ (Floquet multipliers)")
    ax.set_ylim(bottom=0.0)
