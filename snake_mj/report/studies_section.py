"""The report's "Parameter map and optimal gait" section: an analytic map of the shifted circle over
omega x mu (snake map) and the optimal Eq. 9 gait (snake optimize --over), both from this run.

The map resumes from its own results file; the optimum is cached in OUT/optimal_gait.json beside the
settings it was made with, so a rerun reuses it and a change of robot, grid or budget recomputes it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from analytic.gaits import preset_gait
from analytic.robot import Robot, robot_identity
from snake_mj.report.document import Document, esc
from snake_mj.report.maps import map_fields, map_figures
from snake_mj.studies.engines import ENGINE_PROSE
from snake_mj.studies.gait_optimize import DEFAULT_BOUNDS, OVER, optimal_gait
from snake_mj.studies.maps import Axis, MapPoint, run_map
from snake_mj.studies.params import GaitSpec
from snake_mj.studies.store import keyed_result

#: The map's axes and the search budget per report grid.
MAP_AXES = {"tiny": (Axis("omega", 3.0, 4.0, 1.0), Axis("mu", 0.15, 0.25, 0.1)),
            "default": (Axis("omega", 2.0, 10.0, 0.5), Axis("mu", 0.1, 0.4, 0.05)),
            "full": (Axis("omega", 2.0, 10.0, 0.1), Axis("mu", 0.1, 0.4, 0.02))}
SEARCH = {"tiny": (("beta1", "beta2"), 40), "default": (OVER, 400), "full": (OVER, 1500)}


def run_studies(out: Path, robot: Robot, grid: str, jobs: int) -> dict:
    """The map (rows and figures) and the optimal gait of this report."""
    x, y = MAP_AXES[grid]
    point = MapPoint("analytic", robot, GaitSpec("shifted-circle"), 1.0, x.name, y.name)
    res = run_map(point, x, y, out / "map", jobs=jobs, progress=True)
    figs = map_figures(res.rows, x.name, y.name, out / "map", title="analytic, shifted circle")
    over, budget = SEARCH[grid]
    key = {"robot": robot_identity(robot), "over": list(over), "budget": budget, "objective": "delta_d", "version": 2}
    bounds = {k: DEFAULT_BOUNDS[k] for k in set(over) | {"omega"}}  # omega: also the presets' range
    opt = keyed_result(out / "optimal_gait.json", key, lambda: optimal_gait(
        "analytic", robot, preset_gait("shifted-circle", 2.0), over, "delta_d", bounds, budget=budget, jobs=jobs))
    return {"rows": res.rows, "x": x.name, "y": y.name, "figures": figs, "optimum": opt}


def _map_caption(p: Path, x: str, y: str) -> str:
    """What a map figure shows (map_figures writes map_metrics.png and map_slip.png); axes with their units."""
    units = {"omega": "omega [rad/s]", "mu": "mu (friction coefficient)", "beta": "beta [rad]"}
    axes = f"{units.get(x, x)} across, {units.get(y, y)} up"
    bounds = "dashed white: slip onset, dotted white: every wheel slips; blank cells: failed or not converged"
    if p.name == "map_metrics.png":
        return (f"The shifted circle's analytic map, {axes}: Delta d / l, mean speed [m/s], d_p / l (black line: the "
                f"reversal d_p = 0), how many wheels slip, and the largest |Floquet multiplier| (above 1: unstable); "
                f"{bounds}")
    if p.name == "map_slip.png":
        return f"The shifted circle's analytic map, {axes}: slip time of each wheel in % of the period; {bounds}"
    return f"The shifted circle's analytic map, {axes}: {p.stem.replace('_', ' ')}"


def studies_section(doc: Document, st: dict) -> None:
    """Write the section; every number in it comes from ``st``, this run's map and search."""
    doc.heading("Parameter map and optimal gait")
    m = map_fields(st["rows"], st["x"], st["y"])
    dd = m["fields"]["delta_d_over_l"]
    ok = dd[~np.isnan(dd)]
    span = f"Delta d / l from {ok.min():.3g} to {ok.max():.3g}" if ok.size else "no point converged"
    doc.para(f"An analytic map of the shifted circle over {st['x']} x {st['y']} ({len(m['x'])} x {len(m['y'])} "
             f"points, {m['failed']} failed or not converged; `snake map`): {span}. With N_i = m_i g the friction "
             "problem has one group, omega^2 l / (mu g), so the slip-onset frequency grows as sqrt(mu) (dashed).")
    for p in st["figures"]:
        doc.image(p, _map_caption(p, st["x"], st["y"]))
    o = st["optimum"]
    other = o["other_engine"]
    rel = (None if other.get("value") is None or not o.get("value") else
           100 * (other["value"] - o["value"]) / o["value"])
    edge = o.get("on_box_edge") or []
    rows = [["optimal gait (hybrid model)", f"alpha = ({o['alpha1']:.3f}, {o['alpha2']:.3f}), beta = "
             f"({o['beta1']:.3f}, {o['beta2']:.3f}), omega = {o['omega']:.3f}", o.get("value"),
             ", ".join(f"{s:.1f}" for s in o.get("slip_percent") or [])
             + (f"; ON THE BOX EDGE: {'; '.join(edge)}" if edge else "")],
            [f"the same gait, {ENGINE_PROSE.get(other['engine'], other['engine'])}", "", other.get("value"),
             "" if rel is None else f"{rel:+.2f} % vs the hybrid model"]]
    if o.get("best_preset"):
        b = o["best_preset"]
        rows.append([f"best paper preset in the box: {b['preset']}", f"omega = {b['omega']:.3f}", b["value"], ""])
    k = o["no_slip_optimum"]
    unbounded = k.get("bounded") is False and k.get("value") is not None
    rows.append(["no-slip optimum (Eq. 6 alone)", f"alpha = ({k['alpha1']:.3f}, {k['alpha2']:.3f}), beta = "
                 f"({k['beta1']:.3f}, {k['beta2']:.3f})", None if unbounded else k.get("value"),
                 (f"UNBOUNDED: the shape passes within {100 * k['singular_margin']:.1g} % of a singular configuration "
                  f"(abs(det W_b) / (h + 2 l)), where Eq. 6's Delta d grows without bound; the search stopped at "
                  f"{k.get('value'):.4g}, which is not an optimum") if unbounded else "no friction limit"])
    doc.table(["case", "gait (angles [rad], omega [rad/s])", "Delta d / l", "slip % per wheel / note"], rows)
    if edge:
        doc.para("**The optimum sits on the search box's edge** (" + "; ".join(map(esc, edge)) + "): a larger box "
                 "could give more, so it is the best gait of this box, not an interior optimum of the gait.")
    doc.para(f"Search over {', '.join(map(esc, o['over']))} (`snake optimize --over`): {o['evaluations']} evaluations, "
             f"{o['failed']} failed, {o['infeasible']} outside the joint limit |alpha_j| + beta_j <= 0.6 pi; "
             f"converged: {o['converged']}. The no-slip optimum lies where the kinematic velocity of Eq. 6 is "
             "largest, near the singular shapes (det W_b -> 0); friction is what keeps the real optimum finite.")
