"""The time-stepping engine: Moreau-Jean steps with Coulomb's law solved exactly at each step (the arbiter).

The hybrid model (analytic.hybrid, analytic.fast_kernel) locates every stick-slip event and chooses a mode
there; MuJoCo relaxes the contacts. A time-stepping scheme does neither: each step solves Coulomb's law as
a complementarity problem at velocity level (analytic.timestep_kernel, on analytic.physics's M, B, W), and
as h -> 0 it converges at first order to the rigid solution, events and all (Moreau 1988; Jean 1999;
Stewart & Trinkle 1996; Acary & Brogliato 2008). Where the two rigid methods agree to the time stepper's
error bar the rigid answer is settled; MuJoCo's difference from it is then what its compliance adds.

Periodic orbits (``timestep_periodic``): the state at the section t = kT is the normalised body-frame
velocity xi (analytic.periodic.body_frame_velocity; positions by SE(2) symmetry). A few periods from the
paper's initial condition, then Newton on the period map P_h(xi) - xi = 0 (forward-difference dP, Broyden
updates, plain iteration where Newton does not descend). ``converge``: n, 2n, 4n, ... steps per period, each
fixed point started from the last, until Richardson's first-order extrapolation E_k = 2 D(n_k) - D(n_k-1)
of Delta d changes by less than ``converge_rtol``; the result then carries the extrapolated metrics, the
error estimate |E_k - E_k-1| and the observed order log2 |D_k-2 - D_k-1| / |D_k-1 - D_k|.

Slip (``slip_percent``): the share of the period in which a wheel's post-step lateral velocity u+_i is
nonzero, above the creep floor ``creep_floor`` l omega (a sticking wheel's u+_i is zero to round-off,
~1e-15 l omega: the QP's KKT conditions hold exactly on its free set), time-weighted over the steps.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from analytic import physics
from analytic import timestep_kernel as tk
from analytic.metrics import cycle_metrics
from analytic.periodic import body_frame_velocity
from analytic.robot import Robot
from analytic.trajectory import CycleMetrics, PeriodicResult, Trajectory
from analytic.validation import require_positive

_FAILURES = {tk.STEP_QP_FAILED: "the Coulomb QP's active-set solver did not terminate",
             tk.STEP_LOAD_FAILED: "the bounds mu_i S_i(qddot_b) did not reach a fixed point (coupled normal forces)",
             tk.STEP_SINGULAR_M: "M_bb is not positive definite (non-finite state)",
             tk.STEP_UNLOADED: "an axle's normal load fell to zero (the chain tips over: outside the model)",
             tk.STEP_NONFINITE: "the state became non-finite",
             tk.STEP_RECORD_FULL: "the recording buffer overflowed"}


class TimestepError(RuntimeError):
    """A time-stepping run that cannot go on (a failed step, with the time and the reason)."""


@dataclass(frozen=True)
class TimestepOptions:
    """Settings of the time-stepping engine (module docstring).

    steps_per_period: grid steps per period, n (h = T / n); with ``converge`` the first level.
    converge: refine n, ~2n, ~4n, ... (``ladder``: doublings with a jitter; at least four levels) until the
        extrapolated Delta d changes by less than converge_rtol (relative to max(Delta d / l, 0.01)) twice in a row.
    converge_rtol: that tolerance.
    max_steps_per_period: the finest level allowed; past it the point is reported not converged.
    tol: periodicity of each level's fixed point: max |P(xi) - xi| < tol (xi normalised by l omega, omega).
    max_periods: the cap on periods integrated at one level (transient, Newton, differences).
    transient_periods: periods from the paper's initial condition before Newton starts.
    refine: a grid step whose three sticking wheels are within ``singular_band`` of a singular configuration
        (|det W_S,b| / l) is taken as ``refine`` equal steps (1: never).
    singular_band: that band (0: never refine).
    creep_floor: a wheel slips in a step where |u+_i| > creep_floor * l omega (module docstring).
    qp_max_iter: the active-set solver's cap (a failure, never a silent result, when reached).
    fd_step: forward-difference step of dP (on the normalised xi).
    """

    steps_per_period: int = 4096
    converge: bool = False
    converge_rtol: float = 1e-4
    max_steps_per_period: int = 1 << 18
    tol: float = 1e-10
    max_periods: int = 60
    transient_periods: int = 3
    refine: int = 8
    singular_band: float = 0.02
    creep_floor: float = 1e-9
    qp_max_iter: int = 1000
    fd_step: float = 1e-5
    constraint_at_end: bool = True

    def __post_init__(self) -> None:
        for name in ("converge_rtol", "tol", "creep_floor", "fd_step"):
            object.__setattr__(self, name, require_positive(name, getattr(self, name)))
        if not (isinstance(self.singular_band, (int, float)) and math.isfinite(self.singular_band)
                and self.singular_band >= 0):
            raise ValueError(f"singular_band must be finite and >= 0, got {self.singular_band!r}")
        for name, least in (("steps_per_period", 8), ("max_steps_per_period", 8), ("max_periods", 2),
                            ("transient_periods", 0), ("refine", 1), ("qp_max_iter", 10)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {v!r}")
        if not isinstance(self.converge, bool):
            raise ValueError(f"converge must be a bool, got {self.converge!r}")
        if self.max_steps_per_period < self.steps_per_period:
            raise ValueError(f"max_steps_per_period ({self.max_steps_per_period}) < steps_per_period "
                             f"({self.steps_per_period})")

    def as_array(self) -> np.ndarray:
        """The kernel's packed options (analytic.timestep_kernel TO_*)."""
        a = np.zeros(tk.N_TO)
        a[tk.TO_REFINE], a[tk.TO_BAND], a[tk.TO_CREEP], a[tk.TO_MAXIT], a[tk.TO_WEND] = (
            self.refine, self.singular_band, self.creep_floor, self.qp_max_iter, float(self.constraint_at_end))
        return a


class TimeStepper:
    """One robot and gait on the time-stepping kernel: period maps, recorded periods."""

    def __init__(self, robot: Robot, gait, options: TimestepOptions) -> None:
        if gait.n_joints != robot.n_links - 1:
            raise ValueError(f"the gait drives {gait.n_joints} joints but the robot has {robot.n_links} links")
        self.robot, self.gait, self.options = robot, gait, options
        self.geo, self.gp = physics.pack_chain(robot), physics.pack_gait(gait)
        self.opt = options.as_array()
        N = robot.n_links
        self.L = np.zeros(N)
        self.st = np.zeros(N, np.int64)
        self.steps = 0
        self.periods = 0
        self.stats = np.zeros(4)
        self.work, self.sw = physics.make_work(self.geo), tk.make_step_work(self.geo)

    def section_state(self, xi: np.ndarray) -> np.ndarray:
        lw = self.robot.length_scale * self.gait.omega
        return np.array([0.0, 0.0, 0.0, lw * xi[0], lw * xi[1], self.gait.omega * xi[2]])

    def _run(self, y0: np.ndarray, n: int, record: bool, cap: int = 1):
        N = self.robot.n_links
        y = np.array(y0, dtype=float)
        bufs = (np.empty(cap), np.empty((cap, 6)), np.empty((cap, N)), np.empty((cap, N)),
                np.empty((cap, N), np.bool_), np.empty((cap, max(N - 1, 1))), np.empty((cap, N)))
        stats = np.zeros(4)
        code, k = tk.run_steps(self.geo, self.gp, self.opt, 0.0, self.gait.period, n, y, self.L, self.st,
                               record, *bufs, stats, self.work, self.sw)
        self.periods += 1
        self.steps += int(stats[0])
        self.stats = stats
        if code != tk.STEP_OK:
            if code == tk.STEP_RECORD_FULL:
                return None
            raise TimestepError(f"time stepping failed at n = {n} steps per period: {_FAILURES[code]}")
        return y, k, bufs, stats

    def period_map(self, xi: np.ndarray, n: int) -> np.ndarray:
        """P_h(xi): one period of n grid steps from the section state xi, its end state's xi."""
        y, _, _, _ = self._run(self.section_state(xi), n, False)
        return body_frame_velocity(y, self.robot, self.gait.omega)

    def record(self, xi: np.ndarray, n: int) -> tuple[Trajectory, np.ndarray, np.ndarray]:
        """(trajectory, stats, end xi) of one recorded period from xi (every (sub)step's start a sample)."""
        cap = n + 2
        while True:
            L0, st0 = self.L.copy(), self.st.copy()
            got = self._run(self.section_state(xi), n, True, cap)
            if got is not None:
                break
            self.L, self.st = L0, st0
            cap = n * self.options.refine + 2
        y, k, (t, ys, lam, u, slip, tau, normal), stats = got
        qs, qds, _ = self.gait.shape(t[:k])
        N = self.robot.n_links
        has_load = self.robot.load is not None
        traj = Trajectory(t=t[:k].copy(), q=np.column_stack([ys[:k, :3], np.atleast_2d(qs).T]),
                          qd=np.column_stack([ys[:k, 3:], np.atleast_2d(qds).T]), lam=lam[:k].copy(),
                          slip_velocity=u[:k].copy(), slipping=slip[:k].copy(), period=self.gait.period,
                          tau=tau[:k, :N - 1].copy(), engine="timestep", normal=normal[:k].copy() if has_load else None)
        return traj, stats, body_frame_velocity(y, self.robot, self.gait.omega)


def period_map_jacobian(stepper: TimeStepper, xi: np.ndarray, fx: np.ndarray, n: int, step: float) -> np.ndarray:
    """dP_h at xi by forward differences (fx = P_h(xi)): Newton's matrix and the Floquet multipliers' source."""
    d = np.empty((3, 3))
    for c in range(3):
        e = xi.copy()
        e[c] += step
        d[:, c] = (stepper.period_map(e, n) - fx) / step
    return d


def _newton(stepper: TimeStepper, xi: np.ndarray, n: int, opts: TimestepOptions, jac: np.ndarray | None,
            budget: int) -> tuple[np.ndarray, float, np.ndarray | None]:
    """The fixed point of P_h at n steps from xi: (xi, residual, dP). Newton with a forward-difference dP,
    Broyden-updated; where a Newton step does not lower the residual, dP is differenced afresh, and where a
    fresh dP fails too (the active sets still changing), a plain iteration of P (which contracts near a
    stable orbit). At most ``budget`` periods."""
    start = stepper.periods

    def used() -> int:
        return stepper.periods - start

    fx = stepper.period_map(xi, n)
    residual = float(np.max(np.abs(fx - xi)))
    fresh = False
    while residual >= opts.tol and used() < budget:
        if jac is None:
            if used() + 4 > budget:
                break
            jac, fresh = period_map_jacobian(stepper, xi, fx, n, opts.fd_step), True
        try:
            step = np.linalg.solve(jac - np.eye(3), xi - fx)
        except np.linalg.LinAlgError:
            step = fx - xi
        cand = xi + step
        fc = stepper.period_map(cand, n)
        rc = float(np.max(np.abs(fc - cand)))
        if rc < residual:
            dx = cand - xi
            jac = jac + np.outer(fc - fx - jac @ dx, dx) / float(dx @ dx)
            xi, fx, residual, fresh = cand, fc, rc, False
            continue
        if fresh:  # Newton with a fresh dP does not descend: one plain iteration
            xi, fx = fx, stepper.period_map(fx, n)
            residual = float(np.max(np.abs(fx - xi)))
        jac = None
    return xi, residual, jac


@dataclass
class Level:
    """One refinement level: n steps per period, its fixed point's metrics and cost."""

    steps_per_period: int
    metrics: CycleMetrics
    residual: float
    periods: int
    refined_steps: int

    def as_json(self) -> dict:
        return {"steps_per_period": self.steps_per_period, **self.metrics.as_dict(), "residual": self.residual,
                "periods": self.periods, "refined_steps": self.refined_steps}


#: The ladder's jitter: level k has round(n0 2^k JITTER[k]) steps. Events fall at a grid phase that changes with
#: n, and the error of a step that holds one (a slip reversal's one-step stick, a slip onset found a step late)
#: is O(h) with a phase-dependent constant: on n = 2^k alone the phases follow x -> 2x mod 1 and the measured
#: sequence can look smoothly first order while n (D(n) - D) scatters by +-0.15 l over nearby n (the shifted
#: circle at omega = 3.6, n = 4e4 .. 1.1e5). Jittered levels let that scatter show in the error estimate.
LADDER_JITTER = (1.0, 1.09375, 0.9375, 1.046875, 0.96875, 1.078125, 0.953125, 1.03125, 1.0)


def ladder(n0: int, k: int) -> int:
    """Steps per period of level k of the --converge ladder (``LADDER_JITTER``)."""
    return int(round(n0 * 2 ** k * LADDER_JITTER[min(k, len(LADDER_JITTER) - 1)]))


def _extrapolated(levels: list[Level]) -> tuple[CycleMetrics, dict]:
    """Richardson's first-order extrapolation E = (n M(n) - n' M(n')) / (n - n') of the last two levels'
    metrics M (n' < n), with the error estimate and the observed order (module docstring, ``converge``).

    The error estimate is the larger of the last two changes of the extrapolated Delta d: one small change
    can be a coincidence of a pre-asymptotic sequence (measured: the shifted circle at omega = 10 looks first
    order from n = 4096 to 16384 with changes of 5e-8, then jumps by 8e-4 where the grid's phase at a slip
    reversal changes). Slip % is the finest level's: a step count need not converge like Delta d; the change
    from the level before is its error bar."""
    a, b = levels[-2].metrics, levels[-1].metrics
    na, nb = levels[-2].steps_per_period, levels[-1].steps_per_period

    def rich(x: float, y: float, n1: int = na, n2: int = nb) -> float:
        return (n2 * y - n1 * x) / (n2 - n1)

    dd = rich(a.delta_d_over_l, b.delta_d_over_l)
    dth = rich(a.delta_theta, b.delta_theta)
    dp = rich(a.d_p_over_l, b.d_p_over_l)
    gamma = rich(a.gamma, b.gamma) if math.isfinite(a.gamma) and math.isfinite(b.gamma) else b.gamma
    m = CycleMetrics(delta_d_over_l=abs(dd), delta_theta=dth, slip_percent=b.slip_percent, d_p_over_l=dp,
                     gamma=gamma, kappa=dth / dd if dd != 0 else float("nan"),
                     mean_speed=rich(a.mean_speed, b.mean_speed))
    dds = [lv.metrics.delta_d_over_l for lv in levels]
    ns = [lv.steps_per_period for lv in levels]
    ext = [rich(dds[i], dds[i + 1], ns[i], ns[i + 1]) for i in range(len(dds) - 1)]
    info: dict = {"delta_d_error": None, "observed_order": None}
    if len(ext) >= 3:
        info["delta_d_error"] = max(abs(ext[-1] - ext[-2]), abs(ext[-2] - ext[-3]))
    if len(dds) >= 3:
        info["observed_order"] = observed_order(ns[-3:], dds[-3:])
    info["slip_percent_error"] = [abs(x - y) for x, y in zip(a.slip_percent, b.slip_percent)]
    return m, info


def observed_order(ns, values) -> float | None:
    """p of values ~ V + c n^-p from three levels n0 < n1 < n2 (None where the differences do not shrink
    monotonically, i.e. no order can be read: pre-asymptotic or noise-dominated)."""
    (n0, n1, n2), (v0, v1, v2) = ns, values
    d1, d2 = v0 - v1, v1 - v2
    if d1 == 0 or d2 == 0 or (d1 > 0) != (d2 > 0) or abs(d2) >= abs(d1):
        return None
    from scipy.optimize import brentq

    def f(p: float) -> float:
        return (n0 ** -p - n1 ** -p) / (n1 ** -p - n2 ** -p) - d1 / d2

    try:
        return float(brentq(f, 1e-3, 8.0))
    except ValueError:
        return None


def timestep_periodic(robot: Robot, gait, options: TimestepOptions | None = None, xi0=None,
                      **overrides) -> PeriodicResult:
    """The periodic steady state of ``gait`` on ``robot`` by Moreau-Jean time stepping (module docstring).

    ``overrides``: TimestepOptions fields. ``xi0``: a start section state (normalised body-frame velocity)
    instead of the paper's initial condition. info: method, steps_per_period, h, levels (with converge),
    delta_d_error, observed_order, slip_percent_error, residual, floquet + stable (forward-difference dP at
    the finest level), steps, refined_steps, max_stick_velocity (largest |u+| of a sticking wheel, / l omega).
    """
    from analytic.hybrid import initial_state

    opts = replace(options or TimestepOptions(), **overrides)
    start = time.perf_counter()
    stepper = TimeStepper(robot, gait, opts)
    w, T, lsc = gait.omega, gait.period, robot.length_scale
    n0 = n = opts.steps_per_period
    if xi0 is None:
        xi = body_frame_velocity(initial_state(robot, gait), robot, w)
        for _ in range(opts.transient_periods):
            xi = stepper.period_map(xi, n)
    else:
        xi = np.asarray(xi0, dtype=float)
        if xi.shape != (3,) or not np.all(np.isfinite(xi)):
            raise ValueError(f"xi0 must be 3 finite numbers, got {xi0!r}")
    levels: list[Level] = []
    jac = None
    reason = None
    converged = False
    traj = None
    info: dict = {}
    failed: list[dict] = []
    k = 0
    while True:
        p0 = stepper.periods
        xi_new, residual, jac = _newton(stepper, xi, n, opts, jac, opts.max_periods)
        if residual < opts.tol or not opts.converge:
            xi = xi_new
            traj, stats, _ = stepper.record(xi, n)
            levels.append(Level(n, cycle_metrics(traj, 0.0, lsc), residual, stepper.periods - p0, int(stats[1])))
        if residual >= opts.tol:
            why = (f"the section state did not repeat to {opts.tol:g} within {opts.max_periods} periods at "
                   f"{n} steps per period (residual {residual:.2e})")
            if not opts.converge:
                reason = why
                break
            # a level whose fixed point is not found (a slow or rough map at this h) is reported and skipped
            failed.append({"steps_per_period": n, "residual": residual, "periods": stepper.periods - p0})
            xi, jac = xi_new, None  # the finer level goes on from where this one stopped
        elif not opts.converge:
            converged = True
            break
        if len(levels) >= 4:
            m, ext = _extrapolated(levels)
            if ext["delta_d_error"] <= opts.converge_rtol * max(m.delta_d_over_l, 1e-2):
                converged = True
                break
        k += 1
        if ladder(n0, k) > opts.max_steps_per_period:
            est = _extrapolated(levels)[1]["delta_d_error"] if len(levels) >= 4 else None
            reason = (f"Richardson's extrapolation of Delta d did not settle to {opts.converge_rtol:g} (relative) "
                      f"by {n} steps per period (max_steps_per_period; "
                      + (f"error estimate {est:.2e}" if est is not None else
                         f"{len(levels)} levels converged, {len(failed)} did not") + ")")
            break
        n = ladder(n0, k)
    if not levels:  # no level found its fixed point: the last period run is reported, not converged (exit 3)
        n = failed[-1]["steps_per_period"]
        traj, stats, _ = stepper.record(xi, n)
        levels.append(Level(n, cycle_metrics(traj, 0.0, lsc), failed[-1]["residual"], 0, int(stats[1])))
        reason = (reason or "") + "; no level of the ladder found a periodic orbit: the metrics are the last period's"
    metrics = levels[-1].metrics
    if opts.converge and len(levels) >= 2:
        metrics, info = _extrapolated(levels)
    elif opts.converge:
        info = {"delta_d_error": None, "observed_order": None}
    # Floquet multipliers: a fresh forward-difference dP at the finest converged level.
    n = levels[-1].steps_per_period
    mu = np.linalg.eigvals(period_map_jacobian(stepper, xi, stepper.period_map(xi, n), n, opts.fd_step))
    info.update({
        "method": "timestep-converged" if opts.converge else "timestep",
        "steps_per_period": n, "h": T / n, "residual": levels[-1].residual, "tol": opts.tol,
        "section_state": [float(c) for c in xi], "steps": stepper.steps,
        "refined_steps": levels[-1].refined_steps, "refine": opts.refine, "singular_band": opts.singular_band,
        "creep_floor": opts.creep_floor,
        "max_stick_velocity": float(stepper.stats[3] / (lsc * w)),
        "floquet": [float(m.real) if abs(m.imag) < 1e-9 else [float(m.real), float(m.imag)] for m in mu],
        "stable": bool(np.max(np.abs(mu)) < 1.0),
    })
    if opts.converge:
        info["levels"] = [lv.as_json() for lv in levels]
        info["failed_levels"] = failed
    if reason:
        info["reason"] = reason
    return PeriodicResult(metrics=metrics, periods=stepper.periods, converged=converged, trajectory=traj,
                          engine="timestep", omega=w, wall_s=time.perf_counter() - start, info=info)


def warm() -> None:
    """Compile (or load from numba's cache) the time-stepping kernel in this process."""
    from analytic.gaits import preset_gait
    from analytic.robot import RobotParams

    st = TimeStepper(RobotParams(), preset_gait("shifted-circle", 3.6), TimestepOptions(steps_per_period=8))
    st.record(np.zeros(3), 8)
