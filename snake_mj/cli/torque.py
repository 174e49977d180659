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
import time
from pathlib import Path

import numpy as np

from analytic.robot import Robot
from analytic.torque_hybrid import APPENDIX_C_TAU, TorqueInput, TorqueTrajectory, appendix_c_start
from snake_mj.cli.args import add_robot_args, robot_from_args

TORQUE_ENGINES = ("analytic", "mujoco", "both")
#: Default run length: Appendix C's Fig. 13 spans 0.8 s; periodic torques run PERIODS periods.
T_END_CONSTANT, PERIODS = 0.8, 5
#: Longest run accepted [s] (MuJoCo records every step).
MAX_T_END = 600.0


def add_parser(subparsers) -> None:
    """Register `snake torque` on the `snake` command's subparsers."""
    p = subparsers.add_parser("torque", help="joint-torque input (Appendix C, Fig. 13) in both engines, with slip")
    p.add_argument("--engine", choices=TORQUE_ENGINES, default="both")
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


def engine_summary(tr: TorqueTrajectory, robot: Robot, wall_s: float) -> dict:
    """The JSON of one engine's run (docs/design.md, "Torque input")."""
    d = tr.q[-1, :2] - tr.q[0, :2]
    ratio = tr.coulomb_ratio()
    out = {
        "t_singular": tr.t_singular,
        "crossed": tr.t_singular is not None,
        "qd_singular": None if tr.qd_singular is None else [float(x) for x in tr.qd_singular],
        "slip_percent": [float(x) for x in tr.slip_percent()],
        "max_qdot": tr.max_speed(),
        "max_abs_lambda": tr.max_force(),
        "coulomb_ratio": [float(x) for x in ratio],
        "bounded": bool(np.all(np.isfinite(tr.qd)) and np.all(np.isfinite(tr.lam))),
        "delta_d_over_l": float(np.hypot(*d) / robot.length_scale),
        "delta_theta": float(tr.q[-1, 2] - tr.q[0, 2]),
        "end_q": [float(x) for x in tr.q[-1]],
        "wall_s": wall_s,
    }
    if tr.engine == "analytic":
        out["events"] = len(tr.info["events"])
    else:
        out["dt"] = tr.info["dt"]
        out["warnings"] = tr.info["warnings"]
    return out


def relative_difference(a: float | None, b: float | None) -> float | None:
    """|b - a| / |a| (b the MuJoCo value, a the hybrid model's), None unless both exist."""
    if a is None or b is None or a == 0:
        return None
    return abs(b - a) / abs(a)


def run_torque(engine: str, robot: Robot, torques: TorqueInput, t_end: float, dt: float = 2e-4
               ) -> tuple[dict, dict[str, TorqueTrajectory]]:
    """(JSON object, trajectories by engine) of `snake torque` from Appendix C's start."""
    from analytic.torque_hybrid import simulate_torque_hybrid

    if engine not in TORQUE_ENGINES:
        raise ValueError(f"--engine must be one of {', '.join(TORQUE_ENGINES)}, got {engine!r}")
    if robot.n_links != 3:
        raise ValueError(f"--links: Appendix C's start and phi1 = phi2 are the three-link robot's, got {robot.n_links}")
    q0, qd0 = appendix_c_start()
    trajs: dict[str, TorqueTrajectory] = {}
    engines: dict[str, dict] = {}
    if engine in ("analytic", "both"):
        start = time.perf_counter()
        n_samples = int(min(20001, max(801, round(t_end / 1e-3) + 1)))
        trajs["analytic"] = simulate_torque_hybrid(robot, torques, q0, qd0, t_end, n_samples=n_samples)
        engines["analytic"] = engine_summary(trajs["analytic"], robot, time.perf_counter() - start)
    if engine in ("mujoco", "both"):
        from snake_mj.mujoco_engine.torque import TorqueSimOptions, simulate_torque

        start = time.perf_counter()
        trajs["mujoco"] = simulate_torque(robot, torques, t_end, q0, qd0, TorqueSimOptions(dt=dt))
        engines["mujoco"] = engine_summary(trajs["mujoco"], robot, time.perf_counter() - start)
    out: dict = {
        "t_singular": {k: v["t_singular"] for k, v in engines.items()},
        "torques": {"bias": list(torques.bias), "amplitude": list(torques.amplitude), "phase": list(torques.phase),
                    "omega": torques.omega if torques.periodic else None},
        "mu": [float(x) for x in robot.mus], "t_end": t_end, "engines": engines,
    }
    if len(engines) == 2:
        a, m = engines["analytic"], engines["mujoco"]
        out["agreement"] = relative_difference(a["t_singular"], m["t_singular"])
        out["delta_d_difference"] = m["delta_d_over_l"] - a["delta_d_over_l"]
        out["slip_percent_difference"] = [y - x for x, y in zip(a["slip_percent"], m["slip_percent"])]
    if not torques.periodic:
        out["no_slip"] = no_slip_check(robot, torques, q0, qd0, t_end)
    return out, trajs


def no_slip_check(robot: Robot, torques: TorqueInput, q0: np.ndarray, qd0: np.ndarray, t_end: float) -> dict:
    """Appendix C's no-slip run (analytic.torque_input) and its forces against the Coulomb bounds mu_i N_i."""
    from analytic.dynamics import torque_input_accelerations
    from analytic.torque_input import simulate_torque_input

    tau = np.asarray(torques.bias)
    run = simulate_torque_input(robot, tuple(tau), q0, qd0, t_end, n_samples=401)
    lam = np.array([torque_input_accelerations(q, qd, tau, robot)[1] for q, qd in zip(run.q, run.qd)])
    ratio = np.abs(lam) / robot.friction_bounds[None, :]
    over = np.any(ratio > 1.0, axis=1)
    return {"t_singular": run.t_singular, "coulomb_ratio": [float(x) for x in ratio.max(axis=0)],
            "holds": bool(not over.any()), "first_violation_t": float(run.t[np.argmax(over)]) if over.any() else None,
            "mu_needed": [float(x) for x in ratio.max(axis=0) * robot.mus]}


def torque_figure(trajs: dict[str, TorqueTrajectory], out: Path) -> Path:
    """Fig. 13's panels for each engine (hybrid solid, MuJoCo dashed): phi1, phi2; body velocities; joint rates
    phi1dot, -phi2dot; wheel forces lambda_i with +-mu_i N_i; |qdot|; the crossing phi1 = phi2 marked."""
    from snake_mj.report.plotting import WHEEL_COLORS, save, subplots

    fig, axs = subplots(2, 3, figsize=(15, 7.5))
    axs = axs.ravel()
    style = {"analytic": "-", "mujoco": "--"}
    for eng, tr in trajs.items():
        ls, tag = style[eng], "hybrid" if eng == "analytic" else "MuJoCo"
        axs[0].plot(tr.t, tr.q[:, 3], ls, color="tab:blue", label=f"phi1 ({tag})")
        axs[0].plot(tr.t, tr.q[:, 4], ls, color="tab:orange", label=f"phi2 ({tag})")
        for c, (k, name) in enumerate(((0, "xdot [m/s]"), (1, "ydot [m/s]"), (2, "thetadot [rad/s]"))):
            axs[1].plot(tr.t, tr.qd[:, k], ls, color=f"C{c}", label=f"{name} ({tag})")
        axs[2].plot(tr.t, tr.qd[:, 3], ls, color="tab:blue", label=f"phi1dot ({tag})")
        axs[2].plot(tr.t, -tr.qd[:, 4], ls, color="tab:orange", label=f"-phi2dot ({tag})")
        for i in range(tr.lam.shape[1]):
            axs[3].plot(tr.t, tr.lam[:, i], ls, color=WHEEL_COLORS[i % 3], label=f"lambda_{i} ({tag})")
        axs[4].plot(tr.t, np.linalg.norm(tr.qd, axis=1), ls, color="k", label=tag)
        for i in range(tr.slipping.shape[1]):
            axs[5].step(tr.t, i + 0.8 * tr.slipping[:, i], ls, where="post", color=WHEEL_COLORS[i % 3],
                        label=f"wheel {i} ({tag})")
    first = next(iter(trajs.values()))
    for i in range(first.lam.shape[1]):
        b = first.mus[i] * first.normal[0, i]
        axs[3].axhline(b, color=WHEEL_COLORS[i % 3], lw=0.6, ls=":")
        axs[3].axhline(-b, color=WHEEL_COLORS[i % 3], lw=0.6, ls=":")
    titles = ("(a) joint angles [rad]", "(b) body velocities", "(c) joint rates [rad/s]",
              "(d) wheel forces lambda_i [N] (dotted: +-mu_i N_i)", "(e) |qdot| (Fig. 13c)",
              "(f) slipping (wheel i: i + 0.8 while slipping)")
    for ax, title in zip(axs, titles):
        for eng, tr in trajs.items():
            if tr.t_singular is not None:
                ax.axvline(tr.t_singular, ls=":" if eng == "analytic" else "-.", color="gray", lw=0.8)
        ax.set(xlabel="t [s]", title=title)
        ax.legend(fontsize=6)
    return save(fig, out / "torque_input.png")


def cmd_torque(a: argparse.Namespace) -> int:
    """`snake torque` (module docstring)."""
    from snake_mj.studies.store import atomic_write_text, check_output_dir

    torques = torques_from_args(a)
    t_end = _t_end(a, torques)
    if not (math.isfinite(a.dt) and a.dt > 0):
        raise ValueError(f"--dt must be > 0, got {a.dt!r}")
    robot = robot_from_args(a)
    out_dir = check_output_dir(a.out) if a.out is not None else None
    out, trajs = run_torque(a.engine, robot, torques, t_end, a.dt)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        out["figure"] = str(torque_figure(trajs, out_dir))
        atomic_write_text(out_dir / "torque.json", json.dumps(out, allow_nan=False, indent=1))
    if a.json:
        print(json.dumps(out, allow_nan=False))
    else:
        print(f"t_singular: {out['t_singular']}" + (f", agreement {out['agreement']}" if "agreement" in out else ""))
        for eng, e in out["engines"].items():
            print(f"  {eng:>8}: crossed {e['crossed']}, slip % {[round(x, 2) for x in e['slip_percent']]}, "
                  f"max |qdot| {e['max_qdot']:.4g}, max |lambda| {e['max_abs_lambda']:.4g} N, "
                  f"Delta d / l {e['delta_d_over_l']:.5g}, wall {e['wall_s']:.2f} s")
        if "no_slip" in out:
            ns = out["no_slip"]
            verdict = "holds" if ns["holds"] else f"fails (from t = {ns['first_violation_t']:.4g} s)"
            print(f"  no-slip run (Appendix C): t_singular {ns['t_singular']}, max |lambda_i| / mu_i N_i "
                  f"{[round(x, 3) for x in ns['coulomb_ratio']]}: the no-slip assumption {verdict}")
    return 0
