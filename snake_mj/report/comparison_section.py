"""The report's comparison of the two engines gait by gait and its disagreement section: the sweep figures with the
hybrid model's curve and MuJoCo's points, the agreement and frequency tables, the difference figure, and the prose
on where and why the engines disagree (issue 20, item 8: every claim of the section in one module; build.py only
runs the stages and assembles the document)."""

from __future__ import annotations

import statistics
from pathlib import Path

import numpy as np

from analytic.robot import RobotParams
from snake_mj.report.document import Document, esc
from snake_mj.report.plotting import WHEEL_COLORS, save, subplots
from snake_mj.studies.compare import row_to_result
from snake_mj.studies.frequencies import FREQUENCY_KEYS, FREQUENCY_LABELS, frequency_xtol


def _dense(paper_dir: Path, gait: str, key: str) -> list[dict]:
    """The paper reproduction's dense sweep of ``gait`` over ``key`` (the overlays' analytic curve), in parameter
    order. Read through the results store (sweep.read_rows): a row that is cut short, edited after it was written
    or holds a value no engine writes is not drawn; the next run of that sweep sets it aside and recomputes it."""
    from snake_mj.studies.sweep import read_rows

    path = paper_dir / "sweeps" / f"analytic_{gait}.csv"
    if not path.exists():
        return []
    rows = read_rows(path, key)
    return [row_to_result(rows[k], key) for k in sorted(rows)]


#: |Delta theta| [rad] or |kappa| below which a hybrid-model curve is zero to round-off (a gait symmetric about
#: phi = 0 turns by exactly nothing: the ellipse's is ~1e-14).
SYMMETRY_ZERO = 1e-8


def _zero_by_symmetry(rows: list[dict], col: str) -> bool:
    vals = [r.get(col) for r in rows if r.get(col) is not None and not r.get("error")]
    return bool(vals) and max(abs(float(v)) for v in vals) < SYMMETRY_ZERO


def overlay_figure(cmp: dict, dense: list[dict], path: Path) -> Path:
    """Analytic curve (dense sweep) with MuJoCo points overlaid, panel per metric (Figs. 9 / 11 / 12)."""
    param = cmp["param"]
    amplitude = param == "beta"
    cols = [("slip", "slip time [%]"), ("delta_d_over_l", "Delta d / l"), ("mean_speed", "mean speed [m/s]"),
            ("kappa", "kappa"), ("d_p_over_l", "d_p / l"), ("delta_theta", "Delta theta [rad]")]
    fig, axs = subplots(2, 3, figsize=(14, 8.3), layout="constrained")
    axs = axs.ravel()
    pts = cmp["points"]
    for ax, (col, label) in zip(axs, cols):
        if col == "slip":
            for i in range(3):
                if dense:
                    ax.plot([r[param] for r in dense], [r["slip_percent"][i] for r in dense], "-",
                            color=WHEEL_COLORS[i], label=f"hybrid wheel {i}")
                mj = [p for p in pts if not p["mujoco"]["error"]]  # a wheel MuJoCo cannot resolve: no circle
                ax.plot([p[param] for p in mj], [_nan(p["mujoco"]["slip_percent"][i]) for p in mj], "o",
                        mfc="none", color=WHEEL_COLORS[i], label=f"MuJoCo wheel {i}")
        elif col in ("kappa", "delta_theta") and _zero_by_symmetry(dense or [p["analytic"] for p in pts], col):
            # a symmetric gait turns by nothing: plotting 1e-14 round-off would make MuJoCo's 1e-6 look like outliers
            mj = [abs(p["mujoco"][col]) for p in pts if not p["mujoco"]["error"] and p["mujoco"].get(col) is not None]
            ax.text(0.5, 0.5, f"{label} = 0 by the gait's symmetry\n(hybrid model: |{col}| < {SYMMETRY_ZERO:g};\n"
                    + (f"MuJoCo: at most {max(mj):.1e})" if mj else "MuJoCo: none)"),
                    ha="center", va="center", transform=ax.transAxes, fontsize=9)
            ax.set_yticks([])
        else:
            src = dense or [p["analytic"] for p in pts]
            ax.plot([r[param] for r in src], [r[col] for r in src], "-", color="k", label="hybrid model")
            ax.plot([p[param] for p in pts if not p["mujoco"]["error"]],
                    [p["mujoco"][col] for p in pts if not p["mujoco"]["error"]], "o", mfc="none",
                    color="tab:orange", label="MuJoCo")
        ax.set(xlabel=param + (" [rad]" if amplitude else " [rad/s]"), ylabel=label)
        if amplitude:  # every panel of an amplitude sweep on one (log) beta axis, as Fig. 12
            ax.set_xscale("log")
            if col == "delta_d_over_l":
                ax.set_yscale("log")
    if cmp.get("frequencies"):
        for eng, ls, name in (("analytic", "--", "hybrid model"), ("mujoco", ":", "MuJoCo")):
            rev = cmp["frequencies"][eng].get("reversal")
            if rev:
                axs[4].axvline(rev, ls=ls, color="gray", label=f"reversal ({name}) {rev:.3f} rad/s")
        axs[4].axhline(0, color="k", lw=0.5)
        revs = [ln for ln in axs[4].get_lines() if str(ln.get_label()).startswith("reversal")]
        if revs:  # the reversal lines' key only (the engines' is below the panels)
            axs[4].legend(handles=revs, fontsize=7)
    # one key below the panels (off the data): the slip panel's per wheel, then the other panels' two engines
    handles, labels = axs[0].get_legend_handles_labels()
    other = next((a.get_legend_handles_labels() for a in axs[1:] if a.get_legend_handles_labels()[0]), ([], []))
    fig.legend(handles + other[0][:2], labels + other[1][:2], loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle(f"{cmp['gait']}: hybrid model (lines) vs MuJoCo (circles; none where it cannot resolve a wheel)")
    return save(fig, path)


def _nan(x: float | None) -> float:
    return float("nan") if x is None else float(x)


def slip_cells(slips) -> str:
    """One table cell of per-wheel slip %: "unresolved" where the engine could not resolve a wheel (null)."""
    return " / ".join("unresolved" if s is None else f"{s:.1f}" for s in slips)


def agreement_table(cmp: dict) -> tuple[list[str], list[list]]:
    param = cmp["param"]
    head = [param + (" [rad]" if param == "beta" else " [rad/s]" if param == "omega" else ""), "Delta d/l hybrid",
            "Delta d/l MuJoCo", "rel. diff [%]", "Delta theta hybrid [rad]", "Delta theta MuJoCo [rad]",
            "d_p/l hybrid", "d_p/l MuJoCo", "slip % hybrid (per wheel)", "slip % MuJoCo (per wheel)",
            "MuJoCo friction at the cone [% of the period]"]
    rows = []
    for p in cmp["points"]:
        a, m, d = p["analytic"], p["mujoco"], p["difference"]
        if "error" in d:
            rows.append([p[param], a.get("delta_d_over_l"), m.get("delta_d_over_l"), "failed: " + d["error"][:60],
                         None, None, None, None, None, None, None])
            continue
        rel = None if d["delta_d_rel"] is None else 100 * d["delta_d_rel"]
        rows.append([p[param], a["delta_d_over_l"], m["delta_d_over_l"], rel, a["delta_theta"],
                     m["delta_theta"], a["d_p_over_l"], m["d_p_over_l"],
                     slip_cells(a["slip_percent"]), slip_cells(m["slip_percent"]),
                     slip_cells(m.get("slip_percent_force") or []) or None])
    return head, rows


def frequency_table(cmp: dict) -> tuple[list[str], list[list]]:
    f = cmp["frequencies"]
    rows = []
    for k in FREQUENCY_KEYS:
        a, m = f["analytic"].get(k), f["mujoco"].get(k)
        rows.append([FREQUENCY_LABELS[k], a, m, (m - a) if a is not None and m is not None else None])
    xa, xm = (frequency_xtol(e) for e in cmp.get("engines", ("analytic", "mujoco")))
    return ["frequency [rad/s]", f"hybrid model (lattice {xa:g})", f"MuJoCo (lattice {xm:g})", "MuJoCo - hybrid"], rows


def _regime(a: dict) -> str:
    s = a["slip_percent"]
    if max(s) == 0:
        return "no slip"
    if s[0] >= 99.999 and min(s[1:]) > 0:
        return "wheel 0 slips all period, side wheels stick-slip"
    if s[0] >= 99.999:
        return "wheel 0 slips all period"
    return "partial slip"


def _equivalent_shift(point: dict, dense: list[dict], param: str) -> float | None:
    """The parameter shift over which the dense analytic Delta d curve changes by the point's gap."""
    pts = [r for r in dense if r.get("delta_d_over_l") is not None and not r.get("error")]
    if len(pts) < 3:
        return None
    x = np.array([r[param] for r in pts])
    y = np.array([r["delta_d_over_l"] for r in pts])
    slope = float(np.interp(point[param], x, np.gradient(y, x)))
    if abs(slope) < 1e-9:
        return None
    return point["difference"]["delta_d_over_l"] / slope


def _shift_verdict(shift: float, cmp: dict) -> str:
    fd = [abs(v) for v in (cmp["summary"].get("frequency_difference") or {}).values() if v is not None]
    if fd and abs(shift) <= 2 * max(fd):
        return (", no more than the characteristic-frequency differences: MuJoCo's curve is the hybrid model's "
                "slightly displaced in frequency, not a different shape.")
    return "."


def disagreement_section(doc: Document, cmps: dict[str, dict],
                         dense_by_gait: dict[str, list[dict]] | None = None) -> list[str]:
    """Bullets written from the numbers: worst points per regime, slip and frequency gaps."""
    dense_by_gait = dense_by_gait or {}
    notes = []
    for gait, cmp in cmps.items():
        param = cmp["param"]
        good = [p for p in cmp["points"] if p["difference"].get("delta_d_rel") is not None]
        if not good:
            notes.append(f"**{gait}**: no point could be compared (failed, or Delta d zero in the hybrid model).")
            continue
        by: dict[str, list] = {}
        for p in good:
            by.setdefault(_regime(p["analytic"]), []).append(p)
        for reg, ps in by.items():
            worst = max(ps, key=lambda p: abs(p["difference"]["delta_d_rel"]))
            rel = [abs(p["difference"]["delta_d_rel"]) * 100 for p in ps]
            ds = [abs(s) for p in ps for s in p["difference"]["slip_percent"] if s is not None]
            lost = sum(s is None for p in ps for s in p["difference"]["slip_percent"])
            slip = (f"slip time differs by at most {max(ds):.1f} points" if ds else "no wheel's slip time compared")
            slip += f" ({lost} wheel(s) MuJoCo cannot resolve left out)" if lost else ""
            notes.append(
                f"**{gait}, {reg}** ({len(ps)} points): |Delta d| differs by median {statistics.median(rel):.2f} %, "
                f"at most {max(rel):.2f} % (at {param} = {worst[param]:g}: hybrid "
                f"{worst['analytic']['delta_d_over_l']:.4f} l, MuJoCo {worst['mujoco']['delta_d_over_l']:.4f} l); "
                f"{slip}.")
        worst = max(good, key=lambda p: abs(p["difference"]["delta_d_rel"]))
        shift = _equivalent_shift(worst, dense_by_gait.get(gait, []), param)
        if shift is not None:
            notes.append(
                f"**{gait}**: the largest relative gap ({100 * worst['difference']['delta_d_rel']:+.2f} % at "
                f"{param} = {worst[param]:g}) is {worst['difference']['delta_d_over_l']:+.5f} l in absolute terms, "
                f"where Delta d is {worst['analytic']['delta_d_over_l']:.3f} l; the hybrid model's curve changes that "
                "much "
                f"over a {param} shift of {shift:+.4f}" + _shift_verdict(shift, cmp))
        failed = [p for p in cmp["points"] if "error" in p["difference"]]
        if failed:
            notes.append(f"**{gait}**: {len(failed)} point(s) failed in one engine: "
                         + "; ".join(f"{p[param]:g}: {esc(p['difference']['error'][:80])}" for p in failed))
        if cmp.get("frequencies"):
            fd = cmp["summary"]["frequency_difference"]
            parts = [f"{k} {v:+.3f}" for k, v in fd.items() if v is not None]
            notes.append(f"**{gait}** characteristic frequencies, MuJoCo minus hybrid model [rad/s]: "
                         + ", ".join(parts))
    return notes


def creep_evidence(robot: RobotParams) -> list[str]:
    """Measured soft-contact creep of MuJoCo's sticking wheels: what the physics model cannot avoid."""
    from analytic.gaits import preset_gait
    from snake_mj.studies.engines import run_periodic

    out = []
    for gait, w in (("shifted-circle", 2.0), ("shifted-circle", 10.0), ("ellipse", 4.8)):
        res = run_periodic("mujoco", robot, preset_gait(gait, w))
        tr = res.trajectory
        stick = ~tr.friction_at_bound[:-1]  # sticking by Coulomb's law: friction inside the cone
        dt = np.diff(tr.t)[:, None]
        creep = np.abs(tr.slip_velocity[:-1]) * dt * stick
        creep_l = creep.sum(axis=0) / robot.l
        vmax = np.max(np.abs(tr.slip_velocity[:-1][stick])) if stick.any() else 0.0
        over = np.max(np.abs(tr.lam) / robot.friction_bounds)
        out.append(f"{gait} at omega = {w:g}: lateral creep of the wheels while sticking adds up to "
                   + ", ".join(f"{c:.1e} l" for c in creep_l) + f" per period (max {vmax:.1e} m/s = "
                   f"{vmax / (robot.l * w):.1e} l omega); the largest |lambda_i| / (mu_i N_i) is {100 * over:.2f} %.")
    return out


def _spin_inertia_ratio(robot: RobotParams) -> str:
    """A MuJoCo wheel's spin inertia as effective mass along its link, I_spin / r^2, over the link's mass, in %
    (a share, printed in % like every share of this report)."""
    try:
        from snake_mj.mujoco_engine.model import SnakeIndex, build_model

        model = build_model(robot)
        ix = SnakeIndex.of(model)
        ratio = max(float(model.body_inertia[b].max()) / r**2 / m
                    for b, r, m in zip(ix.wheel_body, ix.wheel_radius, robot.masses))
        return f"{100 * ratio:.2g} %"
    except Exception as exc:  # the text says what is missing rather than printing a stale number
        return f"(not measured: {type(exc).__name__})"


WHY_TEXT = (
    "What differs between the two models, by construction: (1) MuJoCo's contacts are soft, so a 'sticking' "
    "wheel creeps laterally by the amounts above; the hybrid model holds v_i = 0 exactly. (2) The servos track "
    "the gait with a small error, so MuJoCo's shape is not exactly Eq. 9. (3) MuJoCo resolves friction once per "
    "time step, so a stick-slip switch is located to within one step dt = T / n; MuJoCo's slip % takes each slip "
    "interval's edges from its friction force at the cone and counts it where the wheel moves faster than its "
    "sticking wheels creep; a wheel at the cone that never does is unresolved (shown as such, left out of the "
    "differences), never 0 (docs/design.md, \"Slip %: one meaning\"). (4) Wheels are "
    "light spheres on axles with vertical slides so that N_i = m_i g exactly, as the paper assumes; their "
    "spin inertia (at most {spin} of a link's mass as effective inertia along it, in this model) would lower every "
    "MuJoCo frequency by about half that ratio (models/README.md measures the shift with heavier wheels). Where a "
    "difference above exceeds these effects, it is listed as a finding, not tuned away."
)


def comparison_figures(out: Path, cmps: dict[str, dict]) -> dict[str, Path]:
    """Each gait's overlay figure (its dense hybrid curve from the paper reproduction under OUT/paper), under
    OUT/figures (the headline's difference figure is headline_section.headline_figure)."""
    return {g: overlay_figure(c, _dense(out / "paper", g, c["param"]), out / "figures" / f"compare_{g}.png")
            for g, c in cmps.items()}


def gait_by_gait_section(doc: Document, cmps: dict[str, dict], figs: dict[str, Path]) -> None:
    """"Hybrid model vs MuJoCo, gait by gait": per gait its figure, frequency table and agreement table."""
    doc.heading("Hybrid model vs MuJoCo, gait by gait")
    for g, c in cmps.items():
        doc.heading(g, 3)
        doc.image(figs[g], f"{g}: slip time per wheel, Delta d / l, mean speed, kappa, d_p / l and Delta theta "
                           f"against {c['param']} [{'rad' if c['param'] == 'beta' else 'rad/s'}]; lines: the hybrid "
                           "model, circles: MuJoCo; a circle off its line is a disagreement (table below)")
        with doc.details(f"{g}: the characteristic frequencies and every point's values"):
            if c.get("frequencies"):
                doc.table(*frequency_table(c))
            doc.table(*agreement_table(c))


def why_section(doc: Document, out: Path, cmps: dict[str, dict], creep: list[str], robot: RobotParams) -> None:
    """"Where the engines disagree and why": the worst points per regime, MuJoCo's measured creep, and what differs
    between the models by construction."""
    doc.heading("Where the engines disagree and why")
    dense = {g: _dense(out / "paper", g, c["param"]) for g, c in cmps.items()}
    doc.bullets(disagreement_section(doc, cmps, dense))
    with doc.details("Why: what differs between the two models by construction, and MuJoCo's measured creep"):
        doc.para("Evidence from the MuJoCo runs (soft contacts never hold a wheel exactly still):")
        doc.bullets(creep)
        doc.para(WHY_TEXT.format(spin=_spin_inertia_ratio(robot)))
