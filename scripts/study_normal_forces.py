"""Periodic orbits with the normal forces coupled to the accelerations, against the paper's N_i = m_i g.

The paper's robot (Section 3) on wheel pairs of track TRACK, its centres of mass at h above the ground,
h / l in H_OVER_L, on the shifted circle (omega 3.6, 10) and the ellipse (omega 4.8): Delta d / l, slip %
and the range of N_i / m_i g over the orbit (analytic.poincare.periodic_fixed_point on the compiled
driver, and the transient run of analytic.periodic as a cross-check). Prints a markdown table, or JSON
with --json. docs/design.md, "Normal forces coupled to the accelerations", quotes its numbers.

    python scripts/study_normal_forces.py [--track 0.08] [--json]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

from analytic import RobotParams, preset_gait
from analytic.hybrid import HybridSimulationError
from analytic.periodic import periodic_solution
from analytic.poincare import periodic_fixed_point
from analytic.robot import LoadGeometry

#: The MuJoCo prototype's wheel pair (snake_mj.mujoco_engine.prototype).
TRACK = 0.08
H_OVER_L = (0.05, 0.1, 0.2, 0.4)
GAITS = (("shifted-circle", 3.6), ("shifted-circle", 10.0), ("ellipse", 4.8))


def measure(robot: RobotParams, gait_name: str, omega: float) -> dict:
    """One orbit's numbers (or its error)."""
    gait = preset_gait(gait_name, omega)
    try:
        res = periodic_fixed_point(robot, gait, floquet=False)
        tr = periodic_solution(robot, gait)
    except HybridSimulationError as exc:
        return {"error": str(exc)}
    return {"converged": res.converged, "method": res.info["method"],
            "delta_d_over_l": res.metrics.delta_d_over_l, "delta_theta": res.metrics.delta_theta,
            "slip_percent": list(res.metrics.slip_percent),
            "normal_force_ratio": res.info["normal_force_ratio"],
            "coulomb_violation": res.info["coulomb_violation"],
            "transient_delta_d_over_l": tr.metrics.delta_d_over_l, "transient_converged": tr.converged}


def study(track: float = TRACK) -> list[dict]:
    base = RobotParams()
    rows = []
    for name, omega in GAITS:
        for hl in (None,) + H_OVER_L:
            robot = base if hl is None else replace(base, load=LoadGeometry(hl * base.l, track))
            rows.append({"gait": name, "omega": omega, "h_over_l": hl, **measure(robot, name, omega)})
    return rows


def table(rows: list[dict]) -> str:
    out = ["| gait | omega | h / l | Delta d / l | change | slip % (0, 1, 2) | N_i / m_i g range (0; 1; 2) |",
           "|---|---|---|---|---|---|---|"]
    ref = None
    for r in rows:
        hl = "paper (m_i g)" if r["h_over_l"] is None else f"{r['h_over_l']:g}"
        if "error" in r:
            out.append(f"| {r['gait']} | {r['omega']:g} | {hl} | failed: {r['error'][:90]} | | | |")
            continue
        if r["h_over_l"] is None:
            ref = r["delta_d_over_l"]
        change = "" if r["h_over_l"] is None else f"{100 * (r['delta_d_over_l'] / ref - 1):+.2f} %"
        slip = ", ".join(f"{s:.1f}" for s in r["slip_percent"])
        nr = "; ".join(f"{lo:.3f}-{hi:.3f}" for lo, hi in r["normal_force_ratio"])
        conv = "" if r["converged"] and r["transient_converged"] else " (not converged)"
        out.append(f"| {r['gait']} | {r['omega']:g} | {hl} | {r['delta_d_over_l']:.4f}{conv} | {change} | {slip} | "
                   f"{nr} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--track", type=float, default=TRACK)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = study(a.track)
    print(json.dumps(rows, indent=1) if a.json else table(rows))


if __name__ == "__main__":
    main()
