"""Periodic orbits as fixed points of the stroboscopic Poincare map, and their Floquet multipliers.

The shape q_s(t) is prescribed (Eq. 9) and T-periodic, and the dynamics is SE(2)-invariant, so the
state at the section t = kT is the normalised body-frame velocity
    xi = (R(-theta) (xdot, ydot) / (l omega), thetadot / omega)
plus the stick/slip mode there; positions follow by a rigid motion. The period map
P: (xi, mode) at t = 0 -> (xi, mode) at t = T is integrated from q_b = 0, so P(xi) = xi is a
periodic orbit up to a rigid motion: the paper's periodic solution (Section 5.1).

Admissible states: a wheel that sticks at the section has v_i = 0, which pins xi to an affine
manifold A xi = c (k sticking wheels, k rows of W_b). P maps that manifold of the section mode
into itself, so only its 3 - k directions are physical; dP restricted to them carries the
non-trivial multipliers and the k pinned directions contribute multipliers 0. With three
independent sticking rows (N = 3: all wheels sticking) the section state is forced by the shape
(Eq. 6): the orbit is found exactly and dP = 0. Chains of N links: the same, with N wheels.
"""

from __future__ import annotations

import math
import time
from typing import Literal, NamedTuple

import numpy as np

from analytic.body_dynamics import BodyDynamics
from analytic.hybrid import HybridOptions, HybridRun, HybridSimulationError, Mode, initial_state, simulate
from analytic.metrics import COULOMB_TOL, coulomb_violation, cycle_metrics, flag_coulomb, normal_force_ratio
from analytic.periodic import body_frame_velocity
from analytic.robot import Robot
from analytic.trajectory import PeriodicResult

Kernel = Literal["auto", "fast", "reference"]


def _simulator(kernel: Kernel):
    """The hybrid integrator: the compiled kernel ("fast"), hybrid.simulate ("reference"), or the
    compiled one when numba is importable ("auto")."""
    if kernel == "reference":
        return simulate
    if kernel in ("fast", "auto"):
        try:
            from analytic.fast_kernel import simulate_fast
        except ImportError:
            if kernel == "fast":
                raise
            return simulate
        return simulate_fast
    raise ValueError(f"unknown kernel {kernel!r}; choose auto, fast or reference")


def state_from_section(xi: np.ndarray, robot: Robot, omega: float) -> np.ndarray:
    """y at the section with q_b = 0 for the normalised body-frame velocity xi (inverse of
    periodic.body_frame_velocity at theta = 0)."""
    lw = robot.l * omega
    return np.array([0.0, 0.0, 0.0, lw * xi[0], lw * xi[1], omega * xi[2]])


class MapValue(NamedTuple):
    """P(xi, mode): the section state and mode one period later, and the run that produced them."""

    xi: np.ndarray
    mode: Mode
    run: HybridRun


def poincare_map(robot: Robot, gait, xi: np.ndarray, mode: Mode | None = None,
                 options: HybridOptions | None = None, kernel: Kernel = "auto", record: bool = False) -> MapValue:
    """The period map P: (xi, mode) at t = 0 -> (xi, mode) at t = T (mode None: a consistent one).

    A sticking wheel's v_i = 0 is enforced on the start (the integrator's M_bb-orthogonal
    projection); the returned mode is the one in force just before the section, which is the one
    the next period starts in.
    """
    xi = np.asarray(xi, dtype=float)
    if xi.shape != (3,) or not np.all(np.isfinite(xi)):
        raise ValueError(f"xi must be 3 finite numbers, got {xi!r}")
    return _Counter(robot, gait, options or HybridOptions(), kernel)(xi, mode, record=record)


def admissible_section(robot: Robot, gait, mode: Mode) -> tuple[np.ndarray, np.ndarray]:
    """(xi_p, N): the section states compatible with ``mode`` are xi_p + N z.

    Sticking wheel i needs v_i = w_b,i . qdot_b + w_s,i . qdot_s = 0 at t = 0 (Eq. 3-4); in the
    normalised coordinates that is A xi = c. N is an orthonormal basis of null(A) (3 x (3 - k)),
    xi_p the least-norm solution.
    """
    stick = [i for i in range(len(mode)) if mode[i] == 0]
    if not stick:
        return np.zeros(3), np.eye(3)
    wb, wsqd, _ = BodyDynamics(robot, gait).constraint_rows(0.0, np.zeros(6))
    lw, w = robot.l * gait.omega, gait.omega
    A = wb[stick] * np.array([lw, lw, w])
    c = -wsqd[stick]
    xi_p = np.linalg.lstsq(A, c, rcond=None)[0]
    _, sv, vt = np.linalg.svd(A)
    rank = int(np.sum(sv > 1e-12 * max(1.0, sv[0])))
    return xi_p, vt[rank:].T


def _multipliers_json(mu: np.ndarray) -> list:
    """Floquet multipliers as JSON: a real number, or [re, im] for a complex one; largest |mu| first."""
    out: list = []
    for m in sorted(mu, key=lambda z: (-abs(z), -z.real, -z.imag)):
        if abs(m.imag) <= 1e-12 * max(1.0, abs(m)):
            out.append(float(m.real))
        else:
            out.append([float(m.real), float(m.imag)])
    return out


class _Counter:
    """Period maps with a call count (the solver's cost in periods integrated), and what the solver
    asks of one (robot, gait) again and again, computed once: the admissible section of each mode."""

    def __init__(self, robot: Robot, gait, options: HybridOptions, kernel: Kernel) -> None:
        self.robot, self.gait, self.options = robot, gait, options
        self.sim = _simulator(kernel)
        self.kernel = "reference" if self.sim is simulate else "fast"
        self.calls = 0
        self._sections: dict[Mode, tuple[np.ndarray, np.ndarray]] = {}
        self._dyn: BodyDynamics | None = None

    def section(self, mode: Mode) -> tuple[np.ndarray, np.ndarray]:
        """admissible_section(robot, gait, mode), cached per mode (callers must not write to it)."""
        key = tuple(int(c) for c in mode)
        if key not in self._sections:
            self._sections[key] = admissible_section(self.robot, self.gait, key)
        return self._sections[key]

    def dynamics(self) -> BodyDynamics:
        """One BodyDynamics of (robot, gait) for the section checks."""
        if self._dyn is None:
            self._dyn = BodyDynamics(self.robot, self.gait)
        return self._dyn

    def __call__(self, xi: np.ndarray, mode: Mode | None, record: bool = False,
                 options: HybridOptions | None = None) -> MapValue:
        self.calls += 1
        g = self.gait
        run = self.sim(self.robot, g, 0.0, g.period, state_from_section(xi, self.robot, g.omega), mode,
                       options or self.options, record=record)
        return MapValue(body_frame_velocity(run.y_end, self.robot, g.omega), run.mode_end, run)


def _signature(run: HybridRun) -> tuple:
    """The sequence of mode transitions of a period: P is smooth where it does not change."""
    return tuple((tuple(e["from"]), tuple(e["to"])) for e in run.events)


def _jacobian(P: _Counter, base: MapValue, xi: np.ndarray, mode: Mode, N: np.ndarray, step: float,
              central: bool, options: HybridOptions | None = None) -> tuple[np.ndarray | None, bool]:
    """(N^T dP N, one_sided) by finite differences along the admissible directions (columns of N).

    base = P(xi, mode). Event times move with the perturbation, so the differences include the
    saltation of every transition in the period. A perturbed run whose sequence of transitions
    differs from the base run's lies across a kink of P (a grazing contact): that side is dropped
    (one-sided difference), then the step shrunk 100-fold; None if no side is smooth.
    """
    sig = _signature(base.run)
    n = N.shape[1]
    J = np.empty((n, n))
    one_sided = False

    def smooth_at(x: np.ndarray) -> MapValue | None:
        try:
            f = P(x, mode, options=options)
        except HybridSimulationError:
            return None  # a perturbed start with no consistent continuation: not a smooth side
        return f if f.mode == mode and _signature(f.run) == sig else None

    for j in range(n):
        col = None
        for h in (step, step / 100):
            fp = smooth_at(xi + h * N[:, j])
            fm = smooth_at(xi - h * N[:, j]) if central or fp is None else None
            if fp is not None and fm is not None:
                col = (fp.xi - fm.xi) / (2 * h)
            elif fp is not None:
                col, one_sided = (fp.xi - base.xi) / h, one_sided or central
            elif fm is not None:
                col, one_sided = (base.xi - fm.xi) / h, one_sided or central
            if col is not None:
                break
            one_sided = True
        if col is None:
            return None, True
        J[:, j] = N.T @ col
    return J, one_sided


def floquet_multipliers(robot: Robot, gait, xi: np.ndarray, mode: Mode,
                        options: HybridOptions | None = None, kernel: Kernel = "auto",
                        step: float = 1e-5) -> np.ndarray | None:
    """Eigenvalues of dP at a fixed point (xi, mode), hybrid transitions included (3 values).

    dP is taken on the 3 - k admissible directions by central differences with a tighter
    integration (rtol 1e-12) so that the finite-difference noise stays ~1e-7; the k directions
    pinned by sticking wheels give multipliers 0. None where P is not smooth at the point.
    """
    return _floquet(_Counter(robot, gait, _tight(options or HybridOptions()), kernel), xi, mode, step)[0]


def _tight(opts: HybridOptions) -> HybridOptions:
    """The integration used for the multipliers: rtol <= 1e-12, atol <= 1e-14."""
    return HybridOptions(**{**opts.__dict__, "rtol": min(opts.rtol, 1e-12), "atol": min(opts.atol, 1e-14)})


def _central_jacobian(P: _Counter, xi: np.ndarray, mode: Mode, N: np.ndarray, step: float,
                      sig: tuple) -> np.ndarray | None:
    """N^T dP N by central differences when every perturbed period keeps ``mode`` and the transition
    sequence ``sig``, else None. The same differences as ``_jacobian``'s first step, without its base run
    (which only serves a one-sided fallback)."""
    n = N.shape[1]
    J = np.empty((n, n))
    for j in range(n):
        try:
            fp, fm = P(xi + step * N[:, j], mode), P(xi - step * N[:, j], mode)
        except HybridSimulationError:
            return None
        if not all(f.mode == mode and _signature(f.run) == sig for f in (fp, fm)):
            return None
        J[:, j] = N.T @ ((fp.xi - fm.xi) / (2 * step))
    return J


def _floquet(P: _Counter, xi: np.ndarray, mode: Mode, step: float,
             hint: MapValue | None = None) -> tuple[np.ndarray | None, bool, np.ndarray | None]:
    """(multipliers, one_sided, J): one_sided where the orbit grazes (P has a kink at the point); J = N^T dP N on
    the mode's admissible directions (None where there is none).

    hint: the period from the fixed point already integrated (the solver's recorded one). Where it ends in
    ``mode`` and every perturbed period keeps its transition sequence, P is smooth on both sides and the
    central differences need no base period of their own; otherwise the base is integrated and the
    differences taken as ``_jacobian`` takes them (one-sided, shrunk steps)."""
    xi_p, N = P.section(mode)
    k = 3 - N.shape[1]
    if N.shape[1] == 0:
        return np.zeros(3, dtype=complex), False, None
    xi = xi_p + N @ (N.T @ (np.asarray(xi) - xi_p))
    if hint is not None and hint.mode == mode:
        J = _central_jacobian(P, xi, mode, N, step, _signature(hint.run))
        if J is not None:
            return np.concatenate([np.linalg.eigvals(J).astype(complex), np.zeros(k, dtype=complex)]), False, J
    base = P(xi, mode)
    if base.mode != mode:
        return None, True, None
    J, one_sided = _jacobian(P, base, xi, mode, N, step, central=True)
    if J is None:
        return None, True, None
    return np.concatenate([np.linalg.eigvals(J).astype(complex), np.zeros(k, dtype=complex)]), one_sided, J


def _forced(P: _Counter, mode: Mode | None) -> bool:
    """Whether the sticking wheels of ``mode`` pin the whole section state (3 independent rows: for
    N = 3 all wheels sticking, where the state is the no-slip one of Eq. 6)."""
    if mode is None or sum(c == 0 for c in mode) < 3:
        return False
    return P.section(mode)[1].shape[1] == 0


def _section_ok(P: _Counter, xi: np.ndarray, mode: Mode) -> bool:
    """Whether every slipping wheel of ``mode`` still slips its way (sgn v_i = mode_i) at xi."""
    v = P.dynamics().evaluate(0.0, state_from_section(xi, P.robot, P.gait.omega), mode)[2]
    return all(mode[i] == 0 or mode[i] * v[i] > 0 for i in range(len(mode)))


def periodic_fixed_point(robot: Robot, gait, tol: float = 1e-8,
                         options: HybridOptions | None = None, *, kernel: Kernel = "auto", **kw) -> PeriodicResult:
    """The periodic orbit as a fixed point of P (see ``_fixed_point``), checked against the friction law.

    An orbit whose recorded period breaks Eq. 18-19 (coulomb_violation > COULOMB_TOL: an event was
    missed) is not reported as converged: with the compiled kernel the reference integrator is tried
    instead (info["kernel_fallback"]); if that breaks the law too, converged = False with the reason.
    """
    res = _fixed_point(robot, gait, tol, options, kernel=kernel, **kw)
    if res.converged and res.info["coulomb_violation"] > COULOMB_TOL and res.info["kernel"] != "reference":
        ref = _fixed_point(robot, gait, tol, options, kernel="reference", **kw)
        ref.info["kernel_fallback"] = (f"the {res.info['kernel']} kernel's orbit broke the friction law by "
                                       f"{res.info['coulomb_violation']:.2e}")
        res = ref
    return flag_coulomb(res, robot)


def _fixed_point(robot: Robot, gait, tol: float = 1e-8,
                         options: HybridOptions | None = None, *, kernel: Kernel = "auto",
                         xi0: np.ndarray | None = None, mode0: Mode | None = None,
                         transient_periods: int = 2, max_newton: int = 12, max_periods: int = 200,
                         fd_step: float = 1e-6, floquet: bool = True,
                         jac0: np.ndarray | None = None) -> PeriodicResult:
    """The periodic orbit as a fixed point of P, its measured period, and its Floquet multipliers.

    Start: a short transient (``transient_periods`` periods, at least one) from the paper's initial condition,
    or from (xi0, mode0) (0 periods: Newton starts at xi0, e.g. a neighbour's fixed point; ``jac0``, the
    neighbour's dP in xi's coordinates, info["section_jacobian"], serves Newton as its Jacobian while the
    steps it gives converge fast: a chord method, see ``_newton``). Then:
      * all wheels stick at the section: the state there is forced by the shape (Eq. 6), so the
        fixed point is exact if one period from it ends all-sticking ("exact-all-stick"; in a longer
        chain three sticking wheels with independent rows pin it the same way: "exact-forced");
      * otherwise Newton on the admissible coordinates z of the section mode, with dP by forward
        differences, halving steps that do not lower the residual ("fixed-point-newton");
      * if Newton fails (the section mode keeps changing, P not smooth, no progress), plain
        iteration of P from the best point ("fixed-point-iteration"), up to ``max_periods``, then Newton once
        more from where the iteration ended (a multiplier near 1 contracts slowly, but brings Newton within reach).
    Convergence: max |P(xi) - xi| < tol with the same section mode (periodic.py's criterion), and, where a
    Jacobian of P is known there (the Floquet one, else Newton's), the error bound that residual implies,
    ||(I - dP)^-1|| max |P(xi) - xi| (``fixed_point_conditioning``), below tol as well. Near a multiplier 1 (large
    omega^2 l / (mu g): friction acts ~1 / that per period, P is nearly the identity) a residual below tol holds
    far from the orbit: such a point gets up to 4 chord steps on the tighter maps (info["refined_steps"]), and
    where the bound stays above tol it is reported not converged, info["reason"] naming the bound.
    The metrics are those of the period from the fixed point, recorded once more.

    info: method, residual, tol, newton_iterations, branch ("periodic" from the paper's initial condition,
    "start" from xi0), section_mode, section_state, map_evaluations,
    kernel, floquet (JSON list: reals or [re, im]), stable (max |multiplier| < 1), conditioning
    (``Conditioning.as_json``; None where not judged: a forced state, no fixed point found, a P with no smooth
    side), reason (where not converged).
    ``periods`` counts every period integrated (transient, Newton, differences, recording).
    """
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be finite and > 0, got {tol!r}")
    if max_periods < 1:
        raise ValueError(f"max_periods must be >= 1, got {max_periods!r}")
    start = time.perf_counter()
    opts = options or HybridOptions()
    P = _Counter(robot, gait, opts, kernel)
    if xi0 is None:
        xi = body_frame_velocity(initial_state(robot, gait), robot, gait.omega)
    else:
        xi = np.asarray(xi0, dtype=float)
    mode = mode0
    if transient_periods < 0:
        raise ValueError(f"transient_periods must be >= 0, got {transient_periods!r}")
    # From the paper's initial condition at least one period (it fixes the mode); from a given start (a
    # neighbour's fixed point in a continued sweep) none is needed: Newton starts there.
    for _ in range(transient_periods if xi0 is not None else max(1, transient_periods)):
        xi, mode, _ = P(xi, mode)
        if _forced(P, mode):
            break
    method, fixed, run, residual, newton_iterations, plain_steps = "", None, None, math.inf, 0, 0
    at_fixed: MapValue | None = None  # the recorded period from the fixed point
    newton_jac: np.ndarray | None = None  # Newton's last dP (admissible coordinates of the section mode), if any
    failure: str | None = None  # why no fixed point was found
    if _forced(P, mode):
        xi_k = P.section(mode)[0]  # the kinematic state (Eq. 6 for N = 3)
        f = P(xi_k, mode, record=True)
        res_k = float(np.max(np.abs(f.xi - xi_k)))
        if f.mode == mode and res_k < tol:  # forced by the shape: exact, but still checked
            exact = "exact-all-stick" if all(c == 0 for c in mode) else "exact-forced"
            method, fixed, run, residual = exact, xi_k, f.run, res_k
        else:
            xi, mode = f.xi, f.mode
    # The period from the solvers' fixed point, recorded, gives the metrics. Recording interpolates inside the
    # steps and leaves them as they are (both drivers), so a recorded map is the unrecorded one, bit for bit,
    # with its samples: Newton records its full steps (the last is nearly always its fixed point's period) and
    # the recorded check runs again only where the best point's map went unrecorded. (The solver re-projects its
    # point on the section, so the section state reported and the recorded period's start may differ in the last
    # bits, as they did when the check integrated the period again.)
    if fixed is None:
        out = _newton(P, xi, mode, tol, max_newton, fd_step, jac0=jac0 if xi0 is not None else None)
        newton_iterations, plain_steps = out["iterations"], out["plain_steps"]
        xi, mode = out["xi"], out["mode"]
        f = None
        if out["converged"]:
            best = out["f"]
            f = best if best.run.trajectory is not None else _recorded_check(P, xi, mode, tol)
        if f is not None:
            method, fixed, run, residual = "fixed-point-newton", xi, f.run, float(np.max(np.abs(f.xi - xi)))
            at_fixed, newton_jac = f, out["jacobian"]
    converged = fixed is not None
    if not converged:
        method = "fixed-point-iteration"
        last = (xi, mode)
        for _ in range(max_periods):
            f = P(xi, mode)
            residual = float(np.max(np.abs(f.xi - xi)))
            if residual < tol and f.mode == mode:
                g = _recorded_check(P, xi, mode, tol)
                if g is not None:
                    fixed, run, converged, residual = xi, g.run, True, float(np.max(np.abs(g.xi - xi)))
                    at_fixed = g
                    break
            last = (xi, mode)
            xi, mode = f.xi, f.mode
        if fixed is None:
            # The iteration contracts slowly where a multiplier nears 1, but it ends near the orbit: Newton from there.
            out = _newton(P, xi, mode, tol, max_newton, fd_step)
            newton_iterations, plain_steps = newton_iterations + out["iterations"], plain_steps + out["plain_steps"]
            if out["converged"]:
                g = out["f"] if out["f"].run.trajectory is not None else _recorded_check(P, out["xi"], out["mode"], tol)
                if g is not None:
                    xi, mode, newton_jac = out["xi"], out["mode"], out["jacobian"]
                    fixed, run, converged, residual = xi, g.run, True, float(np.max(np.abs(g.xi - xi)))
                    at_fixed = g
        if fixed is None:  # the metrics are those of the last period iterated, recorded
            fixed, run = xi, P(last[0], last[1], record=True).run
            failure = (f"no fixed point to tol {tol:g}: Newton, {max_periods} periods of iteration and Newton again "
                       f"ended at residual {residual:.1e}")
    mu, one_sided, J = None, False, None
    Pt = _Counter(robot, gait, _tight(opts), kernel)
    Pt._sections = P._sections  # the admissible sections depend on (robot, gait) only, not on the tolerances
    if converged and floquet:
        mu, one_sided, J = _floquet(Pt, fixed, mode, 1e-5, hint=at_fixed)
    conditioning, reason, refined_steps = None, failure, 0
    if converged and method in ("fixed-point-newton", "fixed-point-iteration"):
        # A small residual is a fixed point only where I - dP is well conditioned (see fixed_point_conditioning).
        N = P.section(mode)[1]
        Jc = J if J is not None else _check_jacobian(P, newton_jac, at_fixed, fixed, mode, N, fd_step)
        if Jc is not None:
            conditioning = fixed_point_conditioning(Jc, N, residual, fixed)
            if conditioning.error_bound >= tol:  # try harder: chord steps on the tight maps, then judge again
                refined = _refine(Pt, fixed, mode, Jc, N, conditioning, tol)
                if refined is not None and refined.res < residual:
                    fixed, at_fixed, residual = refined.xi, refined.f, refined.res
                    run, refined_steps = refined.f.run, refined.steps
                    if floquet:
                        mu, one_sided, J = _floquet(Pt, fixed, mode, 1e-5, hint=at_fixed)
                    conditioning = fixed_point_conditioning(J if J is not None else Jc, N, residual, fixed)
            if conditioning.error_bound >= tol:
                converged, reason = False, conditioning.reason(tol)
                mu, one_sided, J = None, False, None
    traj = run.trajectory
    metrics = cycle_metrics(traj, 0.0, robot.l)
    # "periodic": the orbit reached from the paper's initial condition (the one `snake periodic` reports);
    # "start": one reached from a given section state (all_orbits' other starts, mirror images, continuation).
    info = {"method": method, "residual": residual, "tol": tol, "newton_iterations": newton_iterations,
            "branch": "periodic" if xi0 is None else "start",
            "coulomb_violation": coulomb_violation(traj, robot, gait.omega),
            "newton_plain_steps": plain_steps,
            "section_mode": list(mode), "section_state": [float(c) for c in fixed],
            "kernel": P.kernel, "events_last_period": len(run.events),
            "normal_force_ratio": normal_force_ratio(traj, robot)}
    info["conditioning"] = None if conditioning is None else conditioning.as_json()
    info["refined_steps"] = refined_steps
    if reason is not None:
        info["reason"] = reason
    P.calls += Pt.calls
    if floquet:
        if J is not None and not one_sided:  # dP in xi's coordinates, for a neighbour's Newton (jac0)
            N = P.section(mode)[1]
            info["section_jacobian"] = (N @ J @ N.T).tolist()
        info["floquet"] = None if mu is None else _multipliers_json(mu)
        info["floquet_one_sided"] = one_sided
        info["stable"] = bool(mu is not None and np.max(np.abs(mu)) < 1.0)
    info["map_evaluations"] = P.calls
    return PeriodicResult(metrics=metrics, periods=P.calls, converged=converged, trajectory=traj,
                          engine="analytic", omega=gait.omega, wall_s=time.perf_counter() - start, info=info)


#: The residual's floor, relative to max(1, |xi|): P(xi) - xi is not known below the rounding of xi and of the
#: period's last steps, so a smaller residual (0 included) does not bound the error any better.
RESIDUAL_FLOOR = 16 * np.finfo(float).eps


class Conditioning(NamedTuple):
    """How well a residual |P(xi) - xi| pins the fixed point xi* (``fixed_point_conditioning``).

    sigma_min: the smallest singular value of I - dP on the admissible directions (0: dP has a multiplier 1).
    inverse_norm: ||N (I - dP)^-1 N^T||_inf, the factor from the residual to the distance to xi* (first order).
    error_bound: inverse_norm * max(residual, RESIDUAL_FLOOR max(1, |xi|)): the bound on max |xi - xi*|.
    closest: the smallest |1 - multiplier| (of dP on the admissible directions).
    """

    sigma_min: float
    inverse_norm: float
    error_bound: float
    closest: float

    def reason(self, tol: float) -> str:
        """Why a point whose error bound is not below ``tol`` is no converged fixed point (one line)."""
        return (f"ill-conditioned fixed point: the residual is small but ||(I - dP)^-1|| = {self.inverse_norm:.1e} "
                f"bounds the section state's error only by {self.error_bound:.1e} (tol {tol:g}); a Floquet "
                f"multiplier lies within {self.closest:.1e} of 1, so the period map is nearly the identity there "
                "and the orbit is not determined")

    def as_json(self) -> dict:
        return {k: (float(v) if math.isfinite(v) else None) for k, v in self._asdict().items()}


def fixed_point_conditioning(J: np.ndarray, N: np.ndarray, residual: float, xi: np.ndarray) -> Conditioning:
    """The error bound that the residual r = P(xi) - xi implies for a fixed point of P, from its Jacobian.

    J = N^T dP N on the admissible directions (columns of N, orthonormal). To first order
    xi - xi* = -N (I - J)^-1 N^T r, so max |xi - xi*| <= ||N (I - J)^-1 N^T||_inf max |r|. Near a multiplier 1
    (a map that is nearly the identity, or a neutral direction) the factor is large, and a residual below tol
    says nothing about the distance to the orbit. The residual is floored at the rounding of xi: an exact 0
    bounds nothing better.
    """
    n = J.shape[0]
    if n == 0:
        return Conditioning(math.inf, 0.0, 0.0, math.inf)
    A = np.eye(n) - np.asarray(J, dtype=float)
    sigma_min = float(np.linalg.svd(A, compute_uv=False).min())
    closest = float(np.min(np.abs(1.0 - np.linalg.eigvals(J))))
    r = max(float(residual), RESIDUAL_FLOOR * max(1.0, float(np.max(np.abs(xi)))))
    try:
        inverse_norm = float(np.linalg.norm(N @ np.linalg.solve(A, N.T), np.inf))
    except np.linalg.LinAlgError:
        inverse_norm = math.inf
    if not math.isfinite(inverse_norm):
        inverse_norm = math.inf
    return Conditioning(sigma_min, inverse_norm, inverse_norm * r, closest)


def _check_jacobian(P: _Counter, newton_jac: np.ndarray | None, at_fixed: MapValue | None, xi: np.ndarray,
                    mode: Mode, N: np.ndarray, step: float) -> np.ndarray | None:
    """The dP that judges a fixed point's conditioning where no Floquet multipliers were taken: Newton's last one
    (taken one step before the point), else forward differences from the fixed point's period (N columns' maps)."""
    if newton_jac is not None and newton_jac.shape == (N.shape[1], N.shape[1]):
        return newton_jac
    if at_fixed is None or N.shape[1] == 0:
        return None
    return _jacobian(P, at_fixed, xi, mode, N, step, central=False)[0]


class _Refined(NamedTuple):
    xi: np.ndarray
    f: MapValue
    res: float
    steps: int


def _refine(P: _Counter, xi: np.ndarray, mode: Mode, J: np.ndarray, N: np.ndarray, cond: Conditioning,
            tol: float, max_steps: int = 4) -> _Refined | None:
    """Chord steps xi <- xi + N (I - J)^-1 N^T (P(xi) - xi) on P's maps (the tight ones: their residual goes
    lower), each kept only where it lowers the residual and keeps the mode, until the error bound
    cond.inverse_norm * residual is below tol. The best point and its recorded period, or None if no step gained."""
    if not math.isfinite(cond.inverse_norm):
        return None
    xi_p = P.section(mode)[0]
    A = np.eye(N.shape[1]) - J
    f = P(xi, mode, record=True)
    if f.mode != mode:
        return None
    res = float(np.max(np.abs(f.xi - xi)))
    best = _Refined(xi, f, res, 0)
    floor = RESIDUAL_FLOOR * max(1.0, float(np.max(np.abs(xi))))
    for _ in range(max_steps):
        if cond.inverse_norm * max(best.res, floor) < tol:
            break
        cand = best.xi + N @ np.linalg.solve(A, N.T @ (best.f.xi - best.xi))
        cand = xi_p + N @ (N.T @ (cand - xi_p))
        if not _section_ok(P, cand, mode):
            break
        fc = P(cand, mode, record=True)
        rc = float(np.max(np.abs(fc.xi - cand)))
        if fc.mode != mode or rc >= best.res:
            break
        best = _Refined(cand, fc, rc, best.steps + 1)
    return best


def _recorded_check(P: _Counter, xi: np.ndarray, mode: Mode, tol: float) -> MapValue | None:
    """P(xi, mode) recorded (its samples for the metrics), if xi is a fixed point of it to tol in ``mode``.

    The solvers iterate unrecorded maps. A recorded period takes the same steps and ends in the same state
    (tests/test_drivers.py), so this holds wherever the solver's last map met tol; the samples cost ~25 %
    more derivative evaluations and the Trajectory's outputs."""
    f = P(xi, mode, record=True)
    return f if f.mode == mode and float(np.max(np.abs(f.xi - xi))) < tol else None


#: A chord step (Newton with a neighbour's Jacobian, ``_newton``'s jac0) must shrink the residual this much, or the
#: next step takes a Jacobian of its own.
CHORD_RATIO = 0.1


def _newton(P: _Counter, xi: np.ndarray, mode: Mode, tol: float, max_iter: int, step: float,
            jac0: np.ndarray | None = None) -> dict:
    """Safeguarded Newton on z (xi = xi_p + N z) for N^T (P(xi) - xi) = 0 in the section mode.

    Iterates to max(tol / 1000, 1e-12); converged if the best residual reached is below tol.
    A step must lower the residual: the Newton step is tried first, then the plain step P(xi)
    (already computed, so one map), then the Newton step halved twice. The plain step rescues
    the iterates where P is not smooth: a grazing contact at the fixed point (a force touching
    the Coulomb bound) makes dP one-sided and the difference quotient may straddle the kink.
    A change of the section mode under an iterate is taken as a plain step and the coordinates
    rebuilt (at most 4 times). Returns the best point, its map ("f"; recorded where it was a full Newton step),
    whether it converged, and the counts.

    jac0 (3 x 3, xi's coordinates): a neighbour's dP (a continued sweep's previous fixed point), used instead of
    the forward differences (1-3 maps) while its steps shrink the residual by CHORD_RATIO each; the first that
    does not, or finds no better point, and any change of the section mode, go back to differences. Where P
    changes little between neighbours the chord step lands as close as Newton's: the same fixed point to the
    solver's target.
    """
    # Newton is quadratic: going 1000x below tol costs about one more step and makes the section
    # state (and the metrics) accurate to ~tol/1000 instead of tol/(1 - rho).
    target = max(tol * 1e-3, 1e-12)
    best = {"xi": xi, "mode": mode, "res": math.inf, "converged": False, "iterations": 0, "plain_steps": 0,
            "f": None}
    switches = plain = it = 0
    prev_res = math.inf
    f = None
    chord, chord_step = (None if jac0 is None else np.asarray(jac0, dtype=float)), False
    last_jac: tuple[Mode, np.ndarray] | None = None  # the last dP taken (its mode's admissible coordinates)
    while it < max_iter:
        xi_p, N = P.section(mode)
        xi = xi_p + N @ (N.T @ (xi - xi_p))
        if f is None:
            f = P(xi, mode)
        if f.mode != mode:
            switches += 1
            if switches > 4:
                break
            xi, mode, f, chord = f.xi, f.mode, None, None  # the neighbour's dP is of the other mode
            continue
        r = f.xi - xi
        res = float(np.max(np.abs(r)))
        if chord_step and res > CHORD_RATIO * prev_res:
            # Too slow a contraction: the next step takes its own Jacobian, and the stop rule below (a Newton step
            # that no longer gains is at the noise floor) must not read the chord's slowness as that floor.
            chord, chord_step, prev_res = None, False, math.inf
        if res < best["res"]:
            best.update(xi=xi, mode=mode, res=res, f=f)
        if res < target or N.shape[1] == 0:  # k = 3: a forced state, nothing to solve for
            break
        if res < tol and res > 0.5 * prev_res:
            break  # converged to tol and no longer gaining (noise floor, or a kink of P)
        prev_res = res
        it += 1
        chord_step = chord is not None
        J = N.T @ chord @ N if chord_step else _jacobian(P, f, xi, mode, N, step, central=False)[0]
        if J is not None:
            last_jac = (mode, J)
        cands: list[tuple[str, np.ndarray]] = []
        if J is not None:
            try:
                dz = np.linalg.solve(J - np.eye(J.shape[0]), -(N.T @ r))
                cands.append(("newton", xi + N @ dz))
            except np.linalg.LinAlgError:
                dz = None
        cands.append(("plain", xi_p + N @ (N.T @ (f.xi - xi_p))))
        if J is not None and dz is not None:
            cands += [("halved", xi + N @ (dz / 2)), ("halved", xi + N @ (dz / 4))]
        plain_eval = None
        for kind, cand in cands:
            if not _section_ok(P, cand, mode):
                continue
            fc = P(cand, mode, record=kind == "newton")  # a full step is nearly always the last (see _fixed_point)
            if kind == "plain":
                plain_eval = fc
            if fc.mode == mode and np.max(np.abs(fc.xi - cand)) < res:
                xi, f = cand, fc
                plain += kind == "plain"
                break
        else:
            if chord_step:  # the neighbour's Jacobian led nowhere better: take one of this point's own
                chord, chord_step, prev_res = None, False, math.inf
                continue
            if plain_eval is None or plain_eval.mode == mode or switches >= 4:
                break
            # Two plain steps lead to another section mode: follow them (the transient was short).
            switches += 1
            plain += 1
            xi, mode, f = plain_eval.xi, plain_eval.mode, None
    if last_jac is None and chord is not None:  # met the target at the neighbour's start: its dP is the one known
        Nb = P.section(best["mode"])[1]
        last_jac = (best["mode"], Nb.T @ chord @ Nb)
    jac = last_jac[1] if last_jac is not None and last_jac[0] == best["mode"] else None
    best.update(iterations=it, plain_steps=plain, converged=best["res"] < tol, jacobian=jac)
    return best


def find_orbits(robot: Robot, gait, starts: list[tuple[np.ndarray, Mode | None]],
                tol: float = 1e-8, kernel: Kernel = "auto", same: float = 1e-6) -> list[PeriodicResult]:
    """Distinct periodic orbits reached from several section states (xi0, mode0): coexistence check.

    Two results are the same orbit when their section modes agree and their section states are
    within ``same``. Non-converged starts are dropped, and so are "orbits" that break the friction
    law somewhere (coulomb_violation > 1e-8): near a grazing contact a missed event can make one.
    """
    found: list[PeriodicResult] = []
    for xi0, mode0 in starts:
        try:
            res = periodic_fixed_point(robot, gait, tol, kernel=kernel, xi0=xi0, mode0=mode0, transient_periods=1)
        except HybridSimulationError:
            continue
        if not res.converged or coulomb_violation(res.trajectory, robot, gait.omega) > 1e-8:
            continue  # a start that ends on an orbit breaking Eq. 18-19 met a missed event, not an orbit
        s = np.array(res.info["section_state"])
        if not any(r.info["section_mode"] == res.info["section_mode"]
                   and np.max(np.abs(np.array(r.info["section_state"]) - s)) < same for r in found):
            found.append(res)
    return found


# ---- All coexisting orbits: multi-start over the section, mirror images from the gait's symmetry ----


def reflection_symmetric(gait) -> bool:
    """Whether the gait has the symmetry S: phi(t + T/2) = -phi(t) (no offsets, odd harmonics only; the
    circle and the ellipse). S - a mirror reflection of the plane with a half-period shift - maps
    solutions of the hybrid model to solutions, so an orbit is S-symmetric (straight-line motion,
    Delta theta = 0) or has a mirror twin with the same Delta d and slip % and the opposite rotation."""
    a, S, C = gait.fourier()
    if np.any(a != 0.0):
        return False
    even = np.arange(S.shape[1]) % 2 == 1  # columns k = 2, 4, ...
    return not (np.any(S[:, even] != 0.0) or np.any(C[:, even] != 0.0))


def mirror_section(P: _Counter, xi: np.ndarray, mode: Mode) -> tuple[np.ndarray, Mode]:
    """S applied to the section state (xi, mode) of an orbit: the state half a period on (from the orbit),
    reflected - y-velocity and rotation rate change sign, and every wheel's slip direction."""
    g = P.gait
    run = P.sim(P.robot, g, 0.0, 0.5 * g.period, state_from_section(xi, P.robot, g.omega), mode, P.options,
                record=False)
    h = body_frame_velocity(run.y_end, P.robot, g.omega)
    return np.array([h[0], -h[1], -h[2]]), tuple(-c for c in run.mode_end)


def _same_orbit(a: PeriodicResult, b: PeriodicResult, same: float) -> bool:
    return (a.info["section_mode"] == b.info["section_mode"]
            and float(np.max(np.abs(np.array(a.info["section_state"]) - np.array(b.info["section_state"])))) < same)


def all_orbits(robot: Robot, gait, n_starts: int = 16, seed: int = 0, tol: float = 1e-8, kernel: Kernel = "auto",
               spread: float = 0.5, same: float = 1e-6) -> dict:
    """Every periodic orbit that a multi-start search finds, each checked like any other (Coulomb law).

    Starts: the paper's initial condition first (the orbit ``snake periodic`` returns: "periodic_branch"),
    then n_starts - 1 section states xi_0 + spread |xi_0| N(0, 1) (seeded), each with a consistent
    mode; and, for an S-symmetric gait (``reflection_symmetric``), the mirror image of every orbit found
    (not counted as a start). An orbit's basin is the fraction of the n_starts starts that reached it.
    A start that fails or reaches no orbit obeying the friction law is counted under "unresolved"
    with its reason. Returns {"orbits": [(PeriodicResult, info)], "starts", "unresolved", "periodic_branch"}.
    """
    if n_starts < 1:
        raise ValueError(f"--starts must be >= 1, got {n_starts}")
    rng = np.random.default_rng(seed)
    xi0 = body_frame_velocity(initial_state(robot, gait), robot, gait.omega)
    starts: list[tuple[np.ndarray | None, Mode | None]] = [(None, None)]
    starts += [(xi0 + spread * max(1.0, float(np.abs(xi0).max())) * rng.normal(size=3), None)
               for _ in range(n_starts - 1)]
    symmetric_gait = reflection_symmetric(gait)
    orbits: list[list] = []  # [result, hits, extra]
    unresolved: list[str] = []
    branch = None

    def reach(x, m) -> PeriodicResult | str:
        try:
            kw = {} if x is None else {"xi0": x, "mode0": m, "transient_periods": 1}
            res = periodic_fixed_point(robot, gait, tol, kernel=kernel, **kw)
        except HybridSimulationError as exc:
            return f"HybridSimulationError: {exc}"
        if not res.converged:
            return res.info.get("reason") or f"not converged (residual {res.info.get('residual')})"
        return res

    def register(res: PeriodicResult, hit: bool, mirror_of: int | None = None) -> int:
        for k, o in enumerate(orbits):
            if _same_orbit(o[0], res, same):
                o[1] += hit
                return k
        orbits.append([res, int(hit), {"mirror_of": mirror_of}])
        return len(orbits) - 1

    for j, (x, m) in enumerate(starts):
        res = reach(x, m)
        if isinstance(res, str):
            unresolved.append(res)
            continue
        k = register(res, True)
        if j == 0:
            branch = k
    if symmetric_gait:
        P = _Counter(robot, gait, HybridOptions(), kernel)
        for k in range(len(orbits)):
            res = orbits[k][0]
            mx, mm = mirror_section(P, np.array(res.info["section_state"]), tuple(res.info["section_mode"]))
            twin = reach(mx, mm)
            if isinstance(twin, str):
                orbits[k][2]["mirror"] = f"the mirror image did not converge: {twin}"
                continue
            kk = register(twin, False, mirror_of=k)
            orbits[k][2]["symmetric"] = kk == k
            if kk != k:
                orbits[kk][2]["symmetric"] = False
                orbits[k][2].setdefault("mirror", kk)
                orbits[kk][2]["mirror"] = k
    out = []
    for res, hits, extra in orbits:
        info = {"basin": hits / n_starts, **extra}
        out.append((res, info))
    return {"orbits": out, "starts": n_starts, "unresolved": unresolved, "periodic_branch": branch,
            "symmetric_gait": symmetric_gait}
