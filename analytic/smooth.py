"""The smooth-friction engine: each wheel's lateral force a smooth function of its slip (the paper's Section 6).

Coulomb's law (Eq. 18-19) is set-valued: lambda_i in [-mu_i N_i, mu_i N_i] while v_i = 0, and
-mu_i N_i sgn(v_i) otherwise, which is why the hybrid model (analytic.hybrid) needs modes and events.
Here the force is a single-valued smooth function of the wheel's motion instead, so the body dynamics
(Eq. 14 with the shape q_s(t) prescribed)

    M_bb qddot_b = -M_bs qddot_s - B_b + W_b^T Lambda(v),      v_i = w_i(q) . qdot  (Eq. 3)

is one smooth, stiff ODE: no modes, no events. M, B, W are analytic.physics's (``terms``), the same
functions both hybrid drivers run; nothing of the mechanics is restated here.

Friction laws (``SmoothOptions.law``), both of the form lambda_i = -mu_i N_i s_i / sqrt(1 + s_i^2):

* ``coulomb`` (regularised Coulomb): s_i = v_i / v_s, i.e. lambda_i = -mu_i N_i v_i / sqrt(v_i^2 + v_s^2)
  with the slip velocity v_s [m/s]. For |v_i| >> v_s it is Coulomb's -mu_i N_i sgn(v_i) (relative error
  v_s^2 / 2 v_i^2); for |v_i| << v_s it is viscous, -(mu_i N_i / v_s) v_i. As v_s -> 0 it tends to Eq. 18-19:
  while the limit motion sticks, the wheel creeps at |v_i| = v_s r / sqrt(1 - r^2) with r = |lambda_i| /
  mu_i N_i < 1, so the creep, and with it the error, vanishes like v_s.
* ``slip-angle`` (the slip-angle model of the paper's refs. 27-30): alpha_i = atan(v_i / |v_long,i|), the
  angle between wheel i's velocity and its rolling direction (v_long,i the wheel point's velocity along
  its link, regularised as sqrt(v_long,i^2 + v_s^2) so that a wheel that does not roll still has a
  finite law: then alpha_i ~ atan(v_i / v_s)); lambda_i = -C alpha_i for small angles, C the cornering
  stiffness [N/rad], saturated at mu_i N_i. Saturation: s_i = C alpha_i / mu_i N_i in the same algebraic
  form as above, -C alpha_i / sqrt(1 + (C alpha_i / mu_i N_i)^2). Chosen because it has the slope C at
  alpha = 0 (the definition of the cornering stiffness) and the asymptote mu_i N_i (Coulomb's bound is
  never exceeded, as Eq. 18 asks), and it is C-infinity: a hard clip min(C |alpha|, mu N) has a kink where
  the Jacobian jumps, which a stiff integrator's Newton iteration and error estimate see, and the brush
  (Fiala) model is only C^1 at full sliding. For small angles it is the regularised Coulomb law with a
  per-wheel, speed-dependent v_s,eff = mu_i N_i |v_long,i| / C, so C -> infinity is again Coulomb.

Friction dissipates: in both laws s_i has the sign of v_i, so lambda_i v_i <= 0 at every instant (checked
on every recorded sample: info["max_friction_power"] <= 0).

"Slipping" (for slip %). A wheel slips where |s_i| > s_c = eps^(-1/5) (``SLIP_EXPONENT``), eps the law's
dimensionless regularisation: eps = v_s / (l omega) (coulomb) or mu_i N_i / (C * 1 rad) (slip-angle). For the
Coulomb law that is |v_i| > v_s^(4/5) (l omega)^(1/5); in force terms, |lambda_i| > (1 - eps^(2/5) / 2) mu_i N_i.
Why it converges to the hybrid model's slip % as eps -> 0, and why this exponent: (i) on a stick interval of
the limit motion the force ratio r = |lambda_i| / mu_i N_i < 1 gives |s_i| = r / sqrt(1 - r^2) = O(1); it is
counted only where 1 - r < eps^(2p) / 2 (p the exponent), a time O(eps^(2p)) at the end of the interval, where
r reaches 1; (ii) on a slip interval |v_i| = O(l omega), i.e. |s_i| ~ 1 / eps; it is missed only while
|v_i| < eps^(1 - p) l omega at the interval's ends, a time O(eps^((1 - p) / 2)) where the slip starts
tangentially (v_i grows like t^2 from the instant the force reaches its bound). Both vanish for 0 < p < 1
and balance at p = 1/5 (error ~ eps^(2/5)); measured on the ellipse at omega = 4.8, p = 0.2 beats 0.15, 0.25
and 0.3 at every v_s from 1e-3 to 1e-6 m/s. A fixed threshold would not converge: |v_i| > v_s (r > 1 / sqrt 2)
counts every stick interval whose force exceeds 71 % of its bound, at every v_s (measured: wheel 1 of the
ellipse 67 % against the hybrid model's 55 %). The flags are piecewise constant between the threshold
crossings, which are located on the dense output (brentq), so slip % is not limited by the sampling.

Periodic steady state (``smooth_periodic``): the state at the section t = kT is the normalised body-frame
velocity xi (analytic.periodic.body_frame_velocity; positions follow by SE(2) symmetry, and no mode is
needed). ``method="newton"``: a short transient, then Newton on the Poincare map P(xi) - xi = 0 with dP
by forward differences and Broyden's updates (its eigenvalues: the Floquet multipliers), safeguarded for
maps far from linear (the circle gait); ``"transient"``: period after period until xi repeats
(analytic.periodic's criterion). Either way the result is an analytic.trajectory.PeriodicResult with
engine "smooth" and analytic.metrics' metrics. Works for chains of N links (the body state has three
velocities for any N).

Packed law parameters (``SmoothOptions.law_array``): lp = (law code, v_s, C).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from analytic import physics
from analytic.jit import njit
from analytic.metrics import cycle_metrics
from analytic.periodic import body_frame_velocity
from analytic.robot import Robot
from analytic.trajectory import PeriodicResult, Trajectory
from analytic.validation import require_positive

LAWS = ("coulomb", "slip-angle")
LAW_COULOMB, LAW_SLIP_ANGLE = 0, 1
LP_LAW, LP_VS, LP_C = 0, 1, 2
SMOOTH_METHODS = ("newton", "transient")
INTEGRATORS = ("Radau", "BDF")
#: The slip threshold's exponent: slipping where |s_i| > eps^(-SLIP_EXPONENT) (module docstring).
SLIP_EXPONENT = 0.2
#: Default slip velocity [m/s], 3e-4 of l omega at 3.6 rad/s: Delta d within 0.7 % of the hybrid model's in the
#: convergence study's three cases (snake_mj.studies.smooth_convergence; docs/design.md), at ~1 s a point.
DEFAULT_SLIP_VELOCITY = 1e-4
#: Default cornering stiffness [N/rad]: an assumption, not a measured value - about ten times the paper's
#: wheel load m_i g = 1.67 N per radian, the order of a rubber tyre's cornering stiffness per unit load.
DEFAULT_CORNERING_STIFFNESS = 20.0

# Rows of the output buffer of ``smooth_evaluate``.
OUT_QDD, OUT_LAM, OUT_V, OUT_S, OUT_TAU, OUT_VLONG = range(6)


@dataclass(frozen=True)
class SmoothOptions:
    """Settings of the smooth-friction engine (module docstring).

    law: "coulomb" (regularised Coulomb, v_s) or "slip-angle" (cornering stiffness C, saturated at mu N).
    slip_velocity: v_s [m/s], the Coulomb law's regularisation; the slip-angle law's floor on |v_long|.
    cornering_stiffness: C [N/rad] of the slip-angle law (unused by "coulomb").
    method: "newton" (Newton, then Broyden, on the Poincare map; Floquet multipliers from the updated dP) or
        "transient" (period after period).
    integrator: scipy's stiff solve_ivp method, "Radau" (default) or "BDF".
    rtol, atol: its tolerances (atol on m, rad, m/s, rad/s).
    max_step: largest step, a fraction of T (a short slip cannot hide inside one step).
    tol: periodicity: max |P(xi) - xi| < tol (xi normalised by l omega and omega).
    max_periods: the cap on periods integrated (transient, Newton and its differences together).
    transient_periods: periods run before Newton starts.
    fd_step: forward-difference step of dP (on the normalised xi).
    samples_per_period: uniform samples recorded on the measured period (threshold crossings on top).
    """

    law: str = "coulomb"
    slip_velocity: float = DEFAULT_SLIP_VELOCITY
    cornering_stiffness: float = DEFAULT_CORNERING_STIFFNESS
    method: str = "newton"
    integrator: str = "Radau"
    rtol: float = 1e-8
    atol: float = 1e-12
    max_step: float = 1.0 / 64
    tol: float = 1e-7
    max_periods: int = 100
    transient_periods: int = 2
    fd_step: float = 1e-5
    samples_per_period: int = 256

    def __post_init__(self) -> None:
        for name, choices in (("law", LAWS), ("method", SMOOTH_METHODS), ("integrator", INTEGRATORS)):
            if getattr(self, name) not in choices:
                raise ValueError(f"{name} must be one of {', '.join(choices)}, got {getattr(self, name)!r}")
        for name in ("slip_velocity", "cornering_stiffness", "rtol", "atol", "max_step", "tol", "fd_step"):
            object.__setattr__(self, name, require_positive(name, getattr(self, name)))
        if self.max_step > 1.0:
            raise ValueError(f"max_step is a fraction of the period, <= 1, got {self.max_step!r}")
        for name, least in (("max_periods", 2), ("transient_periods", 1), ("samples_per_period", 4)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {v!r}")

    def law_array(self) -> np.ndarray:
        """lp of the module docstring: (law code, v_s, C)."""
        return np.array([float(LAWS.index(self.law)), self.slip_velocity, self.cornering_stiffness])

    def regularisation(self, robot: Robot, omega: float) -> np.ndarray:
        """eps_i of the module docstring, per wheel: v_s / (l omega), or mu_i N_i / (C * 1 rad)."""
        if self.law == "coulomb":
            return np.full(robot.n_links, self.slip_velocity / (robot.length_scale * omega))
        return robot.friction_bounds / self.cornering_stiffness


# ---- The law and the body dynamics (compiled) ----


@njit
def friction_law(lp, bound, v, vlong):
    """(lambda_i, s_i) of wheel i with Coulomb bound mu_i N_i, lateral velocity v_i and longitudinal
    velocity v_long,i: lambda_i = -bound s / sqrt(1 + s^2), s = v / v_s or C alpha / bound (module docstring)."""
    vs = lp[LP_VS]
    if lp[LP_LAW] == LAW_COULOMB:
        s = v / vs
    else:
        alpha = math.atan2(v, math.sqrt(vlong * vlong + vs * vs))
        s = lp[LP_C] * alpha / bound
    return -bound * s / math.sqrt(1.0 + s * s), s


@njit
def smooth_evaluate(geo, gp, lp, t, y, out, work):
    """Body dynamics with smooth friction at (t, y) (Eq. 14, shape prescribed; Lambda from ``friction_law``).

    out rows: OUT_QDD qddot_b (3), OUT_LAM Lambda (N), OUT_V v (N, Eq. 3), OUT_S the law's argument s (N),
    OUT_TAU tau (N - 1; Eq. 14's shape rows: M_sb qddot_b + M_ss qddot_s + B_s - W_s^T Lambda), OUT_VLONG
    the wheels' longitudinal velocities. Returns False if the 3 x 3 system is singular (M_bb is positive
    definite, so only for non-finite input).
    """
    physics.terms(geo, gp, t, y, work)
    vec, W, M, K = work[0], work[2], work[3], work[4]
    N = geo.shape[0]
    J = N - 1
    n = N + 2
    oW, ob = N, 3 * N + 1
    phidd, B, qd, qdd = vec[physics.ROW_PHIDD], vec[physics.ROW_B], vec[physics.ROW_QD], vec[physics.ROW_QDD]
    psid, c, s = vec[physics.ROW_PSID], vec[physics.ROW_COS], vec[physics.ROW_SIN]
    for i in range(N):
        v = 0.0
        for col in range(n):
            v += W[i, col] * qd[col]
        # wheel point velocity along its link e_i: e_i . rdot_0 - sum_k Pw[i, k] psidot_k sin(psi_k - psi_i)
        vl = c[i] * qd[0] + s[i] * qd[1]
        for k in range(N):
            pw = geo[i, oW + k]
            if pw != 0.0:
                vl -= pw * psid[k] * (s[k] * c[i] - c[k] * s[i])
        lam, arg = friction_law(lp, geo[i, ob], v, vl)
        out[OUT_LAM, i], out[OUT_V, i], out[OUT_S, i], out[OUT_VLONG, i] = lam, v, arg, vl
    for r in range(3):
        f = -B[r]
        for j in range(J):
            f -= M[r, 3 + j] * phidd[j]
        for i in range(N):
            f += W[i, r] * out[OUT_LAM, i]
        for c_ in range(3):
            K[r, c_] = M[r, c_]
        K[r, 3] = f
    if not physics.gauss_solve(K, 3):
        return False
    for r in range(3):
        out[OUT_QDD, r] = K[r, 3]
        qdd[r] = K[r, 3]
    for j in range(J):
        qdd[3 + j] = phidd[j]
    for j in range(J):
        tau = B[3 + j]
        for col in range(n):
            tau += M[3 + j, col] * qdd[col]
        for i in range(N):
            tau -= W[i, 3 + j] * out[OUT_LAM, i]
        out[OUT_TAU, j] = tau
    return math.isfinite(qdd[0]) and math.isfinite(qdd[1]) and math.isfinite(qdd[2])


@njit
def smooth_rhs(geo, gp, lp, t, y, out, work):
    """ydot = (qdot_b, qddot_b) as a new array; NaN accelerations where ``smooth_evaluate`` fails."""
    f = np.empty(6)
    ok = smooth_evaluate(geo, gp, lp, t, y, out, work)
    physics.state_derivative(f, y[3], y[4], y[5], out, ok)
    return f


@njit
def smooth_jacobian(geo, gp, lp, t, y, scale, out, work):
    """d ydot / d y (6 x 6) by forward differences, compiled (the stiff part is d Lambda / d v ~ mu N / v_s:
    the steps on the velocities are 1e-3 of the law's velocity scale, so it is resolved). scale: the steps."""
    jac = np.zeros((6, 6))
    f0 = np.empty(6)
    smooth_evaluate(geo, gp, lp, t, y, out, work)
    physics.state_derivative(f0, y[3], y[4], y[5], out, True)
    yk = y.copy()
    fk = np.empty(6)
    for c_ in range(6):
        h = scale[c_]
        yk[c_] = y[c_] + h
        smooth_evaluate(geo, gp, lp, t, yk, out, work)
        physics.state_derivative(fk, yk[3], yk[4], yk[5], out, True)
        for r in range(6):
            jac[r, c_] = (fk[r] - f0[r]) / h
        yk[c_] = y[c_]
    return jac


@njit
def smooth_samples(geo, gp, lp, t, ys, lam, v, s, tau, work):
    """Lambda, v, s and tau at the samples (t[k], ys[k]) into the given arrays."""
    N = geo.shape[0]
    out = np.zeros((6, max(N, 3)))
    for k in range(len(t)):
        ok = smooth_evaluate(geo, gp, lp, t[k], ys[k], out, work)
        for i in range(N):
            lam[k, i] = out[OUT_LAM, i] if ok else math.nan
            v[k, i] = out[OUT_V, i]
            s[k, i] = out[OUT_S, i]
        for j in range(N - 1):
            tau[k, j] = out[OUT_TAU, j] if ok else math.nan


# ---- The driver (scipy's stiff solve_ivp) ----


class SmoothDynamics:
    """The smooth engine's ODE for one robot, gait and law: ``fun``, ``jac`` for solve_ivp, and the outputs."""

    def __init__(self, robot: Robot, gait, options: SmoothOptions) -> None:
        if gait.n_joints != robot.n_links - 1:
            raise ValueError(f"the gait drives {gait.n_joints} joints but the robot has {robot.n_links} links")
        if getattr(robot, "load", None) is not None:
            raise ValueError("the smooth engine takes the paper's constant normal forces N_i = m_i g: "
                             "a robot with a load geometry is not supported")
        self.robot, self.gait, self.options = robot, gait, options
        self.geo, self.gp = physics.pack_chain(robot), physics.pack_gait(gait)
        self.lp = options.law_array()
        self.work = physics.make_work(self.geo)
        self.out = np.zeros((6, max(robot.n_links, 3)))
        lw = robot.length_scale * gait.omega
        # The smallest velocity scale of the law: v_s, or for the slip-angle law mu_i N_i v_s / C (a wheel rolling
        # at the floor speed v_s); the Jacobian's steps on the velocities are a thousandth of it.
        v_law = options.slip_velocity * (1.0 if options.law == "coulomb" else
                                         min(1.0, float(np.min(robot.friction_bounds)) / options.cornering_stiffness))
        dv = min(1e-7 * lw, 1e-3 * v_law)
        self.fd_scale = np.array([1e-7 * robot.length_scale] * 2 + [1e-7, dv, dv, dv / robot.length_scale])
        self.nfev = 0

    def fun(self, t: float, y: np.ndarray) -> np.ndarray:
        self.nfev += 1
        return smooth_rhs(self.geo, self.gp, self.lp, float(t), y, self.out, self.work)

    def jac(self, t: float, y: np.ndarray) -> np.ndarray:
        return smooth_jacobian(self.geo, self.gp, self.lp, float(t), np.asarray(y, dtype=float), self.fd_scale,
                               self.out, self.work)

    def evaluate(self, t: float, y: np.ndarray) -> dict:
        """qddot_b, Lambda, v, s, tau, v_long at (t, y) (``smooth_evaluate``) as fresh arrays."""
        ok = smooth_evaluate(self.geo, self.gp, self.lp, float(t), np.asarray(y, dtype=float), self.out, self.work)
        N = self.robot.n_links
        o = self.out
        return {"ok": bool(ok), "qdd": o[OUT_QDD, :3].copy(), "lam": o[OUT_LAM, :N].copy(),
                "v": o[OUT_V, :N].copy(), "s": o[OUT_S, :N].copy(), "tau": o[OUT_TAU, :N - 1].copy(),
                "v_long": o[OUT_VLONG, :N].copy()}

    def integrate(self, t0: float, t1: float, y0: np.ndarray, dense: bool = False):
        """solve_ivp on [t0, t1] from y0 with the stiff method; RuntimeError if it fails."""
        o = self.options
        sol = solve_ivp(self.fun, (t0, t1), np.asarray(y0, dtype=float), method=o.integrator, rtol=o.rtol,
                        atol=o.atol, jac=self.jac, dense_output=dense, max_step=o.max_step * self.gait.period)
        if sol.status != 0 or not np.all(np.isfinite(sol.y[:, -1])):
            raise RuntimeError(f"smooth engine: {o.integrator} failed on [{t0:.6g}, {t1:.6g}] s: {sol.message}")
        return sol


def _trajectory(dyn: SmoothDynamics, sol, t0: float, t1: float) -> Trajectory:
    """The recorded period [t0, t1]: uniform samples, the solver's steps for crossing detection, and the
    threshold crossings |s_i| = s_c located by brentq on the dense output (flags exact between them)."""
    from analytic.hybrid import sample_grid

    robot, gait = dyn.robot, dyn.gait
    N = robot.n_links
    s_c = dyn.options.regularisation(robot, gait.omega) ** -SLIP_EXPONENT

    def excess(t: float) -> np.ndarray:
        return np.abs(dyn.evaluate(t, sol.sol(t))["s"]) - s_c

    grid = sample_grid(t0, t1, gait.period, dyn.options.samples_per_period)
    probe = np.unique(np.concatenate([grid, sol.t[(sol.t > t0) & (sol.t < t1)]]))
    ex = np.array([excess(t) for t in probe])
    cross = []
    for k in range(len(probe) - 1):
        for i in range(N):
            if (ex[k, i] > 0) != (ex[k + 1, i] > 0):
                cross.append(brentq(lambda t, i=i: excess(t)[i], probe[k], probe[k + 1], xtol=1e-13 * t1))
    t = np.unique(np.concatenate([grid, cross]))
    ys = sol.sol(t).T
    ys[0], ys[-1] = sol.sol(t0), sol.y[:, -1]
    lam, v, s, tau = np.empty((len(t), N)), np.empty((len(t), N)), np.empty((len(t), N)), np.empty((len(t), N - 1))
    smooth_samples(dyn.geo, dyn.gp, dyn.lp, np.ascontiguousarray(t), np.ascontiguousarray(ys), lam, v, s, tau,
                   dyn.work)
    mid = 0.5 * (t[1:] + t[:-1])
    slipping = np.zeros((len(t), N), dtype=bool)
    slipping[:-1] = np.array([excess(tm) > 0 for tm in mid])
    slipping[-1] = np.abs(s[-1]) > s_c
    qs, qds, _ = gait.shape(t)
    power = lam * v
    info = {"law": dyn.options.law, "slip_threshold": [float(x) for x in s_c], "threshold_crossings": len(cross),
            "max_friction_power": float(power.max()),
            "dissipated_per_period": float(-np.sum(0.5 * (power[1:] + power[:-1]).sum(axis=1) * np.diff(t))),
            "steps_last_period": int(len(sol.t) - 1)}
    return Trajectory(t=t, q=np.column_stack([ys[:, :3], np.atleast_2d(qs).T]),
                      qd=np.column_stack([ys[:, 3:], np.atleast_2d(qds).T]), lam=lam, slip_velocity=v,
                      slipping=slipping, period=gait.period, tau=tau, engine="smooth", info=info)


def _section_state(xi: np.ndarray, robot: Robot, omega: float) -> np.ndarray:
    lw = robot.length_scale * omega
    return np.array([0.0, 0.0, 0.0, lw * xi[0], lw * xi[1], omega * xi[2]])


def smooth_periodic(robot: Robot, gait, options: SmoothOptions | None = None, **overrides) -> PeriodicResult:
    """The periodic steady state of ``gait`` on ``robot`` with smooth friction (module docstring).

    ``overrides``: SmoothOptions fields (e.g. slip_velocity=1e-5), applied on top of ``options``.
    Starts from the paper's initial condition (q_b = 0, the no-slip body velocity of Eq. 6). The metrics
    are those of the period from the final section state (its dense solution, kept). info: method, residual,
    tol, law, slip_velocity, cornering_stiffness (slip-angle), floquet + stable (newton), the trajectory's
    slip threshold, max_friction_power (<= 0: friction dissipates), dissipated_per_period [J], function
    evaluations.
    """
    from analytic.hybrid import initial_state

    opts = replace(options or SmoothOptions(), **overrides)
    start = time.perf_counter()
    dyn = SmoothDynamics(robot, gait, opts)
    T, w = gait.period, gait.omega
    periods = 0

    def P(xi: np.ndarray):
        nonlocal periods
        periods += 1
        sol = dyn.integrate(0.0, T, _section_state(xi, robot, w), dense=True)
        return body_frame_velocity(sol.y[:, -1], robot, w), sol

    xi = body_frame_velocity(initial_state(robot, gait), robot, w)
    fx, sol = P(xi)
    residual, jac, converged, method = float(np.max(np.abs(fx - xi))), None, False, "smooth-transient"
    n_transient = opts.transient_periods if opts.method == "newton" else opts.max_periods
    while residual >= opts.tol and periods < n_transient:
        xi = fx
        fx, sol = P(xi)
        residual = float(np.max(np.abs(fx - xi)))
    if residual >= opts.tol and opts.method == "newton" and periods + 4 <= opts.max_periods:
        # Newton on P(xi) - xi with dP by forward differences, updated by Broyden's rank-one formula (one period
        # an iteration), steps capped at 50 x the residual. A step that does not lower the residual: dP is
        # differenced afresh; if a fresh dP fails too (P far from linear: a wheel's stick/slip pattern still
        # changing), plain iterations of P (which contracts near a stable orbit) until the residual has fallen
        # tenfold, then Newton again.
        method = "smooth-newton"

        def differenced(xi: np.ndarray, fx: np.ndarray) -> np.ndarray:
            jac = np.empty((3, 3))
            for c_ in range(3):
                e = xi.copy()
                e[c_] += opts.fd_step
                jac[:, c_] = (P(e)[0] - fx) / opts.fd_step
            return jac

        jac, fresh, plain_until = differenced(xi, fx), True, math.inf
        while residual >= opts.tol and periods < opts.max_periods:
            cand = fx
            if residual < plain_until:
                try:
                    step = np.linalg.solve(jac - np.eye(3), xi - fx)
                except np.linalg.LinAlgError:
                    step = fx - xi
                size = float(np.max(np.abs(step)))
                if size > 50.0 * residual:
                    step *= 50.0 * residual / size
                cand = xi + step
            fc, sc = P(cand)
            rc = float(np.max(np.abs(fc - cand)))
            if rc >= residual and cand is not fx:
                if not fresh and periods + 3 < opts.max_periods:
                    jac, fresh = differenced(xi, fx), True
                    continue
                plain_until = residual / 10.0
                continue
            dx = cand - xi
            if np.dot(dx, dx) > 0:
                jac += np.outer(fc - fx - jac @ dx, dx) / np.dot(dx, dx)
            if rc < plain_until:
                plain_until = math.inf
            xi, fx, sol, residual, fresh = cand, fc, sc, rc, False
    converged = residual < opts.tol
    traj = _trajectory(dyn, sol, 0.0, T)
    metrics = cycle_metrics(traj, 0.0, robot.length_scale)
    info = {"method": method, "residual": residual, "tol": opts.tol, "law": opts.law,
            "slip_velocity": opts.slip_velocity, "section_state": [float(c) for c in xi],
            "function_evaluations": dyn.nfev, **traj.info}
    if opts.law == "slip-angle":
        info["cornering_stiffness"] = opts.cornering_stiffness
    if jac is not None:
        mu = np.linalg.eigvals(jac)
        info["floquet"] = [float(m.real) if abs(m.imag) < 1e-9 else [float(m.real), float(m.imag)] for m in mu]
        info["stable"] = bool(np.max(np.abs(mu)) < 1.0)
    if not converged:
        info["reason"] = f"the section state did not repeat to {opts.tol:g} within {opts.max_periods} periods"
    return PeriodicResult(metrics=metrics, periods=periods, converged=converged, trajectory=traj, engine="smooth",
                          omega=w, wall_s=time.perf_counter() - start, info=info)


def warm() -> None:
    """Compile (or load from numba's cache) the smooth engine's kernels in this process."""
    from analytic.gaits import preset_gait
    from analytic.robot import RobotParams

    for law in LAWS:
        dyn = SmoothDynamics(RobotParams(), preset_gait("shifted-circle", 3.6), SmoothOptions(law=law))
        y = np.zeros(6)
        dyn.fun(0.0, y)
        dyn.jac(0.0, y)
        n = dyn.robot.n_links
        smooth_samples(dyn.geo, dyn.gp, dyn.lp, np.zeros(1), np.zeros((1, 6)), np.empty((1, n)), np.empty((1, n)),
                       np.empty((1, n)), np.empty((1, n - 1)), dyn.work)
