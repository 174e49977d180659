"""Stick-slip hybrid dynamics under prescribed joint torques (Appendix C with the Coulomb law of Eq. 18-20).

Appendix C drives the robot with joint torques tau(t) instead of prescribed angles and assumes that no
wheel slips. Here every wheel may slip: the state is the full (q, qdot) of the chain (n = N + 2
coordinates) and, in a stick-slip mode, the unknowns are the whole qddot and the sticking wheels'
lateral forces lambda_i:

    M(q) qddot + B(q, qdot) = E tau + W(q)^T Lambda                  (Eq. 13, E = [0_{3x(N-1)}; I])
    w_i . qddot + wdot_i . qdot = 0              for a sticking wheel   (Eq. 15, 20)
    lambda_i = -mu_i N_i sgn(v_i)                for a slipping wheel   (Eq. 19-20)

This is the (n + N) x (n + N) system of Appendix C (analytic.dynamics.torque_input_system) with the
rows of the slipping wheels replaced by their known force, exactly as Eq. 20 replaces them in the
prescribed-shape system. M, B, W and Wdot qdot come from analytic.physics.chain_terms (derived there
from the kinetic energy of Eq. 11); nothing of them is restated here.

Events (Eq. 18-19): a sticking wheel starts to slip when |lambda_i| reaches mu_i N_i; a slipping wheel
comes to rest when v_i = 0. At each event (and at the start) the new mode is chosen for all wheels
at once: every stick / slip(+) / slip(-) assignment of the wheels at rest is checked for Coulomb
consistency (a sticking force within its bound, a wheel starting to slip accelerating along its slip)
at the event and after a short look-ahead; the least-violating one is taken, ties to more sticking
wheels, then to the previous mode.

Regularity. M is positive definite and the N rows of W (on n = N + 2 coordinates) are independent
for the three-link robot at every shape (Appendix C: det of the 8 x 8 system >= m_1 l^6 eta^2
(eta + 2)^2 / 3 > 0), so the system of every mode - any subset of those rows - is regular too:
unlike the prescribed-shape dynamics (Eq. 16, singular where det W_b = 0), the torque-driven robot has
no singular configuration in any stick-slip mode, and phi1 = phi2 is passed without special
treatment whether the wheels stick or slip. Under torque input more than three wheels may stick at
once (the shape is free, so the constraints are not counted against the three body velocities only).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from analytic import physics
from analytic.dynamics import STICK, DynamicTerms, torque_input_system
from analytic.options import CoulombTolerances
from analytic.robot import Robot, as_chain
from analytic.validation import require_positive


@dataclass(frozen=True)
class TorqueInput:
    """Joint torques tau_j(t) = bias_j + amplitude_j sin(omega t + phase_j) [N m] (Eq. 13's tau).

    Appendix C: constant torques (amplitude 0). bias, amplitude, phase: one entry per joint
    (amplitude and phase default to zeros); omega [rad/s] must be > 0 where any amplitude is non-zero.
    """

    bias: tuple[float, ...]
    amplitude: tuple[float, ...] = ()
    phase: tuple[float, ...] = ()
    omega: float = 0.0

    def __post_init__(self) -> None:
        J = len(self.bias)
        if J < 1:
            raise ValueError("bias must give one torque per joint")
        for name in ("amplitude", "phase"):
            v = tuple(float(x) for x in getattr(self, name)) or (0.0,) * J
            if len(v) != J:
                raise ValueError(f"{name} must have {J} entries (one per joint), got {len(v)}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "bias", tuple(float(x) for x in self.bias))
        for name in ("bias", "amplitude", "phase"):
            if not all(math.isfinite(x) for x in getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
        omega = float(self.omega)
        if not math.isfinite(omega) or omega < 0:
            raise ValueError(f"omega must be finite and >= 0, got {self.omega!r}")
        if self.periodic and omega <= 0:
            raise ValueError("omega must be > 0 for periodic torques (a non-zero amplitude)")
        object.__setattr__(self, "omega", omega)

    @classmethod
    def constant(cls, tau) -> TorqueInput:
        return cls(tuple(np.atleast_1d(np.asarray(tau, dtype=float))))

    @property
    def n_joints(self) -> int:
        return len(self.bias)

    @property
    def periodic(self) -> bool:
        return any(a != 0.0 for a in self.amplitude)

    def at(self, t) -> np.ndarray:
        """tau(t): (J,) for a scalar t, (S, J) for S times."""
        t = np.asarray(t, dtype=float)
        b, a, p = (np.asarray(x) for x in (self.bias, self.amplitude, self.phase))
        return b + a * np.sin(self.omega * t[..., None] + p)


@dataclass(frozen=True)
class TorqueHybridOptions(CoulombTolerances):
    """Numerical settings of :func:`simulate_torque_hybrid`: the DOP853 tolerances, force_tol and
    consistency_tol of :class:`~analytic.options.CoulombTolerances` (the same meaning as in the
    prescribed-shape integrator; consistency is measured by :func:`_violation`), and these, each
    field's meaning beside it (in this model's own units: it has no gait period)."""

    #: A wheel with |v_i| < rest_tol [m/s] is at rest (may stick or start to slip either way).
    rest_tol: float = 1e-9
    #: Mode selection also checks each candidate after lookahead * t_c (t_c: the module's time scale,
    #: :func:`time_scale`), integrated with the candidate's own dynamics.
    lookahead: float = 1e-4
    #: Most mode changes in one run.
    max_events: int = 10_000
    #: Segments shorter than this [s] count towards the chattering guard: more than ``max_short`` in a row
    #: is a RuntimeError.
    min_segment: float = 1e-12
    max_short: int = 50

    def __post_init__(self) -> None:
        for name in ("rtol", "atol", "rest_tol", "force_tol", "lookahead", "min_segment", "consistency_tol"):
            require_positive(name, getattr(self, name))
        for name in ("max_events", "max_short"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {getattr(self, name)!r}")


@dataclass
class TorqueTrajectory:
    """A torque-driven run of either engine, sampled; S samples, N wheels, n = N + 2 coordinates.

    t (S,); q, qd (S, n) in the paper's coordinates (x, y, theta, phi_1 ..); lam (S, N) the lateral
    forces lambda_i (Eq. 13); normal (S, N) the normal forces N_i; slipping (S, N) bool; v (S, N) the
    lateral velocities v_i (Eq. 3); tau (S, N - 1) the applied torques. Sample k's mode and forces hold
    on [t_k, t_k+1). t_singular: the first time phi1 = phi2 (three links; interpolated between
    steps for MuJoCo), None if not reached; qd_singular: qdot there. mus: mu_i.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    lam: np.ndarray
    normal: np.ndarray
    slipping: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    mus: np.ndarray
    t_singular: float | None
    qd_singular: np.ndarray | None
    engine: str
    info: dict = field(default_factory=dict)

    def slip_percent(self) -> np.ndarray:
        """Per wheel, the share of the run's time spent slipping [%] (sample k holds on [t_k, t_k+1))."""
        w = np.diff(self.t)
        total = self.t[-1] - self.t[0]
        if total <= 0:
            return np.zeros(self.slipping.shape[1])
        return 100.0 * (w[:, None] * self.slipping[:-1]).sum(axis=0) / total

    def max_speed(self) -> float:
        """max_t |qdot(t)| (Fig. 13c's norm, mixed units as in the paper)."""
        return float(np.max(np.linalg.norm(self.qd, axis=1)))

    def max_force(self) -> float:
        """max_t,i |lambda_i(t)| [N]."""
        return float(np.max(np.abs(self.lam)))

    def coulomb_ratio(self) -> np.ndarray:
        """max_t |lambda_i| / (mu_i N_i) per wheel: above 1 the no-slip assumption does not hold."""
        return np.max(np.abs(self.lam) / (self.mus[None, :] * self.normal), axis=0)


def appendix_c_start(n_links: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(q0, qd0) of Appendix C: q_b(0) = 0, phi1(0) = -phi2(0) = pi/4, at rest (three links only)."""
    if n_links != 3:
        raise ValueError(f"Appendix C's start is for the three-link robot, got {n_links} links")
    return np.array([0.0, 0.0, 0.0, 0.25 * math.pi, -0.25 * math.pi]), np.zeros(5)


#: Appendix C's torques tau1 = tau2 = 0.05 N m (the paper prints N.mm: analytic.torque_input).
APPENDIX_C_TAU = (0.05, 0.05)


def time_scale(robot: Robot, torques: TorqueInput) -> float:
    """t_c = sqrt(l / (mu g)), the time a slipping wheel needs to lose a velocity of order sqrt(l mu g)
    (the smallest over the wheels), and at most 2 pi / omega for periodic torques."""
    ch = as_chain(robot)
    tc = float(np.min(np.sqrt(ch.length_scale / (ch.mus * ch.g))))
    return min(tc, 2.0 * math.pi / torques.omega) if torques.periodic else tc


class _Chain:
    """M, B, W, Wdot qdot of one robot at any (q, qdot) through physics.chain_terms, packed once."""

    def __init__(self, robot: Robot) -> None:
        ch = as_chain(robot)
        if ch.load is not None:
            raise ValueError("robot.load: the torque-input hybrid model takes the paper's N_i = m_i g (load=None)")
        self.N = ch.n_links
        self.n = self.N + 2
        self.bounds = ch.friction_bounds
        self.a_scale = float(np.max(ch.mus * ch.g))  # mu g: the acceleration a slipping wheel's force gives
        self.geo = physics.pack_chain(robot)
        self.work = physics.make_work(self.geo)

    def terms(self, q: np.ndarray, qd: np.ndarray) -> DynamicTerms:
        vec = self.work[0]
        vec[physics.ROW_PHI, :self.n - 3] = q[3:]
        vec[physics.ROW_QD, :self.n] = qd
        physics.chain_terms(self.geo, q[2], self.work)
        W = self.work[2].copy()
        return DynamicTerms(M=self.work[3].copy(), B=vec[physics.ROW_B, :self.n].copy(), W=W,
                            Wdot_qdot=vec[physics.ROW_WDQ, :self.N].copy(), v=W @ qd)


def mode_torque_system(terms: DynamicTerms, tau: np.ndarray, bounds: np.ndarray, mode) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) in z = (qddot, Lambda) of a stick-slip mode under joint torques (module docstring).

    Appendix C's system (analytic.dynamics.torque_input_system) with row n + i of every slipping wheel
    (mode[i] = sgn(v_i) = +-1) replaced by lambda_i = -mu_i N_i sgn(v_i) (Eq. 20); mode all zeros
    (every wheel sticking) is Appendix C's system itself.
    """
    A, b = torque_input_system(terms, np.asarray(tau, dtype=float))
    n = terms.M.shape[0]
    for i, s in enumerate(mode):
        if s != STICK:
            A[n + i, :] = 0.0
            A[n + i, n + i] = 1.0
            b[n + i] = -bounds[i] * s
    return A, b


@dataclass(frozen=True)
class _Eval:
    qdd: np.ndarray
    lam: np.ndarray
    v: np.ndarray
    vdot: np.ndarray


def _evaluate(chain: _Chain, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, mode) -> _Eval:
    terms = chain.terms(q, qd)
    A, b = mode_torque_system(terms, tau, chain.bounds, mode)
    z = np.linalg.solve(A, b)
    n = chain.n
    qdd = z[:n]
    return _Eval(qdd=qdd, lam=z[n:], v=terms.v, vdot=terms.W @ qdd + terms.Wdot_qdot)


def _project(chain: _Chain, y: np.ndarray, mode) -> np.ndarray:
    """y with qdot moved M-orthogonally (least kinetic-energy change) onto v_i = 0 of the sticking wheels."""
    stick = [i for i, s in enumerate(mode) if s == STICK]
    if not stick:
        return y
    n = chain.n
    q, qd = y[:n], y[n:]
    terms = chain.terms(q, qd)
    Ws = terms.W[stick]
    MinvWt = np.linalg.solve(terms.M, Ws.T)
    corr = MinvWt @ np.linalg.solve(Ws @ MinvWt, Ws @ qd)
    return np.r_[q, qd - corr]


def _violation(chain: _Chain, ev: _Eval, mode, rest: np.ndarray, force_tol: float) -> float:
    """How far a mode is from Coulomb-consistent (0: consistent; relative units): a sticking force beyond
    its bound (relative to mu_i N_i), a wheel starting to slip from rest accelerating against its slip
    (relative to mu g)."""
    bad = 0.0
    for i, s in enumerate(mode):
        b = chain.bounds[i]
        if s == STICK:
            bad = max(bad, (abs(ev.lam[i]) - b * (1.0 + force_tol)) / b)
        elif rest[i]:
            bad = max(bad, -s * ev.vdot[i] / chain.a_scale)
        # a wheel slipping from before moves along its slip (its mode is sgn(v_i)); its slip's end is an event
    return bad


def _rk4(f, t: float, y: np.ndarray, dt: float) -> np.ndarray:
    h = dt / 2
    for _ in range(2):
        k1 = f(t, y)
        k2 = f(t + h / 2, y + h / 2 * k1)
        k3 = f(t + h / 2, y + h / 2 * k2)
        k4 = f(t + h, y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
    return y


def _select_mode(chain: _Chain, torques: TorqueInput, t: float, y: np.ndarray, prev: tuple | None,
                       forced_rest: tuple[int, ...], opts: TorqueHybridOptions, delta: float
                       ) -> tuple[tuple[int, ...], float, np.ndarray]:
    """(mode, violation, state) at an event: the least-violating stick/slip assignment (module docstring).

    Wheels with |v_i| >= rest_tol keep slipping against their velocity; the others (and ``forced_rest``,
    the wheels whose event fired) may stick or slip either way. Each candidate is checked at (t, y
    projected onto its sticking constraints) and after a look-ahead of ``delta`` with its own dynamics.
    """
    n = chain.n
    v = chain.terms(y[:n], y[n:]).v
    rest = np.abs(v) < opts.rest_tol
    if prev is not None:
        rest |= np.array([s == STICK for s in prev])
    rest[list(forced_rest)] = True
    idx = np.flatnonzero(rest)
    base = [0 if rest[i] else (1 if v[i] > 0 else -1) for i in range(chain.N)]
    best = None
    for combo in itertools.product((STICK, 1, -1), repeat=len(idx)):
        cand = list(base)
        for i, s in zip(idx, combo):
            cand[i] = s
        cand = tuple(cand)
        y0 = _project(chain, y, cand)
        try:
            bad = _violation(chain, _evaluate(chain, y0[:n], y0[n:], torques.at(t), cand), cand, rest, opts.force_tol)

            def f(tt, yy, cand=cand):
                ev = _evaluate(chain, yy[:n], yy[n:], torques.at(tt), cand)
                return np.r_[yy[n:], ev.qdd]

            y1 = _rk4(f, t, y0, delta)
            ev1 = _evaluate(chain, y1[:n], y1[n:], torques.at(t + delta), cand)
            bad = max(bad, _violation(chain, ev1, cand, rest, opts.force_tol), 0.0)
        except np.linalg.LinAlgError:
            continue
        key = (bad, -sum(s == STICK for s in cand), cand != prev)
        if best is None or key < best[0]:
            best = (key, cand, y0)
    if best is None:
        raise RuntimeError(f"no stick-slip mode has a regular system at t = {t:.9g} s")
    if best[0][0] > opts.consistency_tol:
        raise RuntimeError(f"no Coulomb-consistent stick-slip mode at t = {t:.9g} s: the least violation is "
                           f"{best[0][0]:.3g} (mode {best[1]}; consistency_tol {opts.consistency_tol:g})")
    return best[1], best[0][0], best[2]


def simulate_torque_hybrid(robot: Robot, torques: TorqueInput, q0: np.ndarray, qd0: np.ndarray, t_end: float, *,
                           n_samples: int = 801, options: TorqueHybridOptions | None = None,
                           mode0: tuple[int, ...] | None = None) -> TorqueTrajectory:
    """Integrate the torque-driven stick-slip hybrid dynamics (module docstring) from (q0, qd0) to t_end.

    Samples: a uniform grid of n_samples points over [0, t_end] plus every event time (so the slip
    share is exact). mode0: a start mode to use if it is Coulomb-consistent, else one is selected.
    """
    opts = options or TorqueHybridOptions()
    chain = _Chain(robot)
    n, N = chain.n, chain.N
    if torques.n_joints != N - 1:
        raise ValueError(f"torques drive {torques.n_joints} joints but the robot has {N - 1}")
    q0, qd0 = np.asarray(q0, dtype=float), np.asarray(qd0, dtype=float)
    if q0.shape != (n,) or qd0.shape != (n,) or not (np.all(np.isfinite(q0)) and np.all(np.isfinite(qd0))):
        raise ValueError(f"q0 and qd0 must be {n} finite numbers for {N} links")
    t_end = require_positive("t_end", t_end)
    if not isinstance(n_samples, int) or n_samples < 2:
        raise ValueError(f"n_samples must be an integer >= 2, got {n_samples!r}")
    delta = opts.lookahead * time_scale(robot, torques)
    max_step = 2.0 * math.pi / torques.omega / 64 if torques.periodic else np.inf
    grid = np.linspace(0.0, t_end, n_samples)

    t, y = 0.0, np.r_[q0, qd0]
    mode, bad, y = _select_mode(chain, torques, t, y, None, (), opts, delta)
    if mode0 is not None:
        m0 = tuple(int(s) for s in mode0)
        y_m0 = _project(chain, np.r_[q0, qd0], m0)
        v0 = chain.terms(q0, qd0).v
        rest = np.abs(v0) < opts.rest_tol
        if _violation(chain, _evaluate(chain, y_m0[:n], y_m0[n:], torques.at(0.0), m0), m0, rest, opts.force_tol) <= 0:
            mode, y = m0, y_m0
    ts, ys, modes = [], [], []
    events: list[dict] = []
    t_sing, qd_sing = None, None
    short = 0
    while True:
        cur = mode

        def rhs(tt, yy, cur=cur):
            ev = _evaluate(chain, yy[:n], yy[n:], torques.at(tt), cur)
            return np.r_[yy[n:], ev.qdd]

        def make_event(i, cur=cur):
            if cur[i] == STICK:
                def g(tt, yy):
                    return chain.bounds[i] - abs(_evaluate(chain, yy[:n], yy[n:], torques.at(tt), cur).lam[i])
            else:
                def g(tt, yy):
                    return cur[i] * chain.terms(yy[:n], yy[n:]).v[i]
            g.terminal, g.direction = True, -1
            return g

        evs = [make_event(i) for i in range(N)]
        if N == 3:
            def crossing(tt, yy):
                return yy[3] - yy[4]
            crossing.terminal = False
            evs.append(crossing)
        from scipy.integrate import solve_ivp  # lazily: see analytic.kinematics
        sol = solve_ivp(rhs, (t, t_end), y, method="DOP853", rtol=opts.rtol, atol=opts.atol, events=evs,
                        dense_output=True, max_step=max_step)
        if sol.status < 0:
            raise RuntimeError(f"torque-hybrid integration failed at t = {sol.t[-1]:.9g} s in mode {cur}: "
                               f"{sol.message}")
        t1 = float(sol.t[-1])
        inside = grid[(grid > t) & (grid < t1)]
        seg_t = np.r_[t, inside]
        ts.append(seg_t)
        ys.append(np.vstack([y[None, :], sol.sol(inside).T]) if len(inside) else y[None, :])
        modes.extend([cur] * len(seg_t))
        if N == 3 and t_sing is None and len(sol.t_events[N]):
            t_sing = float(sol.t_events[N][0])
            qd_sing = sol.y_events[N][0][n:].copy()
        y = sol.y[:, -1].copy()
        if sol.status == 0:
            break
        fired = tuple(i for i in range(N) if len(sol.t_events[i]))
        short = short + 1 if t1 - t < opts.min_segment else 0
        if short > opts.max_short:
            raise RuntimeError(f"torque-hybrid run chatters at t = {t1:.9g} s: {short} segments shorter than "
                               f"{opts.min_segment:g} s in a row (mode {cur}, wheels {fired})")
        if len(events) >= opts.max_events:
            raise RuntimeError(f"more than max_events = {opts.max_events} mode changes before t = {t1:.9g} s")
        t = t1
        mode, bad, y = _select_mode(chain, torques, t, y, cur, fired, opts, delta)
        events.append({"t": t, "wheels": list(fired), "from": list(cur), "to": list(mode), "violation": float(bad)})
    ts.append(np.array([t_end]))
    ys.append(y[None, :])
    modes.append(mode)
    T = np.concatenate(ts)
    Y = np.vstack(ys)
    q, qd = Y[:, :n], Y[:, n:]
    tau = torques.at(T)
    lam, v = np.empty((len(T), N)), np.empty((len(T), N))
    for k in range(len(T)):
        ev = _evaluate(chain, q[k], qd[k], tau[k], modes[k])
        lam[k], v[k] = ev.lam, ev.v
    ch = as_chain(robot)
    return TorqueTrajectory(
        t=T, q=q, qd=qd, lam=lam, normal=np.tile(ch.normal_forces, (len(T), 1)),
        slipping=np.array([[s != STICK for s in m] for m in modes]), v=v, tau=tau, mus=ch.mus,
        t_singular=t_sing, qd_singular=qd_sing, engine="analytic",
        info={"events": events, "modes": [list(m) for m in modes], "start_mode": list(modes[0]),
              "lookahead_s": delta})


def kinetic_energy_rate_terms(traj: TorqueTrajectory, robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, input power tau . phidot, friction power sum_i lambda_i v_i) at every sample: the power balance
    dT/dt = tau . phidot + Lambda . W qdot of Eq. 13 (T = 1/2 qdot^T M qdot, Eq. 11)."""
    chain = _Chain(robot)
    T = np.array([0.5 * qd @ chain.terms(q, qd).M @ qd for q, qd in zip(traj.q, traj.qd)])
    p_in = np.einsum("sj,sj->s", traj.tau, traj.qd[:, 3:])
    p_fric = np.einsum("si,si->s", traj.lam, traj.v)
    return T, p_in, p_fric


__all__ = ["TorqueInput", "TorqueHybridOptions", "TorqueTrajectory", "simulate_torque_hybrid", "appendix_c_start",
           "APPENDIX_C_TAU", "mode_torque_system", "kinetic_energy_rate_terms", "time_scale"]
