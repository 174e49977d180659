"""The Trajectory and CycleMetrics result types, shared by the analytic and MuJoCo engines."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass
class Trajectory:
    """A sampled run of the robot, in the paper's coordinates and sign conventions.

    A chain of N links (N = 3: the paper's robot) has n = N + 2 coordinates and N wheels.
    t: (S,) times [s], non-decreasing. An event time may appear twice: the sample just before
       the mode switch and the one just after it (so piecewise-constant quantities are exact).
    q: (S, N + 2) generalized coordinates (x, y, theta, phi_1 .. phi_{N-1}) (Section 2).
    qd: (S, N + 2) their time derivatives.
    lam: (S, N) lateral wheel forces lambda_i [N]: the ground's force on wheel i along u_i
         (Eq. 2), so that they enter the dynamics as W(q)^T Lambda (Eq. 13).
    slip_velocity: (S, N) v_i = w_i(q) . qdot [m/s] (Eq. 3).
    slipping: (S, N) bool; sample k's flag holds on [t_k, t_{k+1}).
    period: the gait period T = 2 pi / omega [s].
    tau: (S, N - 1) joint torques [N m], or None if the engine does not report them.
    normal: (S, N) normal force N_i(t) on wheel i [N] (with wheel pairs: the axle's total), or None
         where it is the paper's constant m_i g (Section 4).
    friction_at_bound: (S, N) bool, the friction force at the Coulomb bound |F_t,i| = mu_i N_i (up to the
         engine's slack), for an engine whose slip flags are not that already (MuJoCo: its ``slipping`` is
         slip as motion, docs/design.md "Slip %: one meaning"); None elsewhere.
    engine: "analytic" or "mujoco".
    info: free-form engine details (event log, solver statistics).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    lam: np.ndarray
    slip_velocity: np.ndarray
    slipping: np.ndarray
    period: float
    tau: np.ndarray | None = None
    engine: str = "analytic"
    info: dict = field(default_factory=dict)
    normal: np.ndarray | None = None
    friction_at_bound: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.t)
        wheels = self.lam.shape[1] if self.lam.ndim == 2 else -1
        shapes = [("q", wheels + 2), ("qd", wheels + 2), ("lam", wheels), ("slip_velocity", wheels),
                  ("slipping", wheels)] + ([("tau", wheels - 1)] if self.tau is not None else []) + \
                 ([("normal", wheels)] if self.normal is not None else []) + \
                 ([("friction_at_bound", wheels)] if self.friction_at_bound is not None else [])
        for name, cols in shapes:
            a = getattr(self, name)
            if wheels < 2 or a.shape != (n, cols):
                raise ValueError(f"Trajectory.{name} has shape {a.shape}, expected ({n}, {cols}) for a chain "
                                 f"of {wheels} links")
        if n and np.any(np.diff(self.t) < 0):
            raise ValueError("Trajectory.t must be non-decreasing")

    @property
    def n_links(self) -> int:
        return self.lam.shape[1]

    def window(self, t0: float, t1: float) -> Trajectory:
        """The samples with t0 <= t <= t1 (inclusive, with a relative tolerance on the ends)."""
        eps = 1e-12 * max(1.0, abs(t1))
        m = (self.t >= t0 - eps) & (self.t <= t1 + eps)
        return Trajectory(self.t[m], self.q[m], self.qd[m], self.lam[m], self.slip_velocity[m],
                          self.slipping[m], self.period,
                          None if self.tau is None else self.tau[m], self.engine, dict(self.info),
                          None if self.normal is None else self.normal[m],
                          None if self.friction_at_bound is None else self.friction_at_bound[m])


@dataclass(frozen=True)
class CycleMetrics:
    """Per-period quantities of Section 5.1 (all on one period [t0, t0 + T]).

    delta_d_over_l: |Delta r0| / l, net displacement of the body link's centre per period.
    delta_theta: theta(t0+T) - theta(t0) [rad], counter-clockwise positive.
    slip_percent: percentage of the period each wheel (0 .. N-1) spends slipping (Fig. 9a); None for a wheel a
        soft engine cannot resolve (analytic.slip_estimate; the reason in info["slip_unresolved"]).
    d_p_over_l: Delta r0 . e_bar / l, signed projection on the mean heading (Eq. 21).
    gamma: angle between Delta r0 and e_bar [rad], in [0, pi] (Eq. 21).
    kappa: normalized curvature l Delta theta / Delta d (Fig. 9d).
    mean_speed: Delta d / T [m/s] (= Delta d omega / 2 pi, Section 5.1).
    """

    delta_d_over_l: float
    delta_theta: float
    slip_percent: tuple[float | None, ...]
    d_p_over_l: float
    gamma: float
    kappa: float
    mean_speed: float

    def as_dict(self) -> dict:
        """Plain dict; undefined values (gamma, kappa when Delta d = 0) become None (JSON null)."""
        d = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}
        d["slip_percent"] = list(self.slip_percent)
        return d


@dataclass
class PeriodicResult:
    """A periodic steady state found by an engine, with the metrics of its measured period.

    metrics: CycleMetrics of the last simulated period.
    periods: number of periods simulated (transient included).
    converged: whether the engine's periodicity criterion was met within its cap.
    trajectory: the measured (last) period.
    engine, omega: which engine, at which gait frequency.
    wall_s: wall-clock seconds spent.
    info: engine-specific details (criterion, residual, method ...), JSON-serialisable.
    """

    metrics: CycleMetrics
    periods: int
    converged: bool
    trajectory: Trajectory
    engine: str
    omega: float
    wall_s: float = 0.0
    info: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        """The `snake periodic --json` object (docs/design.md key names)."""
        out = {"engine": self.engine, "omega": self.omega}
        out.update(self.metrics.as_dict())
        out.update({"periods": self.periods, "converged": bool(self.converged), "wall_s": self.wall_s})
        for k in ("method", "floquet", "stable", "normal_force_ratio", "friction_usage", "branch", "section_mode",
                  # the time-stepping engine (analytic.timestep): its grid and, with --converge, the error bars
                  "steps_per_period", "delta_d_error", "observed_order", "slip_percent_error", "levels",
                  # the engine's slip floor (l omega) and, for a soft engine, why a wheel's slip % is null and
                  # the creep it was read against (analytic.slip_estimate); slip % as motion at the common floor
                  # every engine resolves; the friction-at-the-cone count (docs/design.md, "Slip %")
                  "slip_floor", "slip_unresolved", "slip_creep", "slip_percent_common", "slip_percent_force",
                  # MuJoCo: where its run started (snake_mj.mujoco_engine.sim.start_state), how far its servos
                  # missed the gait in the measured period [rad] (sim.shape_error)
                  "start", "shape_error"):
            if k in self.info:
                out[k] = self.info[k]
        if self.engine == "analytic" and "branch" not in out and self.info.get("method") == "transient":
            out["branch"] = "periodic"  # periodic.periodic_solution always starts from the paper's initial condition
        return out
