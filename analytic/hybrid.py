"""Event-driven stick-slip integration under Coulomb bounds (Section 4, Eq. 18-20).

The reference driver: scipy's solve_ivp (DOP853, public API) for the smooth segments, its event
location plus interior checks, and scipy's brentq. The physics - dynamics, event functions, Coulomb
consistency, projection, mode selection - is analytic.physics, shared with the compiled driver
(analytic.fast_kernel); thresholds are HybridOptions fields, the same for both.

State y = (x, y, theta, xdot, ydot, thetadot) of the body link; the shape phi(t) is prescribed by
the gait. A mode is a tuple of N wheel states: 0 = sticking, +1/-1 = slipping with sgn(v_i) = +1/-1.

Within a mode the smooth dynamics is integrated with DOP853; terminal events are
  sticking wheel i:  mu_i N_i - |lambda_i| = 0  (the force reaches the Coulomb bound, Eq. 18),
  slipping wheel i:  sgn_i * v_i = 0            (the slip velocity vanishes, Eq. 19),
  and with a LoadGeometry (normal forces coupled to the accelerations, N_i = S_i(t)) one more per axle,
  S_i / (m_i g) = 0: the axle unloads, the chain tips over - outside the model, the run fails there.
At every event the new mode is chosen to be *consistent* (``select_mode``): every wheel at rest
is tried as sticking (|lambda_i| <= mu_i N_i), slipping forwards or slipping backwards (slip
acceleration along the slip, friction opposing it); a candidate must satisfy this both at the
event and a short look-ahead after it (which settles the boundary cases where the force sits
exactly at the bound). With constant normal forces, a positive-definite M_bb and an admissible
stick set the consistent mode is unique (the friction law is the subdifferential of a convex
dissipation), so several events at the same instant are resolved together instead of one after
the other. Which stick sets are admissible: analytic.physics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from analytic import physics
from analytic.body_dynamics import BodyDynamics
from analytic.kinematics import initial_body_velocity
from analytic.options import HybridOptions
from analytic.robot import Robot
from analytic.trajectory import Trajectory

Mode = tuple[int, ...]
ALL_STICK: Mode = (0, 0, 0)

__all__ = ["HybridOptions", "HybridRun", "HybridSimulationError", "Mode", "ALL_STICK", "all_stick", "simulate",
           "select_mode", "project_to_sticking", "initial_state", "check_start",
           "trajectory_from_samples", "sample_grid", "unloaded_error"]


def all_stick(n_links: int) -> Mode:
    """The mode with every wheel sticking."""
    return (0,) * n_links


class HybridSimulationError(RuntimeError):
    """The hybrid integration failed; carries the time, state and mode where it did."""

    def __init__(self, message: str, t: float, y: np.ndarray, mode: Mode) -> None:
        state = np.array2string(np.asarray(y), precision=6)
        super().__init__(f"{message} (t = {t:.12g} s, mode = {mode}, state = {state})")
        self.t, self.y, self.mode = t, np.asarray(y).copy(), mode


@dataclass
class HybridRun:
    """Result of ``simulate``: the recorded trajectory, the end state and mode, and the event log."""

    trajectory: Trajectory | None
    y_end: np.ndarray
    mode_end: Mode
    events: list[dict] = field(default_factory=list)
    slip_time: np.ndarray = field(default_factory=lambda: np.zeros(3))  # seconds each wheel slipped


def initial_state(robot: Robot, gait, t0: float = 0.0) -> np.ndarray:
    """The paper's initial condition (Section 3): q_b(t0) = 0, qdot_b from the no-slip constraints
    (Eq. 6; for N != 3 wheels, analytic.kinematics.initial_body_velocity)."""
    qs, qds, _ = gait.shape(t0)
    qbd = initial_body_velocity(np.r_[0.0, 0.0, 0.0, qs], qds, robot)
    return np.r_[0.0, 0.0, 0.0, qbd]


class _Mode:
    """One mode's right-hand side and event functions, sharing one cached evaluation per (t, y).

    The dynamics is physics.evaluate_mode's: for a forced stick set (three sticking wheels) on the
    constraint manifold, the body velocity that moves the state being Eq. 6's, not the state's own."""

    def __init__(self, dyn: BodyDynamics, mode: Mode, opt: np.ndarray) -> None:
        self.dyn, self.mode, self.opt = dyn, mode, opt
        self._marr = dyn.mode_array(mode)
        self._key: tuple | None = None
        self._val: tuple | None = None
        bounds = dyn.robot.friction_bounds
        loaded = dyn.robot.load is not None
        self.events = []
        for i in range(dyn.n_links):
            if mode[i] == 0 and loaded:  # mu_i S_i(t): the bound follows the accelerations
                def ev(t, y, i=i):
                    e = self.eval(t, y)
                    return e[5][i] - abs(e[1][i])
            elif mode[i] == 0:
                def ev(t, y, i=i, b=bounds[i]):
                    return b - abs(self.eval(t, y)[1][i])
            else:
                def ev(t, y, i=i, s=mode[i]):
                    return s * self.eval(t, y)[2][i]
            ev.terminal = True
            ev.direction = -1.0
            self.events.append(ev)
        if loaded:  # physics.event_values: an axle's load reaching zero ends the run (unloaded_error)
            weights = dyn.robot.normal_forces
            for i in range(dyn.n_links):
                def ev(t, y, i=i, w=weights[i]):
                    return self.eval(t, y)[6][i] / w
                ev.terminal = True
                ev.direction = -1.0
                self.events.append(ev)

    def eval(self, t: float, y: np.ndarray) -> tuple:
        """(qddot_b, Lambda, v, vdot, body velocity used, mu_i N_i, N_i) at (t, y); NaN where the mode is
        singular."""
        key = (t, y.tobytes())
        if key != self._key:
            d, N = self.dyn, self.dyn.n_links
            ok = physics.evaluate_mode(d.geo, d.gp, self.opt, float(t), np.asarray(y, dtype=float), self._marr,
                                       d.out, d.work)
            out = d.out
            self._val = (out[0, :3].copy() if ok else np.full(3, np.nan),
                         out[1, :N].copy() if ok else np.full(N, np.nan),
                         out[2, :N].copy(), out[3, :N].copy(), d.work[0][physics.ROW_VBODY, :3].copy(),
                         out[5, :N].copy() if ok else np.full(N, np.nan),
                         out[6, :N].copy() if ok else np.full(N, np.nan))
            self._key = key
        return self._val

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        qdd, _, _, _, vb, _, _ = self.eval(t, y)
        return np.array([vb[0], vb[1], vb[2], qdd[0], qdd[1], qdd[2]])


def project_to_sticking(dyn: BodyDynamics, t: float, y: np.ndarray, mode: Mode,
                        opts: HybridOptions | None = None) -> np.ndarray:
    """y with qdot_b moved (M_bb-orthogonally, the least kinetic-energy change) so that every
    sticking wheel has v_i = 0 exactly (physics.project_to_sticking); with ``opts``, a forced stick
    set gets its manifold velocity (the limit at a singular crossing)."""
    args = (dyn.geo, dyn.gp, float(t), np.asarray(y, dtype=float), dyn.mode_array(mode), dyn.work)
    return physics.project_to_sticking(*args) if opts is None else physics.project_to_sticking(*args, opts.as_array())


def start_mode(dyn: BodyDynamics, t: float, y: np.ndarray, mode0: Mode | None, opts: HybridOptions
               ) -> tuple[Mode, float]:
    """The mode a run starts in: mode0 if consistent at (t, y), else a selected one (physics.start_mode)."""
    m0 = np.zeros(dyn.n_links, np.int64)
    if mode0 is None:
        m0[0] = physics.NO_MODE
    else:
        m0[:] = dyn.mode_array(tuple(mode0))
    mode, bad = physics.start_mode(dyn.geo, dyn.gp, opts.as_array(), float(t), np.asarray(y, dtype=float), m0,
                                   dyn.out, dyn.work)
    return tuple(int(c) for c in mode), float(bad)


def select_mode(dyn: BodyDynamics, t: float, y: np.ndarray, prev: Mode | None, opts: HybridOptions,
                lookahead_scale: float = 1.0) -> tuple[Mode, float]:
    """The consistent mode at (t, y) and its residual violation (physics.select_mode: Section 4's
    transition rules over every admissible stick/slip choice of the wheels at rest)."""
    prev_arr = np.zeros(dyn.n_links, np.int64)
    if prev is None:
        prev_arr[0] = physics.NO_MODE
    else:
        prev_arr[:] = prev
    mode, bad = physics.select_mode(dyn.geo, dyn.gp, opts.as_array(), float(t), np.asarray(y, dtype=float),
                                    prev_arr, dyn.out, dyn.work, float(lookahead_scale))
    return tuple(int(c) for c in mode), float(bad)


def _first_hidden_event(m: _Mode, sol, t: float, te: float, n_inner: int, v_scale: float,
                        force_tol: float, event_tol: float) -> float:
    """The earliest event in (t, te) that solve_ivp's step-end sign test missed, else te.

    solve_ivp only compares event functions at step ends, so a force that crosses its Coulomb
    bound and returns within one step (a short dip), or a new slip that stalls again inside the
    first step, goes unseen. Each step is sampled at n_inner interior points of the dense output;
    an event function going negative there (beyond round-off) is root-found from the last sample
    where it was non-negative.
    """
    if n_inner <= 0:
        return te
    steps = sol.t[(sol.t > t) & (sol.t <= te)]
    edges = np.concatenate([[t], steps])
    if edges[-1] < te:
        edges = np.append(edges, te)
    frac = np.arange(1, n_inner + 1) / (n_inner + 1)
    pts = np.concatenate([a + (b - a) * frac for a, b in zip(edges[:-1], edges[1:])] + [[te]])
    pts = pts[pts < te]
    if not len(pts):
        return te
    bounds = m.dyn.robot.friction_bounds
    # The same slack as mode selection's, so what selection accepted is not flagged here.
    tol = [force_tol * bounds[i] if m.mode[i] == 0 else event_tol * v_scale for i in range(len(bounds))]
    tol += [force_tol] * (len(m.events) - len(bounds))  # axle loads, in units of m_i g
    prev_t = t
    for tk in pts:
        yk = sol.sol(tk)
        for i, ev in enumerate(m.events):
            g = ev(tk, yk)
            if g < -tol[i]:
                lo = prev_t
                glo = ev(lo, sol.sol(lo)) if lo > t else max(ev(t, sol.sol(t)), 0.0)
                if glo <= 0.0:
                    return lo
                from scipy.optimize import brentq

                return float(brentq(lambda s, ev=ev: ev(s, sol.sol(s)), lo, tk, xtol=4e-16 * max(1.0, tk),
                                    rtol=4 * np.finfo(float).eps))
        prev_t = tk
    return te


def unloaded_error(robot: Robot, gait, t: float, y: np.ndarray, mode: Mode,
                   options: HybridOptions | None = None) -> HybridSimulationError:
    """The error for a run whose axle loads reach zero at (t, y) in ``mode`` (both drivers): which axle,
    and its load. Outside the model - the chain tips over that side (docs/design.md, "Normal forces")."""
    dyn = BodyDynamics(robot, gait)
    opt = (options or HybridOptions()).as_array()
    physics.evaluate_mode(dyn.geo, dyn.gp, opt, float(t), np.asarray(y, dtype=float), dyn.mode_array(tuple(mode)),
                          dyn.out, dyn.work)
    ratio = dyn.out[6, :dyn.n_links] / robot.normal_forces
    i = int(np.argmin(ratio))
    return HybridSimulationError(f"axle {i} unloads (N_{i} = {ratio[i]:.2g} m_{i} g, down to 0): the chain tips over, "
                                 "outside the model", float(t), y, tuple(mode))


def _check_loaded(m: _Mode, t: float, y: np.ndarray, opts: HybridOptions) -> None:
    """Raise unloaded_error where an axle's load is down to zero (physics.unloaded_axle)."""
    if m.dyn.robot.load is None:
        return
    physics.evaluate_mode(m.dyn.geo, m.dyn.gp, m.opt, float(t), np.asarray(y, dtype=float), m._marr, m.dyn.out,
                          m.dyn.work)
    if physics.unloaded_axle(m.dyn.geo, m.dyn.out) >= 0:
        raise unloaded_error(m.dyn.robot, m.dyn.gait, t, y, m.mode, opts)


def check_start(y0: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """y0 as a float array, after refusing a non-finite state or an empty interval (shared by both kernels)."""
    y0 = np.asarray(y0, dtype=float)
    if y0.shape != (6,) or not np.all(np.isfinite(y0)):
        raise ValueError(f"y0 must be 6 finite numbers (x, y, theta, xdot, ydot, thetadot), got {y0!r}")
    if not t1 > t0:
        raise ValueError(f"need t1 > t0, got [{t0}, {t1}]")
    return y0


def simulate(robot: Robot, gait, t0: float, t1: float, y0: np.ndarray,
             mode0: Mode | None = None, options: HybridOptions | None = None,
             record: bool = True) -> HybridRun:
    """Integrate the hybrid dynamics on [t0, t1] from state y0 (and mode0, or a consistent one).

    Records a Trajectory (uniform samples plus both sides of every event) when ``record``.
    Raises HybridSimulationError (with time, state, mode) on any failure; never returns NaN.
    """
    opts = options or HybridOptions()
    y0 = check_start(y0, t0, t1)
    dyn = BodyDynamics(robot, gait)
    T = gait.period
    tol_violation = opts.consistency_tol
    mode, bad = start_mode(dyn, t0, y0, mode0, opts)
    opt = opts.as_array()
    if bad > tol_violation:
        _check_loaded(_Mode(dyn, mode, opt), t0, y0, opts)
        raise HybridSimulationError(f"no consistent initial mode (violation {bad:.2e})", t0, y0, mode)
    y = project_to_sticking(dyn, t0, y0, mode, opts)
    t = t0
    grid = sample_grid(t0, t1, T, opts.samples_per_period)
    rec_t: list[np.ndarray] = []
    rec_y: list[np.ndarray] = []
    rec_m: list[np.ndarray] = []
    events: list[dict] = []
    slip_time = np.zeros(dyn.n_links)
    max_events = opts.max_events_per_period * max(1.0, (t1 - t0) / T)
    zero_len = 0
    while True:
        m = _Mode(dyn, mode, opt)
        try:
            from scipy.integrate import solve_ivp  # lazily: the compiled driver needs none of scipy
            sol = solve_ivp(m.rhs, (t, t1), y, method="DOP853", rtol=opts.rtol, atol=opts.atol,
                            events=m.events, dense_output=True, max_step=opts.max_step * T,
                            first_step=min(opts.first_step * T, t1 - t))
        except np.linalg.LinAlgError as exc:
            raise HybridSimulationError(f"singular mode dynamics: {exc}", t, y, mode) from exc
        if sol.status < 0:
            raise HybridSimulationError(f"integrator failed: {sol.message}", t, y, mode)
        if sol.status == 1:
            te = min(float(ts[0]) for ts in sol.t_events if len(ts))
        else:
            te = t1
        te = _first_hidden_event(m, sol, t, te, opts.interior_checks, robot.length_scale * gait.omega,
                                 opts.force_tol, opts.event_tol)
        ye = sol.sol(te) if te < sol.t[-1] else sol.y[:, -1]
        if te < t1 and sol.status == 0:
            sol.status = 1  # an event the step-end sign test could not see
        if not np.all(np.isfinite(ye)):
            raise HybridSimulationError("non-finite state", te, ye, mode)
        if sum(c == 0 for c in mode) == 3:  # a forced stick set: its velocity is the manifold's
            ye = project_to_sticking(dyn, te, ye, mode, opts)
        slip_time += (te - t) * np.array([c != 0 for c in mode])
        if record:
            # Segment start (the post-event side of a switch), grid points inside, and, at an
            # event, its pre-event side: flags are then exact under the left-point rule.
            inside = grid[(grid > t) & (grid < te)]
            rec_t.append(np.r_[t, inside, te] if sol.status == 1 else np.r_[t, inside])
            mid = sol.sol(inside).T if len(inside) else np.empty((0, 6))
            pts = [y[None, :], mid] + ([ye[None, :]] if sol.status == 1 else [])
            rec_y.append(np.vstack(pts))
            rec_m.append(np.tile(mode, (len(rec_t[-1]), 1)))
        if sol.status == 0:
            if record:
                rec_t.append(np.array([te]))
                rec_y.append(ye[None, :])
                rec_m.append(np.array([mode]))
            break
        _check_loaded(m, te, ye, opts)
        zero_len = zero_len + 1 if te - t < opts.progress_tol * T else 0
        if zero_len > opts.max_stalls or len(events) > max_events:
            raise HybridSimulationError("event chattering (Zeno-like): no progress in time", te, ye, mode)
        widen = opts.grazing_widening ** min(zero_len, opts.grazing_widening_max)
        new_mode, bad = select_mode(dyn, te, ye, mode, opts, lookahead_scale=widen)
        if bad > tol_violation:
            raise HybridSimulationError(f"no Coulomb-consistent mode after event (violation {bad:.2e})",
                                        te, ye, mode)
        events.append({"t": te, "from": mode, "to": new_mode, "violation": bad})
        y = project_to_sticking(dyn, te, ye, new_mode, opts)
        t, mode = te, new_mode
        if t >= t1:  # the event fell on the end: nothing left to integrate
            ye = y
            if record:
                rec_t.append(np.array([t1]))
                rec_y.append(y[None, :])
                rec_m.append(np.array([mode]))
            break
    traj = None
    if record:
        traj = trajectory_from_samples(robot, gait, np.concatenate(rec_t), np.concatenate(rec_y),
                                       np.concatenate(rec_m), events, options=opts)
    return HybridRun(trajectory=traj, y_end=ye, mode_end=mode, events=events, slip_time=slip_time)


def sample_grid(t0: float, t1: float, T: float, per_period: int) -> np.ndarray:
    """The recorded sample times of a run on [t0, t1] (both drivers): per_period a period, t1 last."""
    grid = t0 + np.arange(0, int(math.floor((t1 - t0) / T * per_period + 1e-9)) + 1) * (T / per_period)
    return np.append(grid[grid < t1 - 1e-12 * T], t1)


def trajectory_from_samples(robot: Robot, gait, t: np.ndarray, y: np.ndarray, modes: np.ndarray,
                            events: list[dict], kernel: str = "reference",
                            options: HybridOptions | None = None) -> Trajectory:
    """A Trajectory from recorded body states and modes (both drivers); forces, slip velocities,
    joint torques and (with a LoadGeometry) the axle loads from physics.sample_outputs - with
    ``options``, of the dynamics the drivers integrated (physics.evaluate_mode: a forced stick set on
    its constraint manifold)."""
    geo, gp = physics.pack_chain(robot), physics.pack_gait(gait)
    n, N = len(t), robot.n_links
    modes = np.ascontiguousarray(modes, dtype=np.int64)
    lam, v, tau, normal = np.empty((n, N)), np.empty((n, N)), np.empty((n, N - 1)), np.empty((n, N))
    args = (geo, gp, np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(y, dtype=float), modes, lam, v, tau,
            normal, physics.make_work(geo))
    if options is None:
        physics.sample_outputs(*args)
    else:
        physics.sample_outputs(*args, options.as_array())
    qs, qds, _ = gait.shape(t)
    info = {"events": [dict(e, **{"from": list(e["from"]), "to": list(e["to"])}) for e in events]}
    if kernel != "reference":
        info["kernel"] = kernel
    return Trajectory(t=t, q=np.column_stack([y[:, :3], np.atleast_2d(qs).T]),
                      qd=np.column_stack([y[:, 3:], np.atleast_2d(qds).T]), lam=lam, slip_velocity=v,
                      slipping=modes != 0, period=gait.period, tau=tau, engine="analytic", info=info,
                      normal=None if robot.load is None else normal)
