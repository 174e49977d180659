"""Geometric gait design: the no-slip loop of largest displacement per cycle within an amplitude bound.

With all three wheels sticking the net motion of a gait is geometric (Eq. 6; analytic.geometry): it depends on
the loop the gait draws in the shape space (phi1, phi2) alone. This module finds the *curvature-optimal* loop:
among first-order loops (Eq. 9 with a free phase between the joints)

    phi1(t) = alpha1 + beta1 sin(omega t),   phi2(t) = alpha2 + beta2 sin(omega t + psi),   beta_j >= 0,

(psi = pi/2 is the paper's Eq. 9, phi2 = alpha2 + beta2 cos(omega t); psi -> -psi runs the loop backwards, which
inverts the net motion and keeps Delta d, so 0 <= psi <= pi), the one that maximises the exact no-slip
displacement per period Delta d / l (Eq. 6 integrated over one period), subject to

- the amplitude bound max_t |phi_j(t)| = |alpha_j| + beta_j <= phi_max (j = 1, 2), and
- a clearance from the singular set: s det W_b(phi(t)) / (h + l) >= clearance along the loop (Eq. 7), with s the
  sign of det W_b on the reference loop's side (det W_b keeps one sign: the loop neither crosses nor touches the
  singular curves).

Why a clearance and not just "no crossing": A ~ 1/det W_b, and a loop that runs along the singular line breaks
Eq. 8's range condition there, so the no-slip Delta d grows without bound as a loop approaches the line (measured:
docs/geometry.md). The optimum is therefore set by how close the loop may come. The default bound is the paper's
shifted circle (alpha2 = -alpha1 = 0.2 pi, beta = 0.1 pi) scaled to phi_max: its extent is 0.3 pi (the default
phi_max) and its own clearance is the default clearance, so the reference is feasible and the comparison fair.

The search maximises a fast form of the exact motion (``magnus_motion``: the 4th-order Magnus integrator of
g' = g xi, xi = -A(phi) phidot, on the project's connection; it agrees with ``analytic.geometry.no_slip_motion``
to ~1e-9 at the search's 128 steps) by SLSQP from a few deterministic starts; the optimum is then re-evaluated
with ``no_slip_motion`` (solve_ivp, rtol 1e-11) and the Stokes estimate (``stokes_estimate``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import minimize

from analytic import geometry as geo
from analytic.gaits import FourierGait, Gait
from analytic.robot import Robot

PI = math.pi
#: The paper's shifted circle (Section 3, Fig. 5a) as (alpha1, alpha2, beta1, beta2, psi): Eq. 9 is psi = pi/2.
SHIFTED_CIRCLE = (-0.2 * PI, 0.2 * PI, 0.1 * PI, 0.1 * PI, 0.5 * PI)
#: Its extent max_t |phi_j(t)| = |alpha_j| + beta_j: the default amplitude bound phi_max [rad].
DEFAULT_PHI_MAX = 0.3 * PI
#: Samples of the loop on which the clearance constraint is imposed (search) and checked (result).
N_CONSTRAINT, N_CHECK = 256, 4096
#: Steps of the Magnus integrator in the search.
N_MAGNUS = 128
PARAMS = ("alpha1", "alpha2", "beta1", "beta2", "psi")


def loop_gait(x, omega: float = 1.0, name: str = "curvature-optimal") -> FourierGait:
    """The first-order loop (module docstring) with parameters x = (alpha1, alpha2, beta1, beta2, psi)."""
    a1, a2, b1, b2, psi = (float(v) for v in x)
    return FourierGait.from_harmonics((a1, a2), [[b1], [b2]], [[0.0], [psi]], omega, name)


def reference_loop(phi_max: float = DEFAULT_PHI_MAX) -> np.ndarray:
    """The paper's shifted circle scaled so that its extent is phi_max (alpha, beta proportional to phi_max)."""
    x = np.array(SHIFTED_CIRCLE)
    x[:4] *= phi_max / DEFAULT_PHI_MAX
    return x


def reference_gait(phi_max: float = DEFAULT_PHI_MAX, omega: float = 1.0) -> Gait:
    """``reference_loop`` as the paper's Eq. 9 gait (analytic.gaits.Gait; the shifted circle at phi_max = 0.3 pi)."""
    a1, a2, b1, b2, _ = reference_loop(phi_max)
    return Gait(float(a1), float(a2), float(b1), float(b2), omega, "shifted-circle")


def loop_extent(x) -> float:
    """max_j max_t |phi_j(t)| = max_j |alpha_j| + |beta_j| [rad] of a first-order loop."""
    return float(max(abs(x[0]) + abs(x[2]), abs(x[1]) + abs(x[3])))


def relative_det(robot: Robot, x, n: int = N_CONSTRAINT) -> np.ndarray:
    """det W_b(phi(t)) / (h + l) (Eq. 7) at n equally spaced times of one period of the loop x."""
    t = np.arange(n) * (2.0 * PI / n)
    phi = np.stack([x[0] + x[2] * np.sin(t), x[1] + x[3] * np.sin(t + x[4])], axis=-1)
    return np.linalg.det(geo.constraint_blocks(robot, phi)[0]) / (robot.h + robot.l)


def _se2_exp_translation(v: np.ndarray) -> tuple[float, float, float]:
    x, y, th = (float(c) for c in v)
    if abs(th) < 1e-8:
        a, b = 1.0 - th * th / 6.0, 0.5 * th
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th
    return a * x - b * y, b * x + a * y, th


def magnus_motion(robot: Robot, gait, n: int = N_MAGNUS) -> np.ndarray:
    """Net motion (Delta x / l, Delta y / l, Delta theta) of one period of Eq. 6 in the body frame at t = 0, by the
    4th-order Magnus integrator of g' = g xi, xi = -A(phi) phidot (A: analytic.geometry.connection_field): per
    step h, Omega = h (xi_1 + xi_2) / 2 + sqrt(3) h^2 [xi_1, xi_2] / 12 at the two Gauss points, g <- g exp(Omega).
    NaN where the loop meets a singular shape (Eq. 7)."""
    T = gait.period
    h = T / n
    c = 0.5 / math.sqrt(3.0)
    t = (np.arange(n)[:, None] + np.array([0.5 - c, 0.5 + c])) * h
    q, qd, _ = gait.shape(t.ravel())
    q, qd = np.asarray(q).T, np.asarray(qd).T
    A, _ = geo.connection_field(robot, q)
    xi = -np.einsum("nij,nj->ni", A, qd).reshape(n, 2, 3)
    om = 0.5 * h * (xi[:, 0] + xi[:, 1]) + (math.sqrt(3.0) / 12.0) * h * h * geo.lie_bracket(xi[:, 0], xi[:, 1])
    if not np.all(np.isfinite(om)):
        return np.full(3, math.nan)
    X = Y = TH = 0.0
    for o in om:
        dx, dy, dth = _se2_exp_translation(o)
        cs, sn = math.cos(TH), math.sin(TH)
        X, Y, TH = X + cs * dx - sn * dy, Y + sn * dx + cs * dy, TH + dth
    L = robot.length_scale
    return np.array([X / L, Y / L, TH])


@dataclass(frozen=True)
class StartResult:
    """One SLSQP run: its start, end point, no-slip Delta d / l there, success flag and objective evaluations."""

    start: tuple[float, ...]
    x: tuple[float, ...]
    delta_d_over_l: float
    feasible: bool
    evaluations: int


@dataclass(frozen=True)
class OptimalLoop:
    """The curvature-optimal loop (module docstring) and its bound.

    gait: the loop at omega = 1 (a FourierGait; ``gait.with_omega(w)`` for other frequencies); params:
    (alpha1, alpha2, beta1, beta2, psi); no_slip: its exact motion (analytic.geometry.no_slip_motion); stokes:
    its Stokes estimate; phi_max, clearance: the bound; extent, loop_clearance: the loop's own (checked on
    N_CHECK samples); reference: the shifted circle scaled to phi_max and its exact no-slip motion; starts: every
    SLSQP run."""

    gait: FourierGait
    params: tuple[float, float, float, float, float]
    no_slip: geo.NoSlipMotion
    stokes: geo.StokesEstimate
    phi_max: float
    clearance: float
    extent: float
    loop_clearance: float
    crossings: tuple[geo.SingularCrossing, ...]
    reference: tuple[float, float, float, float, float]
    reference_no_slip: geo.NoSlipMotion
    starts: tuple[StartResult, ...]

    @property
    def gain(self) -> float:
        """Delta d (optimum) / Delta d (reference) - 1."""
        return self.no_slip.delta_d_over_l / self.reference_no_slip.delta_d_over_l - 1.0

    def as_dict(self) -> dict:
        st = self.stokes

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"params": dict(zip(PARAMS, self.params)), "gait": self.gait.identity(),
                "no_slip": self.no_slip.as_dict(),
                "stokes": {"delta_x_over_l": num(st.delta_x_over_l), "delta_y_over_l": num(st.delta_y_over_l),
                           "delta_theta": num(st.delta_theta),
                           "delta_d_over_l": num(math.hypot(st.delta_x_over_l, st.delta_y_over_l))},
                "phi_max": self.phi_max, "clearance": self.clearance, "extent": self.extent,
                "loop_clearance": self.loop_clearance, "crosses_singular": bool(self.crossings),
                "reference": {"params": dict(zip(PARAMS, self.reference)),
                              "no_slip": self.reference_no_slip.as_dict()},
                "gain_over_reference": self.gain,
                "starts": [{"start": list(s.start), "x": list(s.x), "delta_d_over_l": s.delta_d_over_l,
                            "feasible": s.feasible, "evaluations": s.evaluations} for s in self.starts]}


def default_starts(phi_max: float) -> list[np.ndarray]:
    """Deterministic SLSQP starts, all on the reference's side of the singular line phi1 = phi2: the reference
    (Eq. 9, psi = pi/2), the same centre at psi = pi/4 and 3 pi/4, and a loop centred nearer the line."""
    ref = reference_loop(phi_max)
    out = [ref]
    for psi in (0.25 * PI, 0.75 * PI):
        x = ref.copy()
        x[4] = psi
        out.append(x)
    s = phi_max / DEFAULT_PHI_MAX
    out.append(np.array([-0.15 * PI * s, 0.15 * PI * s, 0.1 * PI * s, 0.1 * PI * s, 0.5 * PI]))
    return out


def _check_bound(robot: Robot, phi_max: float, clearance: float | None) -> tuple[float, float]:
    if robot.n_links != 3:
        raise ValueError(f"geometric gait design needs the three-link snake (Eq. 6), not {robot.n_links} links")
    if not (isinstance(phi_max, (int, float)) and math.isfinite(phi_max) and 0.0 < phi_max < PI):
        raise ValueError(f"phi_max must be in (0, pi) rad, got {phi_max!r}")
    ref_clear = float(np.min(np.abs(relative_det(robot, reference_loop(phi_max), N_CHECK))))
    if clearance is None:
        clearance = ref_clear
    if not (isinstance(clearance, (int, float)) and math.isfinite(clearance) and clearance > 0.0):
        raise ValueError(f"clearance must be a finite number > 0, got {clearance!r}")
    return float(phi_max), float(clearance)


def optimal_loop(robot: Robot, phi_max: float = DEFAULT_PHI_MAX, clearance: float | None = None,
                 starts=None, maxiter: int = 200) -> OptimalLoop:
    """Maximise the exact no-slip Delta d / l over first-order loops within the bound (module docstring): SLSQP
    (scipy, finite-difference gradients, ftol 1e-10) from ``starts`` (default ``default_starts``), the clearance
    imposed on N_CONSTRAINT samples. The best feasible end point is re-evaluated exactly. Deterministic: no random
    numbers. ValueError for a bad bound or when no start ends feasible."""
    phi_max, clearance = _check_bound(robot, phi_max, clearance)
    ref = reference_loop(phi_max)
    side = float(np.sign(relative_det(robot, ref, 1)[0]))
    starts = default_starts(phi_max) if starts is None else [np.asarray(s, dtype=float) for s in starts]
    cons = [{"type": "ineq", "fun": lambda x: phi_max - abs(x[0]) - x[2]},
            {"type": "ineq", "fun": lambda x: phi_max - abs(x[1]) - x[3]},
            {"type": "ineq", "fun": lambda x: side * relative_det(robot, x) - clearance}]
    bounds = [(-phi_max, phi_max)] * 2 + [(0.0, phi_max)] * 2 + [(0.0, PI)]
    runs = []
    for x0 in starts:
        count = [0]

        def objective(x, count=count) -> float:
            count[0] += 1
            m = magnus_motion(robot, loop_gait(x))
            return -math.hypot(m[0], m[1]) if np.all(np.isfinite(m)) else 1e3

        r = minimize(objective, x0, method="SLSQP", bounds=bounds, constraints=cons,
                     options={"maxiter": maxiter, "ftol": 1e-10})
        x = np.asarray(r.x, dtype=float)
        ok = (loop_extent(x) <= phi_max + 1e-7 and
              float(np.min(side * relative_det(robot, x, N_CHECK))) >= clearance * (1.0 - 1e-4))
        runs.append(StartResult(tuple(map(float, x0)), tuple(map(float, x)), float(-r.fun), bool(ok), count[0]))
    good = [s for s in runs if s.feasible]
    if not good:
        raise ValueError(f"no loop within phi_max = {phi_max:.4g} rad keeps the clearance {clearance:.4g} from the "
                         "singular set (Eq. 7): lower the clearance or raise phi_max")
    best = max(good, key=lambda s: s.delta_d_over_l)
    x = np.array(best.x)
    gait = loop_gait(x)
    rel = side * relative_det(robot, x, N_CHECK)
    return OptimalLoop(gait, tuple(best.x), geo.no_slip_motion(robot, gait), geo.stokes_estimate(robot, gait),
                       phi_max, clearance, loop_extent(x), float(np.min(rel)),
                       tuple(geo.singular_crossings(robot, gait)), tuple(map(float, ref)),
                       geo.no_slip_motion(robot, reference_gait(phi_max)), tuple(runs))


def cached_optimal_loop(robot: Robot, phi_max: float = DEFAULT_PHI_MAX, clearance: float | None = None) -> OptimalLoop:
    """``optimal_loop`` with the default starts, memoised per (robot, bound) within the process (the report and the
    command reuse one optimisation; the result is deterministic, so the memo changes no number)."""
    return _memo(robot, float(phi_max), None if clearance is None else float(clearance))


@lru_cache(maxsize=8)
def _memo(robot: Robot, phi_max: float, clearance: float | None) -> OptimalLoop:
    return optimal_loop(robot, phi_max, clearance)
