"""Dynamics under prescribed joint torques, no slip (Appendix C, Fig. 13)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analytic.dynamics import torque_input_accelerations
from analytic.robot import RobotParams


@dataclass(frozen=True)
class TorqueRun:
    """t (N,), q (N, 5), qd (N, 5) of the torque-driven robot; t_singular: first time phi1 = phi2 (or None)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    t_singular: float | None
    qd_singular: np.ndarray | None


def simulate_torque_input(robot: RobotParams, tau: tuple[float, float], q0: np.ndarray,
                          qd0: np.ndarray, t_end: float, n_samples: int = 500,
                          stop_at_singularity: bool = False) -> TorqueRun:
    """Integrate M qddot + B = E tau + W^T Lambda with W qdot = 0 (Eq. 13, 15) under constant tau.

    The 8x8 system of Appendix C is never singular, so this runs straight through phi1 = phi2;
    the crossing time is located as an event.
    """
    tau_v = np.asarray(tau, dtype=float)
    if tau_v.shape != (2,) or not np.all(np.isfinite(tau_v)):
        raise ValueError(f"tau must be two finite torques [N m], got {tau!r}")
    if not t_end > 0:
        raise ValueError(f"t_end must be > 0, got {t_end!r}")

    def rhs(t: float, s: np.ndarray) -> np.ndarray:
        qdd, _ = torque_input_accelerations(s[:5], s[5:], tau_v, robot)
        return np.r_[s[5:], qdd]

    def crossing(t: float, s: np.ndarray) -> float:
        return s[3] - s[4]

    crossing.terminal = stop_at_singularity
    s0 = np.r_[np.asarray(q0, float), np.asarray(qd0, float)]
    from scipy.integrate import solve_ivp  # lazily: see analytic.kinematics
    sol = solve_ivp(rhs, (0.0, t_end), s0, method="DOP853", rtol=1e-10, atol=1e-12, events=crossing,
                    t_eval=np.linspace(0.0, t_end, n_samples), dense_output=True)
    if sol.status < 0:
        raise RuntimeError(f"torque-input integration failed: {sol.message}")
    ts = sol.t_events[0]
    return TorqueRun(t=sol.t, q=sol.y[:5].T, qd=sol.y[5:].T,
                     t_singular=float(ts[0]) if len(ts) else None,
                     qd_singular=sol.y_events[0][0][5:] if len(ts) else None)


def paper_appendix_c(robot: RobotParams | None = None, t_end: float = 1.0) -> TorqueRun:
    """Appendix C's run: q_b(0) = 0, phi1(0) = -phi2(0) = pi/4, qdot(0) = 0, tau1 = tau2 = 0.05 N m.

    The paper prints 0.05 N.mm; only 0.05 N.m reaches phi1 = phi2 near its t_s = 0.49 s
    (0.05 N.mm would take sqrt(1000) times as long: from rest t scales exactly as tau^-1/2), so N.m is
    what it simulated.
    """
    q0 = np.array([0.0, 0.0, 0.0, 0.25 * np.pi, -0.25 * np.pi])
    return simulate_torque_input(robot or RobotParams(), (0.05, 0.05), q0, np.zeros(5), t_end)
