"""`snake torque`: the robot driven by joint torques (Appendix C, Fig. 13), in both engines, with slip.

Constant torques (--tau1, --tau2; default Appendix C's 0.05 N m each) or periodic ones
tau_j = tau_j0 + A_j sin(omega t + p_j) (--amp1 --amp2 --phase1 --phase2 --omega; the constant part
tau_j0 is then 0 unless --tau1/--tau2 give it), from Appendix C's start (q_b = 0,
phi1 = -phi2 = pi/4, at rest). Engines: the torque-input hybrid model (analytic.torque_hybrid) and the
MuJoCo motor model (snake_mj.mujoco_engine.torque). Output (docs/design.md, "Torque input"): per
engine "t_singular" (first phi1 = phi2 [s], or null), "agreement" (their relative difference, with
both), slip %, max |qdot|, max |lambda|, the body's displacement, and for constant torques
Appendix C's own no-slip run checked against the Coulomb bounds ("no_slip").
"""

from __future__ import annotations

import argparse
import json
import math

from analytic.torque_hybrid import APPENDIX_C_TAU, TorqueInput
from snake_mj.cli.args import add_robot_args, robot_from_args
from snake_mj.cli.figures import drawing
from snake_mj.cli.progress import ticking
from snake_mj.studies.torque import TORQUE_ENGINES, run_torque

#: Default run length: Appendix C's Fig. 13 spans 0.8 s; periodic torques run PERIODS periods.
T_END_CONSTANT, PERIODS = 0.8, 5
#: Longest run accepted [s] (MuJoCo records every step).
MAX_T_END = 600.0


def add_parser(subparsers) -> None:
    """Register `snake torque` on the `snake` command's subparsers."""
    p = subparsers.add_parser("torque", help="joint-torque input (Appendix C, Fig. 13) in both engines, with slip")
    p.add_argument("--engine", choices=TORQUE_ENGINES, default="both",
                   help="the torque-input hybrid model (analytic), MuJoCo's motors, or both side by side")
    g = p.add_argument_group("torques [N m] (default: Appendix C's tau1 = tau2 = 0.05)")
    g.add_argument("--tau1", type=float, default=None, help="constant torque on joint 1 (with --omega: its mean, "
                                                             "default 0)")
    g.add_argument("--tau2", type=float, default=None, help="constant torque on joint 2")
    g.add_argument("--amp1", type=float, default=0.0, help="periodic part: A_1 of A_1 sin(omega t + p_1)")
    g.add_argument("--amp2", type=float, default=0.0, help="A_2")
    g.add_argument("--phase1", type=float, default=0.0, help="p_1 [rad]")
    g.add_argument("--phase2", type=float, default=0.0, help="p_2 [rad]")
    g.add_argument("--omega", type=float, default=None, help="frequency of the periodic torques [rad/s]")
    p.add_argument("--t-end", type=float, default=None,
                   help=f"run length [s] (default {T_END_CONSTANT} for constant torques, {PERIODS} periods otherwise)")
    p.add_argument("--dt", type=float, default=2e-4, help="MuJoCo timestep [s]")
    add_robot_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="directory for torque.json and the Fig. 13 panels (torque_input.png)")
    p.set_defaults(fn=cmd_torque)


def _finite(name: str, v: float) -> float:
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


def torques_from_args(a: argparse.Namespace) -> TorqueInput:
    """The TorqueInput the options describe; ValueError names a bad option."""
    for name in ("tau1", "tau2", "amp1", "amp2", "phase1", "phase2", "omega"):
        v = getattr(a, name)
        if v is not None:
            _finite(f"--{name}", v)
    periodic = a.amp1 != 0.0 or a.amp2 != 0.0
    if periodic and a.omega is None:
        raise ValueError("--omega is needed with --amp1 / --amp2 (periodic torques)")
    if a.omega is not None and not a.omega > 0:
        raise ValueError(f"--omega must be > 0, got {a.omega!r}")
    default = 0.0 if periodic else None
    bias = tuple(APPENDIX_C_TAU[j] if v is None and default is None else (default if v is None else v)
                 for j, v in enumerate((a.tau1, a.tau2)))
    return TorqueInput(bias, (a.amp1, a.amp2), (a.phase1, a.phase2), a.omega if periodic else 0.0)


def _t_end(a: argparse.Namespace, torques: TorqueInput) -> float:
    t_end = a.t_end
    if t_end is None:
        t_end = PERIODS * 2.0 * math.pi / torques.omega if torques.periodic else T_END_CONSTANT
    if not (math.isfinite(t_end) and 0 < t_end <= MAX_T_END):
        raise ValueError(f"--t-end must be in (0, {MAX_T_END:g}] s, got {t_end!r}")
    return t_end


def cmd_torque(a: argparse.Namespace) -> int:
    """`snake torque` (module docstring)."""
    from snake_mj.report.torque_section import torque_figure
    from snake_mj.studies.store import atomic_write_text, check_output_dir

    torques = torques_from_args(a)
    t_end = _t_end(a, torques)
    from snake_mj.mujoco_engine.torque import MAX_DT  # mujoco is a dependency; imported here, not to build the parser

    if not (math.isfinite(a.dt) and 0 < a.dt <= MAX_DT):
        raise ValueError(f"--dt must be in (0, {MAX_DT:g}] s (a longer MuJoCo step does not resolve the run: at "
                         f"{MAX_DT:g} s Delta d is within 0.3 % of the dt -> 0 limit), got {a.dt!r}")
    robot = robot_from_args(a)
    out_dir = check_output_dir(a.out) if a.out is not None else None
    with ticking(f"torque {a.engine}: {t_end:g} s from Appendix C's start"):  # MuJoCo: up to its WALL_BUDGET_S
        out, trajs = run_torque(a.engine, robot, torques, t_end, a.dt)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        # the results first, so that a figure that cannot be drawn leaves them written
        atomic_write_text(out_dir / "torque.json", json.dumps(out, allow_nan=False, indent=1))
        with drawing("the torque figure", str(out_dir / "torque.json")):
            out["figure"] = str(torque_figure(trajs, out_dir))
        atomic_write_text(out_dir / "torque.json", json.dumps(out, allow_nan=False, indent=1))
    if a.json:
        print(json.dumps(out, allow_nan=False))
    else:
        print(f"t_singular: {out['t_singular']}" + (f", agreement {out['agreement']}" if "agreement" in out else ""))
        for eng, e in out["engines"].items():
            print(f"  {eng:>8}: crossed {e['crossed']}, slip % {[round(x, 2) for x in e['slip_percent']]}, "
                  f"max |qdot| {e['max_qdot']:.4g} (m/s and rad/s mixed), max |lambda| {e['max_abs_lambda']:.4g} N, "
                  f"Delta d / l {e['delta_d_over_l']:.5g}, wall {e['wall_s']:.2f} s")
        if "no_slip" in out:
            ns = out["no_slip"]
            verdict = "holds" if ns["holds"] else f"fails (from t = {ns['first_violation_t']:.4g} s)"
            print(f"  no-slip run (Appendix C): t_singular {ns['t_singular']}, max |lambda_i| / mu_i N_i "
                  f"{[round(x, 3) for x in ns['coulomb_ratio']]}: the no-slip assumption {verdict}")
    return 0
