"""Torque input from Appendix C's start in both engines (Appendix C, Fig. 13), with slip: the study behind
`snake torque` and the report's "Torque input" paragraph.

Engines: the torque-input hybrid model (analytic.torque_hybrid) and the MuJoCo motor model
(snake_mj.mujoco_engine.torque). The JSON (docs/design.md, "Torque input"): per engine "t_singular"
(first phi1 = phi2 [s], or null), "agreement" (their relative difference, with both), slip %, max
|qdot|, max |lambda|, the body's displacement, and for constant torques Appendix C's own no-slip run
checked against the Coulomb bounds ("no_slip").
"""

from __future__ import annotations

import time

import numpy as np

from analytic.robot import Robot
from analytic.torque_hybrid import TorqueInput, TorqueTrajectory, appendix_c_start

TORQUE_ENGINES = ("analytic", "mujoco", "both")


#: A joint folds its link onto its neighbour at |phi_j| = pi; beyond it the links have passed through each other,
#: which neither engine models (no link collisions): a run that gets there is flagged, not shown as ordinary.
FOLD_ANGLE = np.pi


def physical_range(tr: TorqueTrajectory) -> dict:
    """{"max_abs_phi": per joint, "physical": whether every |phi_j| stayed below FOLD_ANGLE, "validity": why not}
    (issue 20, item 4: a run that leaves the model's physical range is flagged in the JSON and the report)."""
    phi = np.abs(tr.q[:, 3:])
    peak = [float(x) for x in phi.max(axis=0)]
    bad = [j for j, x in enumerate(peak) if x >= FOLD_ANGLE]
    why = None
    if bad:
        j = bad[0]
        k = int(np.argmax(phi[:, j] >= FOLD_ANGLE))
        why = (f"|phi_{j + 1}| reaches {peak[j]:.2f} rad (first pi at t = {tr.t[k]:.3g} s): link {j + 1} passes "
               "through its neighbour, which the model does not resolve (no link collisions)")
    return {"max_abs_phi": peak, "physical": not bad, "validity": why}


def engine_summary(tr: TorqueTrajectory, robot: Robot, wall_s: float) -> dict:
    """The JSON of one engine's run (docs/design.md, "Torque input")."""
    d = tr.q[-1, :2] - tr.q[0, :2]
    ratio = tr.coulomb_ratio()
    out = {
        **physical_range(tr),
        "t_singular": tr.t_singular,
        "crossed": tr.t_singular is not None,
        "qd_singular": None if tr.qd_singular is None else [float(x) for x in tr.qd_singular],
        "slip_percent": [float(x) for x in tr.slip_percent()],
        "max_qdot": tr.max_speed(),
        # the same motion in units: the body's speed [m/s] and the fastest joint [rad/s] (max_qdot mixes both)
        "max_body_speed": float(np.max(np.hypot(tr.qd[:, 0], tr.qd[:, 1]))),
        "max_joint_rate": float(np.max(np.abs(tr.qd[:, 3:]))),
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
        raise ValueError(f"engine must be one of {', '.join(TORQUE_ENGINES)}, got {engine!r}")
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
