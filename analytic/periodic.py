"""Periodic steady state by simulating period after period (Section 5.1).

From the paper's initial condition (q_b(0) = 0, body velocity from the no-slip constraints) the
hybrid dynamics is run one period at a time until the body-frame velocity at the section
t = kT repeats: max(|R(-theta)(xdot, ydot)| diff / (l omega), |thetadot diff| / omega) < tol,
with the same stick-slip mode. By SE(2) symmetry that body-frame velocity (plus the mode) is the
whole state at the section, so its repetition means the orbit is periodic up to a rigid motion.
"""

from __future__ import annotations

import math
import time

import numpy as np

from analytic.gaits import Gait
from analytic.hybrid import HybridOptions, initial_state, simulate
from analytic.metrics import cycle_metrics, flag_coulomb, normal_force_ratio
from analytic.robot import RobotParams
from analytic.trajectory import PeriodicResult


def body_frame_velocity(y: np.ndarray, robot: RobotParams, omega: float) -> np.ndarray:
    """(R(-theta) (xdot, ydot) / (l omega), thetadot / omega): the normalised body-frame velocity."""
    c, s = math.cos(y[2]), math.sin(y[2])
    return np.array([(c * y[3] + s * y[4]) / (robot.l * omega),
                     (-s * y[3] + c * y[4]) / (robot.l * omega), y[5] / omega])


def periodic_solution(robot: RobotParams, gait: Gait, tol: float = 1e-8, max_periods: int = 200,
                      options: HybridOptions | None = None) -> PeriodicResult:
    """Run periods from the paper's initial condition until the section state repeats to ``tol``.

    Metrics are those of the last period simulated. ``converged`` is False if ``max_periods`` ran
    out first (the metrics are then of the last period, and info["residual"] says how far off).
    """
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be finite and > 0, got {tol!r}")
    if max_periods < 2:
        raise ValueError(f"max_periods must be >= 2, got {max_periods!r}")
    start = time.perf_counter()
    T = gait.period
    y = initial_state(robot, gait)
    mode = None
    prev = body_frame_velocity(y, robot, gait.omega)
    prev_mode = None
    converged = False
    residual = math.inf
    k = 0
    while k < max_periods:
        t0 = k * T
        # Record every period: the one that turns out converged is the one measured.
        run = simulate(robot, gait, t0, t0 + T, y, mode, options, record=True)
        k += 1
        cur = body_frame_velocity(run.y_end, robot, gait.omega)
        residual = float(np.max(np.abs(cur - prev)))
        start_mode = run.trajectory.slipping[0]
        if k >= 2 and residual < tol and prev_mode is not None and np.array_equal(start_mode, prev_mode):
            converged = True
        y, mode, prev, prev_mode = run.y_end, run.mode_end, cur, start_mode
        if converged:
            break
    metrics = cycle_metrics(run.trajectory, (k - 1) * T, robot.l)
    measured = run.trajectory.window((k - 1) * T, k * T)
    return flag_coulomb(PeriodicResult(
        metrics=metrics, periods=k, converged=converged, trajectory=run.trajectory,
        engine="analytic", omega=gait.omega, wall_s=time.perf_counter() - start,
        info={"residual": residual, "tol": tol, "method": "transient",
              "events_last_period": len(run.events), "normal_force_ratio": normal_force_ratio(measured, robot)},
    ), robot)
