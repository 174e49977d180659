"""`snake geometry`: the kinematic (no-slip) snake as geometric mechanics (analytic.geometry; docs/geometry.md).

For a gait of the paper's three-link robot (Eq. 9 presets, --alpha1 .. --beta2 overrides, or a two-joint
--gait-file), prints the Stokes estimate of the net motion per period - the constraint curvature
D = -dA + [A_1, A_2] integrated over the area the loop encloses (Hatton & Choset 2011) - and the exact
no-slip motion (Eq. 6 integrated over one period), both in the body frame at the period's start or, with
--frame minimum-perturbation, in Hatton & Choset's minimum-perturbation frame around the loop. The motion
is geometric: it does not depend on omega. Loops that cross the singular set (Eq. 7) get
"crosses_singular": true, null Stokes values, and a null no-slip motion where Eq. 8 fails there.

--out DIR writes the shape-space figures (connection and curvature, body and minimum-perturbation frames,
with the singular curves and the paper's gaits) and geometry.json, each atomically.

--optimal [--phi-max X] [--clearance C] designs the curvature-optimal loop instead (analytic.geometry_design): the
first-order loop of largest no-slip Delta d / l with max |phi_j(t)| <= X (default 0.3 pi, the shifted circle's
extent) and |det W_b| / (h + l) >= C along it (default: the shifted circle's clearance at that bound), and prints
its parameters, its exact no-slip motion and Stokes estimate, and the shifted circle's Delta d at the same bound;
with --out, optimal.json and the design figure (curvature map, singular crossings, the optimum).
"""

from __future__ import annotations

import argparse
import json
import math

from snake_mj.cli.args import add_gait_args, add_robot_args, gait_from_args, robot_from_args
from snake_mj.cli.figures import drawing

FRAMES = ("body", "minimum-perturbation")


def add_parser(subparsers) -> None:
    """Register `snake geometry` on the `snake` command's subparsers."""
    p = subparsers.add_parser("geometry", help="local connection, curvature and Stokes estimate of a no-slip gait "
                                               "(Hatton & Choset), against the exact Eq. 6 motion")
    add_gait_args(p, omega=False)
    add_robot_args(p)
    p.add_argument("--frame", choices=FRAMES, default="body",
                   help="body: link 0's frame (default); minimum-perturbation: Hatton & Choset's frame around the loop")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="directory for geometry.json and the shape-space figures")
    p.add_argument("--optimal", action="store_true",
                   help="design the curvature-optimal loop (largest no-slip Delta d within the bound) instead")
    p.add_argument("--phi-max", type=float, default=None, metavar="X",
                   help="with --optimal: amplitude bound max |phi_j(t)| <= X rad, 0 < X < pi (default 0.3 pi)")
    p.add_argument("--clearance", type=float, default=None, metavar="C",
                   help="with --optimal: |det W_b| / (h + l) >= C along the loop (default: the shifted circle's)")
    p.set_defaults(fn=cmd_geometry)


def geometry_result(robot, gait, frame: str = "body") -> dict:
    """The JSON object of `snake geometry` (module docstring)."""
    from analytic import geometry as geo

    if frame not in FRAMES:
        raise ValueError(f"--frame must be one of {', '.join(FRAMES)}, got {frame!r}")
    if robot.n_links != 3:
        raise ValueError(f"--links {robot.n_links}: the geometric view here is the three-link snake's (Eq. 6)")
    if gait.n_joints != 2:
        raise ValueError(f"--gait-file drives {gait.n_joints} joints; the three-link shape space has 2")
    rep = geo.analyse_gait(robot, gait, min_frame=frame != "body")
    if frame == "body":
        st, ns = rep.stokes, rep.no_slip
    else:
        st, ns = rep.stokes_min, rep.no_slip_min
    keys = ("delta_x_over_l", "delta_y_over_l", "delta_theta")
    stokes = {k: None for k in keys} if st is None else {k: st.as_dict()[k] for k in keys}
    out = {
        "gait": gait.identity(),
        "stokes": stokes,
        "no_slip": None if ns is None else ns.as_dict(),
        "frame": frame,
        "crosses_singular": rep.crosses_singular,
        "crossings": [c.as_dict() for c in rep.stokes.crossings],
        "signed_area": rep.stokes.signed_area,
    }
    if rep.no_slip_error:
        out["no_slip_error"] = rep.no_slip_error
    if rep.stokes.note:
        out["stokes_note"] = rep.stokes.note
    if frame != "body" and rep.crosses_singular:
        out["stokes_note"] = (rep.stokes.note + "; no minimum-perturbation frame is built for such a loop").lstrip("; ")
        out["no_slip"] = None
    if ns is not None and stokes["delta_x_over_l"] is not None:
        out["stokes_translation_error_over_l"] = float(
            ((stokes["delta_x_over_l"] - ns.log[0]) ** 2 + (stokes["delta_y_over_l"] - ns.log[1]) ** 2) ** 0.5)
    return out


def cmd_geometry(a: argparse.Namespace) -> int:
    """`snake geometry` (module docstring)."""
    from snake_mj.report.geometry_section import geometry_figures
    from snake_mj.studies.store import atomic_write_text, check_output_dir

    robot = robot_from_args(a)
    if a.optimal:
        return _cmd_optimal(a, robot)
    for flag, v in (("--phi-max", a.phi_max), ("--clearance", a.clearance)):
        if v is not None:
            raise ValueError(f"{flag} applies only with --optimal")
    for name in ("alpha1", "alpha2", "beta1", "beta2", "beta", "lag"):
        v = getattr(a, name, None)
        if v is not None and not math.isfinite(v):
            raise ValueError(f"--{name} must be finite, got {v!r}")
    gait = gait_from_args(a, 1.0)  # the no-slip motion is geometric: omega does not enter
    out_dir = check_output_dir(a.out) if a.out is not None else None
    out = geometry_result(robot, gait, a.frame)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        # the results first, so that figures that cannot be drawn leave them written
        atomic_write_text(out_dir / "geometry.json", json.dumps(out, allow_nan=False, indent=1))
        with drawing("the geometry figures", str(out_dir / "geometry.json")):
            figs = geometry_figures(out_dir, robot)
        out["figures"] = {k: str(v) for k, v in figs.items()}
        atomic_write_text(out_dir / "geometry.json", json.dumps(out, allow_nan=False, indent=1))
    if a.json:
        print(json.dumps(out, allow_nan=False))
    else:
        def fmt(d: dict | None) -> str:
            if d is None:
                return "none"
            return ", ".join(f"{k} {'n/a' if v is None else format(v, '.6g')}" for k, v in d.items()
                             if k != "frame")

        print(f"gait {gait.identity()['name']} ({out['frame']} frame); crosses singular set: {out['crosses_singular']}")
        print(f"  Stokes estimate: {fmt(out['stokes'])}")
        print(f"  exact no-slip:   {fmt(out['no_slip'])}" + (f" ({out['no_slip_error']})" if "no_slip_error" in out
                                                             else ""))
        if "figures" in out:
            print(f"  figures in {out_dir}")
    return 0


def optimal_result(robot, phi_max: float | None = None, clearance: float | None = None) -> tuple[dict, object]:
    """(the JSON object of `snake geometry --optimal`, the OptimalLoop) (module docstring); ValueError names the
    flag at fault."""
    from analytic import geometry_design as design

    if robot.n_links != 3:
        raise ValueError(f"--links {robot.n_links}: the geometric gait design is the three-link snake's (Eq. 6)")
    if phi_max is None:
        phi_max = design.DEFAULT_PHI_MAX
    if not (math.isfinite(phi_max) and 0.0 < phi_max < math.pi):
        raise ValueError(f"--phi-max must be an angle in (0, pi) rad, got {phi_max!r}")
    if clearance is not None and not (math.isfinite(clearance) and clearance > 0.0):
        raise ValueError(f"--clearance must be a finite number > 0, got {clearance!r}")
    try:
        opt = design.cached_optimal_loop(robot, float(phi_max), None if clearance is None else float(clearance))
    except ValueError as exc:
        raise ValueError(f"--phi-max {phi_max:g} / --clearance: {exc}") from None
    return {"optimal": opt.as_dict(), "delta_d_over_l": opt.no_slip.delta_d_over_l,
            "reference_delta_d_over_l": opt.reference_no_slip.delta_d_over_l}, opt


def _cmd_optimal(a: argparse.Namespace, robot) -> int:
    from snake_mj.report.geometry_section import design_figure
    from snake_mj.studies.store import atomic_write_text, check_output_dir

    if a.frame != "body":
        raise ValueError("--frame applies to a given gait, not with --optimal")
    out_dir = check_output_dir(a.out) if a.out is not None else None
    out, opt = optimal_result(robot, a.phi_max, a.clearance)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out_dir / "optimal.json", json.dumps(out, allow_nan=False, indent=1))  # results first
        with drawing("the design figure", str(out_dir / "optimal.json")):
            out["figure"] = str(design_figure(out_dir / "geometry_design.png", robot, opt)[0])
        atomic_write_text(out_dir / "optimal.json", json.dumps(out, allow_nan=False, indent=1))
    if a.json:
        print(json.dumps(out, allow_nan=False))
    else:
        p = out["optimal"]["params"]
        print(f"curvature-optimal loop within max |phi_j| <= {opt.phi_max:.6g} rad, clearance >= {opt.clearance:.6g}:")
        print("  " + ", ".join(f"{k} {v:.6g}" for k, v in p.items()))
        print(f"  no-slip Delta d / l {opt.no_slip.delta_d_over_l:.6g} (shifted circle at the same bound "
              f"{opt.reference_no_slip.delta_d_over_l:.6g}, {100 * opt.gain:+.2f} %)")
        if "figure" in out:
            print(f"  figure and optimal.json in {out_dir}")
    return 0
