"""Event-driven stick-slip integration under Coulomb bounds (Section 4, Eq. 18-20).

State y = (x, y, theta, xdot, ydot, thetadot); the shape (phi1, phi2) is prescribed by the gait.
A mode is a triple of wheel states: 0 = sticking, +1/-1 = slipping with sgn(v_i) = +1/-1.

Within a mode the smooth dynamics is integrated with DOP853; terminal events are
  sticking wheel i:  mu_i N_i - |lambda_i| = 0  (the force reaches the Coulomb bound, Eq. 18),
  slipping wheel i:  sgn_i * v_i = 0            (the slip velocity vanishes, Eq. 19).
At every event the new mode is chosen to be *consistent* (``select_mode``): every wheel at rest
is tried as sticking (|lambda_i| <= mu_i N_i), slipping forwards or slipping backwards (slip
acceleration along the slip, friction opposing it); a candidate must satisfy this both at the
event and a short look-ahead after it (which settles the boundary cases where the force sits
exactly at the bound). With constant normal forces and a positive-definite M_bb the consistent
mode is unique (the friction law is the subdifferential of a convex dissipation), so
several events at the same instant are resolved together instead of one after the other.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from analytic.body_dynamics import BodyDynamics
from analytic.gaits import Gait
from analytic.kinematics import kinematic_body_velocity
from analytic.robot import RobotParams
from analytic.trajectory import Trajectory

Mode = tuple[int, int, int]
ALL_STICK: Mode = (0, 0, 0)


class HybridSimulationError(RuntimeError):
    """The hybrid integration failed; carries the time, state and mode where it did."""

    def __init__(self, message: str, t: float, y: np.ndarray, mode: Mode) -> None:
        state = np.array2string(np.asarray(y), precision=6)
        super().__init__(f"{message} (t = {t:.12g} s, mode = {mode}, state = {state})")
        self.t, self.y, self.mode = t, np.asarray(y).copy(), mode


@dataclass(frozen=True)
class HybridOptions:
    """Numerical settings of the hybrid integrator.

    rtol, atol: DOP853 tolerances (atol on metres and m/s; the robot is ~0.1 m, ~1 m/s).
    samples_per_period: uniform samples recorded per period (events are recorded on top).
    rest_tol: |v_i| below rest_tol * l * omega counts as "at rest" when choosing a mode.
    force_tol: relative slack on the Coulomb bound when checking a sticking wheel.
    lookahead: look-ahead after an event, as a fraction of the period T.
    max_events_per_period: guard against Zeno chattering.
    max_step, first_step: DOP853 step limits as fractions of T. A small first step keeps a slip that
        starts and stalls again within one step from being stepped over; max_step bounds how short
        an excursion past a Coulomb bound can hide between event checks.
    interior_checks: event functions are also checked at this many points inside every step
        (``_first_hidden_event``), since solve_ivp only checks at step ends.
    """

    rtol: float = 1e-10
    atol: float = 1e-12
    samples_per_period: int = 256
    rest_tol: float = 1e-7
    force_tol: float = 1e-9
    lookahead: float = 1e-8
    max_events_per_period: int = 2000
    max_step: float = 1.0 / 64
    first_step: float = 1e-4
    interior_checks: int = 3


@dataclass
class HybridRun:
    """Result of ``simulate``: the recorded trajectory, the end state and mode, and the event log."""

    trajectory: Trajectory | None
    y_end: np.ndarray
    mode_end: Mode
    events: list[dict] = field(default_factory=list)
    slip_time: np.ndarray = field(default_factory=lambda: np.zeros(3))


def initial_state(robot: RobotParams, gait: Gait, t0: float = 0.0) -> np.ndarray:
    """The paper's initial condition (Section 3): q_b(t0) = 0, qdot_b from the no-slip constraints (Eq. 6)."""
    qs, qds, _ = gait.shape(t0)
    qbd = kinematic_body_velocity(np.r_[0.0, 0.0, 0.0, qs], qds, robot)
    return np.r_[0.0, 0.0, 0.0, qbd]


class _Mode:
    """One mode's right-hand side and event functions, sharing one cached evaluation per (t, y)."""

    def __init__(self, dyn: BodyDynamics, mode: Mode) -> None:
        self.dyn, self.mode = dyn, mode
        self._key: tuple | None = None
        self._val: tuple | None = None
        bounds = dyn.robot.friction_bounds
        self.events = []
        for i in range(3):
            if mode[i] == 0:
                def ev(t, y, i=i, b=bounds[i]):
                    return b - abs(self.eval(t, y)[1][i])
            else:
                def ev(t, y, i=i, s=mode[i]):
                    return s * self.eval(t, y)[2][i]
            ev.terminal = True
            ev.direction = -1.0
            self.events.append(ev)

    def eval(self, t: float, y: np.ndarray) -> tuple:
        key = (t, y.tobytes())
        if key != self._key:
            self._val = self.dyn.evaluate(t, y, self.mode)
            self._key = key
        return self._val

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        qdd = self.eval(t, y)[0]
        return np.array([y[3], y[4], y[5], qdd[0], qdd[1], qdd[2]])


def _violation(dyn: BodyDynamics, t: float, y: np.ndarray, mode: Mode, from_rest: tuple[int, ...],
               opts: HybridOptions) -> float:
    """How far ``mode`` is from Coulomb-consistent at (t, y): 0 when consistent (relative units)."""
    _, lam, v, vdot = dyn.evaluate(t, y, mode)
    bounds = dyn.robot.friction_bounds
    w = dyn.gait.omega
    scale_a = dyn.robot.l * w * w
    bad = 0.0
    for i in range(3):
        if mode[i] == 0:
            bad = max(bad, (abs(lam[i]) - bounds[i] * (1.0 + opts.force_tol)) / bounds[i])
        elif i in from_rest:
            # A wheel starting to slip must accelerate along its slip (friction opposes it).
            bad = max(bad, -mode[i] * vdot[i] / scale_a)
        else:
            bad = max(bad, -mode[i] * v[i] / (dyn.robot.l * w))
    return bad


def _rk4(f, t: float, y: np.ndarray, dt: float, n: int = 2) -> np.ndarray:
    h = dt / n
    for _ in range(n):
        k1 = f(t, y)
        k2 = f(t + h / 2, y + h / 2 * k1)
        k3 = f(t + h / 2, y + h / 2 * k2)
        k4 = f(t + h, y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
    return y


def project_to_sticking(dyn: BodyDynamics, t: float, y: np.ndarray, mode: Mode) -> np.ndarray:
    """y with qdot_b moved (M_bb-orthogonally, the least kinetic-energy change) so that every
    sticking wheel has v_i = 0 exactly; removes integration drift of the no-slip constraints."""
    stick = [i for i in range(3) if mode[i] == 0]
    if not stick:
        return y
    wb, wsqd, Mbb = dyn.constraint_rows(t, y)
    Ws = wb[stick]
    resid = Ws @ y[3:] + wsqd[stick]
    MinvWt = np.linalg.solve(Mbb, Ws.T)
    corr = MinvWt @ np.linalg.lstsq(Ws @ MinvWt, resid, rcond=None)[0]
    out = y.copy()
    out[3:] -= corr
    return out


def select_mode(dyn: BodyDynamics, t: float, y: np.ndarray, prev: Mode | None,
                opts: HybridOptions, lookahead_scale: float = 1.0) -> tuple[Mode, float]:
    """The consistent mode at (t, y) and its residual violation (Section 4 transition rules).

    Wheels moving laterally keep slipping against their velocity. Each wheel at rest
    (|v_i| < rest_tol l omega) may stick, or slip either way; all 3^k combinations are checked
    at t and after a short look-ahead with the candidate's own dynamics, and the least-violating
    one is taken (ties: more sticking wheels, then the previous mode). A grazing contact (force
    touching its bound with zero rate) is invisible to a very short look-ahead; the caller widens
    it (``lookahead_scale``) when the chosen mode fails at once.
    """
    w = dyn.gait.omega
    v = dyn.evaluate(t, y, prev or ALL_STICK)[2]
    rest = tuple(i for i in range(3) if abs(v[i]) < opts.rest_tol * dyn.robot.l * w)
    forced = [0 if i in rest else int(math.copysign(1, v[i])) for i in range(3)]
    delta = opts.lookahead * lookahead_scale * dyn.gait.period
    best: tuple | None = None
    for choice in itertools.product((0, 1, -1), repeat=len(rest)):
        mode = list(forced)
        for i, c in zip(rest, choice):
            mode[i] = c
        mode = tuple(mode)
        y0 = project_to_sticking(dyn, t, y, mode)
        bad = _violation(dyn, t, y0, mode, rest, opts)
        if bad < 1e-3:  # worth a look-ahead
            f = _Mode(dyn, mode).rhs
            y1 = _rk4(f, t, y0, delta)
            bad = max(bad, _violation(dyn, t + delta, y1, mode, rest, opts))
        key = (max(bad, 0.0), -sum(1 for c in mode if c == 0), mode != prev)
        if best is None or key < best[0]:
            best = (key, mode)
    assert best is not None
    return best[1], best[0][0]


def _first_hidden_event(m: _Mode, sol, t: float, te: float, n_inner: int, v_scale: float,
                        force_tol: float) -> float:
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
    tol = [force_tol * bounds[i] if m.mode[i] == 0 else 1e-12 * v_scale for i in range(3)]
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
                return float(brentq(lambda s, ev=ev: ev(s, sol.sol(s)), lo, tk, xtol=4e-16 * max(1.0, tk),
                                    rtol=4 * np.finfo(float).eps))
        prev_t = tk
    return te


def check_start(y0: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """y0 as a float array, after refusing a non-finite state or an empty interval (shared by both kernels)."""
    y0 = np.asarray(y0, dtype=float)
    if y0.shape != (6,) or not np.all(np.isfinite(y0)):
        raise ValueError(f"y0 must be 6 finite numbers (x, y, theta, xdot, ydot, thetadot), got {y0!r}")
    if not t1 > t0:
        raise ValueError(f"need t1 > t0, got [{t0}, {t1}]")
    return y0


def simulate(robot: RobotParams, gait: Gait, t0: float, t1: float, y0: np.ndarray,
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
    tol_violation = 1e-6
    if mode0 is None:
        mode0, bad = select_mode(dyn, t0, y0, None, opts)
        if bad > tol_violation:
            raise HybridSimulationError(f"no consistent initial mode (violation {bad:.2e})", t0, y0, mode0)
    mode = mode0
    y = project_to_sticking(dyn, t0, y0, mode)
    t = t0
    n_samp = opts.samples_per_period
    grid = t0 + np.arange(0, int(math.floor((t1 - t0) / T * n_samp + 1e-9)) + 1) * (T / n_samp)
    grid = grid[grid < t1 - 1e-12 * T]
    grid = np.append(grid, t1)
    rec_t: list[np.ndarray] = []
    rec_y: list[np.ndarray] = []
    rec_m: list[np.ndarray] = []
    events: list[dict] = []
    slip_time = np.zeros(3)
    max_events = opts.max_events_per_period * max(1.0, (t1 - t0) / T)
    zero_len = 0
    while True:
        m = _Mode(dyn, mode)
        try:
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
        te = _first_hidden_event(m, sol, t, te, opts.interior_checks, dyn.robot.l * gait.omega, opts.force_tol)
        ye = sol.sol(te) if te < sol.t[-1] else sol.y[:, -1]
        if te < t1 and sol.status == 0:
            sol.status = 1  # an event the step-end sign test could not see
        if not np.all(np.isfinite(ye)):
            raise HybridSimulationError("non-finite state", te, ye, mode)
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
        zero_len = zero_len + 1 if te - t < 1e-12 * T else 0
        if zero_len > 50 or len(events) > max_events:
            raise HybridSimulationError("event chattering (Zeno-like): no progress in time", te, ye, mode)
        new_mode, bad = select_mode(dyn, te, ye, mode, opts, lookahead_scale=100.0 ** min(zero_len, 3))
        if bad > tol_violation:
            raise HybridSimulationError(f"no Coulomb-consistent mode after event (violation {bad:.2e})",
                                        te, ye, mode)
        events.append({"t": te, "from": mode, "to": new_mode, "violation": bad})
        y = project_to_sticking(dyn, te, ye, new_mode)
        t, mode = te, new_mode
    traj = None
    if record:
        traj = _trajectory(robot, gait, np.concatenate(rec_t), np.concatenate(rec_y),
                           np.concatenate(rec_m), events)
    return HybridRun(trajectory=traj, y_end=ye, mode_end=mode, events=events, slip_time=slip_time)


def _trajectory(robot: RobotParams, gait: Gait, t: np.ndarray, y: np.ndarray, modes: np.ndarray,
                events: list[dict]) -> Trajectory:
    """Assemble a Trajectory; forces and torques from the reference 8x8 systems (dynamics.py)."""
    from analytic.dynamics import dynamic_terms, solve_mode

    n = len(t)
    qs, qds, qdds = gait.shape(t)
    q = np.column_stack([y[:, :3], qs.T])
    qd = np.column_stack([y[:, 3:], qds.T])
    lam = np.empty((n, 3))
    v = np.empty((n, 3))
    tau = np.empty((n, 2))
    for k in range(n):
        terms = dynamic_terms(q[k], qd[k], robot)
        _, tau[k], lam[k] = solve_mode(terms, qdds[:, k], robot, tuple(int(c) for c in modes[k]))
        v[k] = terms.v
    return Trajectory(t=t, q=q, qd=qd, lam=lam, slip_velocity=v, slipping=modes != 0,
                      period=gait.period, tau=tau, engine="analytic",
                      info={"events": [dict(e, **{"from": list(e["from"]), "to": list(e["to"])}) for e in events]})
