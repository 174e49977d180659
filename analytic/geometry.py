"""The geometric view of the kinematic (no-slip) three-link snake: local connection, curvature, Stokes.

With all three wheels sticking, the no-slip constraints (Eq. 3-5) fix the body velocity from the shape
velocity (Eq. 6). By the SE(2) symmetry of the constraints (Section 2: "gauge symmetry") the body-frame
velocity of the body link 0 (the middle link),

    xi = (v_x, v_y, omega) = (R(-theta) (xdot, ydot), thetadot),

depends on the shape phi = (phi1, phi2) alone: xi = -A(phi) phidot, with the *local connection*
A = W_b0^-1 W_s, W_b0 = W_b at theta = 0 (Hatton & Choset, "Geometric motion planning: the local
connection, Stokes' theorem, and the importance of coordinate choice", IJRR 30(8), 2011; Shammas, Choset
& Rizzi 2007). W is the project's constraint matrix (Eq. 4; analytic.physics / analytic.kinematics), not
a copy of it. A is singular where det W_b = 0 (Eq. 7): the line phi1 = phi2 and an eta-dependent branch.

Sign conventions (Hatton & Choset 2011). ξ = g^-1 gdot is the left-invariant body velocity, the local
connection enters with a minus sign, and the se(2) bracket of twists a, b = (x, y, theta) is the matrix
commutator, [a, b] = (a_y b_th - a_th b_y, a_th b_x - a_x b_th, 0). The *constraint curvature* is the
curvature of the connection form -A,

    D = D(-A) = d(-A) + [-A_1, -A_2] = -(dA_2/dphi1 - dA_1/dphi2) + [A_1, A_2]   (A_k: column k of A),

so that the net motion over a small loop traversed counter-clockwise in (phi1, phi2) is, in exponential
coordinates of SE(2), the integral of D over the enclosed area, to second order in the loop's size (the
Magnus expansion of gdot = g xi). The rotation is abelian: Delta theta = integral of D_theta exactly
(Stokes' theorem). The brief's form "dA + [A_1, A_2]" is this one written for the connection form -A.

Derivatives of A are 4th-order central differences of the project's W (step ``FD_STEP``), not closed
forms; tests/test_geometry.py checks them against second-order differences at another step.

Singular shapes. A loop whose swept region (the rays from its centre to the loop, Green's theorem in polar
form) meets det W_b ~ 0 has no finite Stokes integral (A ~ 1/det, D ~ 1/det^2 there): the estimate is
refused (NaN, ``crosses_singular`` True). Its crossings of the singular set are located along the loop
and classified by the range condition of Eq. 8 (W_s phidot in the range of W_b): where it holds at every
crossing (the circle gait) the no-slip motion is finite and integrated; where it fails (the ellipse) the
no-slip body velocity is unbounded and ``no_slip_motion`` raises.

Minimum-perturbation coordinates (Hatton & Choset 2011). A shape-dependent change of body
frame, g' = g h(phi), h = (b_x, b_y, b_theta) in SE(2) (the new reference point b in link 0's frame and the
new orientation b_theta relative to link 0), gives the connection A' = Ad_{h^-1} A - h^-1 dh and the
curvature D' = Ad_{h^-1} D (a gauge change). The frame is chosen on a grid over a shape-space domain by
least squares minimising the integral of |A'|^2 (translations in units of l). Because the rotation
R(b_theta) preserves lengths, |A'_trans| = |A_trans + A_theta J b - db| does not depend on b_theta and the
problem splits exactly into two linear least-squares problems: the Poisson problem of b_theta on A_theta
(Hatton's, Neumann boundary), and one for b with the zeroth-order term A_theta J b that Hatton & Choset
(2011) drop to first order (J b = (-b_y, b_x)). It is solved over the connected non-singular part of the
domain that contains the loop's centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from analytic.kinematics import KinematicSingularityError, kinematic_period_motion, lateral_velocities
from analytic.physics import terms_at
from analytic.robot import Robot

#: Step [rad] of the 4th-order central differences of A (truncation ~ step^4, rounding ~ eps / step).
FD_STEP = 1e-3
#: |det W_b| / (h + l) below which a shape counts as singular (Eq. 7).
SINGULAR_TOL = 1e-6
#: Quadrature of the Stokes integral: trapezoid points along the loop, Gauss-Legendre points along each ray.
N_LOOP, N_RAY = 256, 48
#: Relative residual of the range condition (Eq. 8) below which a singular crossing keeps xi bounded.
RANGE_TOL = 1e-6

_ROT = np.array([0.0, 0.0, 1.0])


def _require_three_links(robot: Robot) -> None:
    if robot.n_links != 3:
        raise ValueError(f"the local connection (Eq. 6) needs exactly 3 wheels, not {robot.n_links}")


def _scale(robot: Robot) -> float:
    return robot.h + robot.l


def constraint_blocks(robot: Robot, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(W_b0, W_s) at shapes phi (..., 2): the rows of Eq. 4 at x = y = theta = 0, (..., 3, 3) and (..., 3, 2).

    Built from ``analytic.kinematics.lateral_velocities`` (v = W qdot, Eq. 3-4, vectorised) with unit
    velocities, i.e. the project's W column by column; ``local_connection`` uses ``physics.terms_at``."""
    _require_three_links(robot)
    phi = np.asarray(phi, dtype=float)
    if phi.shape[-1] != 2:
        raise ValueError(f"a shape has 2 joint angles (phi1, phi2), got an array of shape {phi.shape}")
    q = np.concatenate([np.zeros(phi.shape[:-1] + (3,)), phi], axis=-1)
    cols = [lateral_velocities(q, np.broadcast_to(e, q.shape), robot) for e in np.eye(5)]
    W = np.stack(cols, axis=-1)
    return W[..., :3], W[..., 3:]


def connection_field(robot: Robot, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, det W_b) at many shapes phi (..., 2): A (..., 3, 2) with xi = -A phidot, NaN where singular.

    Rows of A: body-frame x velocity [m/rad], y velocity [m/rad], rotation rate [rad/rad] of link 0."""
    Wb, Ws = constraint_blocks(robot, phi)
    det = np.linalg.det(Wb)
    ok = np.abs(det) / _scale(robot) >= SINGULAR_TOL
    safe = np.where(ok[..., None, None], Wb, np.eye(3))
    A = np.linalg.solve(safe, Ws)
    return np.where(ok[..., None, None], A, np.nan), det


def local_connection(robot: Robot, phi) -> np.ndarray:
    """The local connection A(phi) (3, 2): xi = -A(phi) phidot, xi = (v_x, v_y, omega) of link 0 in its own
    frame (Hatton & Choset 2011), from the three lateral no-slip constraints W_b qdot_b + W_s phidot = 0
    (Eq. 5-6) at theta = 0, W from ``physics.terms_at``. Raises ValueError at (near) singular shapes,
    |det W_b| / (h + l) < SINGULAR_TOL (Eq. 7)."""
    _require_three_links(robot)
    phi = np.asarray(phi, dtype=float)
    if phi.shape != (2,) or not np.all(np.isfinite(phi)):
        raise ValueError(f"phi must be two finite joint angles (phi1, phi2), got {phi!r}")
    q = np.r_[0.0, 0.0, 0.0, phi]
    W = terms_at(robot, q, np.zeros(5))[2]
    det = float(np.linalg.det(W[:, :3]))
    if abs(det) / _scale(robot) < SINGULAR_TOL:
        raise ValueError(f"singular shape phi = ({phi[0]:.6g}, {phi[1]:.6g}): det W_b = {det:.3e} (Eq. 7); the "
                         "local connection is unbounded there")
    return np.linalg.solve(W[:, :3], W[:, 3:])


def lie_bracket(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[a, b] of se(2) twists (..., 3) = (x, y, theta): the matrix commutator (module docstring)."""
    a, b = np.asarray(a), np.asarray(b)
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     np.zeros(np.broadcast_shapes(a.shape, b.shape)[:-1])], axis=-1)


def adjoint_inverse(h: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Ad_{h^-1} xi for h = (b_x, b_y, b_theta) in SE(2) and twists xi (..., 3): (R(-b_th)(v + omega J b), omega),
    J b = (-b_y, b_x): the same motion seen from the frame h (velocity of the point b, in h's axes)."""
    h, xi = np.asarray(h, dtype=float), np.asarray(xi, dtype=float)
    vx = xi[..., 0] - xi[..., 2] * h[..., 1]
    vy = xi[..., 1] + xi[..., 2] * h[..., 0]
    c, s = np.cos(h[..., 2]), np.sin(h[..., 2])
    return np.stack([c * vx + s * vy, -s * vx + c * vy, xi[..., 2] * np.ones_like(vx)], axis=-1)


def _diff4(f, phi: np.ndarray, k: int, step: float) -> np.ndarray:
    """d f / d phi_k by the 4th-order central difference (f: (..., 2) -> array (..., ...))."""
    e = np.zeros(2)
    e[k] = step
    return (8.0 * (f(phi + e) - f(phi - e)) - (f(phi + 2 * e) - f(phi - 2 * e))) / (12.0 * step)


def curvature_of(connection, phi: np.ndarray, step: float = FD_STEP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(D, -dA, [A_1, A_2]) of any connection function ``connection``: phi (..., 2) -> A (..., 3, 2), at phi,
    with D = -(dA_2/dphi1 - dA_1/dphi2) + [A_1, A_2] (module docstring) and 4th-order differences."""
    phi = np.asarray(phi, dtype=float)
    A = connection(phi)
    d1A2 = _diff4(lambda p: connection(p)[..., :, 1], phi, 0, step)
    d2A1 = _diff4(lambda p: connection(p)[..., :, 0], phi, 1, step)
    ext = -(d1A2 - d2A1)
    br = lie_bracket(A[..., :, 0], A[..., :, 1])
    return ext + br, ext, br


@dataclass(frozen=True)
class Curvature:
    """The constraint curvature at one shape (module docstring), per unit area of (phi1, phi2) [rad^2]:
    D = exterior + bracket, each (x [m], y [m], theta [rad]); A the connection there."""

    phi: tuple[float, float]
    D: np.ndarray
    exterior: np.ndarray
    bracket: np.ndarray
    A: np.ndarray
    step: float


def curvature_field(robot: Robot, phi: np.ndarray, step: float = FD_STEP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(D, A, det W_b) at many shapes phi (..., 2): D (..., 3), NaN where a difference stencil meets a
    singular shape; A (..., 3, 2)."""
    phi = np.asarray(phi, dtype=float)
    D, _, _ = curvature_of(lambda p: connection_field(robot, p)[0], phi, step)
    A, det = connection_field(robot, phi)
    return D, A, det


def constraint_curvature(robot: Robot, phi, step: float = FD_STEP) -> Curvature:
    """D = d(-A) + [-A_1, -A_2] = -(dA_2/dphi1 - dA_1/dphi2) + [A_1, A_2] at the shape phi, in the body frame of
    link 0 (Hatton & Choset 2011's constraint curvature function of the connection of Eq. 6): the exterior
    derivative by 4th-order central differences of A (step ``step`` rad), the bracket exact. Raises
    ValueError where the stencil (phi +- 2 step) meets a singular shape (Eq. 7)."""
    phi = np.asarray(phi, dtype=float)
    if phi.shape != (2,) or not np.all(np.isfinite(phi)):
        raise ValueError(f"phi must be two finite joint angles (phi1, phi2), got {phi!r}")
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"step must be > 0, got {step!r}")
    D, ext, br = curvature_of(lambda p: connection_field(robot, p)[0], phi, step)
    if not np.all(np.isfinite(D)):
        raise ValueError(f"the curvature's stencil around phi = ({phi[0]:.6g}, {phi[1]:.6g}) meets a singular shape "
                         "(det W_b ~ 0, Eq. 7)")
    return Curvature((float(phi[0]), float(phi[1])), D, ext, br, local_connection(robot, phi), step)


# ---------------------------------------------------------------------------------------------------------
# Loops, their singular crossings, and the Stokes estimate.


def _loop(gait) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, phi (n, 2), phidot (n, 2)) at the N_LOOP trapezoid points of one period."""
    if gait.n_joints != 2:
        raise ValueError(f"the shape space of the three-link snake is (phi1, phi2): the gait drives {gait.n_joints} "
                         "joints")
    t = np.arange(N_LOOP) * (gait.period / N_LOOP)
    q, qd, _ = gait.shape(t)
    return t, np.asarray(q).T, np.asarray(qd).T


@dataclass(frozen=True)
class SingularCrossing:
    """Where a gait's loop meets det W_b = 0 (Eq. 7): time [s], shape [rad], and the range condition of Eq. 8
    (relative residual of W_s phidot against the range of W_b; ``bounded`` where it is below RANGE_TOL)."""

    t: float
    phi1: float
    phi2: float
    range_residual: float
    bounded: bool

    def as_dict(self) -> dict:
        return {"t": self.t, "phi1": self.phi1, "phi2": self.phi2, "range_residual": self.range_residual,
                "bounded": self.bounded}


def singular_crossings(robot: Robot, gait, n: int = 4096) -> list[SingularCrossing]:
    """The zeros of det W_b(phi(t)) along one period (sign changes on n samples, refined by brentq; a touch
    without a sign change within SINGULAR_TOL counts too), each classified by Eq. 8's range condition: the
    left null vector u of W_b there must be orthogonal to W_s phidot."""
    T = gait.period
    t = np.arange(n + 1) * (T / n)

    def det_at(tt):
        q = np.asarray(gait.shape(tt)[0]).T
        return np.linalg.det(constraint_blocks(robot, q)[0])

    d = det_at(t)
    roots = []
    for i in np.flatnonzero(np.sign(d[:-1]) * np.sign(d[1:]) <= 0):
        if d[i] == 0.0:
            roots.append(float(t[i]))
        elif d[i + 1] != 0.0:
            roots.append(brentq(lambda s: float(det_at(np.array([s]))[0]), t[i], t[i + 1], xtol=1e-14 * T))
    small = np.flatnonzero(np.abs(d) / _scale(robot) < SINGULAR_TOL)
    roots += [float(t[i]) for i in small if all(abs(float(t[i]) - r) > T / n for r in roots)]
    out = []
    for tc in sorted({round(r % T, 15) for r in roots}):
        q, qd, _ = gait.shape(tc)
        q, qd = np.asarray(q, float), np.asarray(qd, float)
        Wb, Ws = constraint_blocks(robot, q)
        U, _, _ = np.linalg.svd(Wb)
        rhs = Ws @ qd
        res = abs(float(U[:, -1] @ rhs)) / max(float(np.linalg.norm(rhs)), 1e-300)
        out.append(SingularCrossing(float(tc), float(q[0]), float(q[1]), res, res < RANGE_TOL))
    return out


@dataclass(frozen=True)
class StokesEstimate:
    """The curvature integrated over the area the gait's loop encloses (signed: counter-clockwise positive,
    Eq. 9 loops with beta1, beta2 > 0 run clockwise), in ``frame``: the estimate of the net motion per period
    (exponential coordinates; translations over l). NaN with ``crosses_singular`` where the loop or its
    interior meets the singular set (module docstring)."""

    delta_x_over_l: float
    delta_y_over_l: float
    delta_theta: float
    crosses_singular: bool
    crossings: tuple[SingularCrossing, ...]
    signed_area: float
    frame: str = "body"
    note: str = ""

    def as_dict(self) -> dict:
        def num(v):
            return None if not math.isfinite(v) else float(v)

        return {"delta_x_over_l": num(self.delta_x_over_l), "delta_y_over_l": num(self.delta_y_over_l),
                "delta_theta": num(self.delta_theta), "crosses_singular": self.crosses_singular,
                "crossings": [c.as_dict() for c in self.crossings], "signed_area": self.signed_area,
                "frame": self.frame, "note": self.note}


def _sweep(gait) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature nodes (N_LOOP, N_RAY, 2) and weights of the polar Green form: the map (t, rho) ->
    c + rho (phi(t) - c) pulls the area form back to rho (phi - c) x phidot dt drho, so that summing D there
    integrates D over the plane weighted by the loop's winding number (c: the Fourier offsets)."""
    _, phi, phid = _loop(gait)
    c = np.asarray(gait.fourier()[0], dtype=float)
    x, w = np.polynomial.legendre.leggauss(N_RAY)
    rho, wr = 0.5 * (x + 1.0), 0.5 * w
    rel = phi - c
    cross = rel[:, 0] * phid[:, 1] - rel[:, 1] * phid[:, 0]
    nodes = c + rho[None, :, None] * rel[:, None, :]
    weights = (gait.period / N_LOOP) * cross[:, None] * (rho * wr)[None, :]
    return nodes, weights


def stokes_estimate(robot: Robot, gait, frame: MinimumPerturbationFrame | None = None) -> StokesEstimate:
    """Integral of the constraint curvature D over the region the gait's loop (Eq. 9, or any two-joint Fourier
    gait) encloses, signed by the winding number, by Green's theorem in polar form about the loop's centre:
    trapezoid rule along the loop (spectral for a periodic integrand), Gauss-Legendre along each ray.

    ``frame`` None: the body frame of link 0; a MinimumPerturbationFrame: its curvature D' = Ad_{h^-1} D.
    The rotation is exact by Stokes' theorem (Delta theta of Eq. 6); the translation is the second-order
    (Magnus) estimate of Hatton & Choset (2011). A loop that meets the singular set (Eq. 7) on its sweep gets
    NaN and ``crosses_singular`` True (module docstring)."""
    _require_three_links(robot)
    crossings = tuple(singular_crossings(robot, gait))
    nodes, weights = _sweep(gait)
    area = float(weights.sum())
    det = np.linalg.det(constraint_blocks(robot, nodes)[0])
    rel = det / _scale(robot)
    name = "body" if frame is None else "minimum-perturbation"
    if crossings or np.min(np.abs(rel)) < SINGULAR_TOL or np.any(np.sign(rel) != np.sign(rel.flat[0])):
        note = ("the loop crosses the singular set (Eq. 7)" if crossings else
                "the loop encloses singular shapes (Eq. 7)") + ": the area integral of D diverges; refused"
        return StokesEstimate(math.nan, math.nan, math.nan, True, crossings, area, name, note)
    D, _, _ = curvature_field(robot, nodes)
    if frame is not None:
        D = adjoint_inverse(frame.h_at(nodes), D)
    if not np.all(np.isfinite(D)):
        return StokesEstimate(math.nan, math.nan, math.nan, True, crossings, area, name,
                              "a difference stencil met a singular shape (Eq. 7); refused")
    total = np.einsum("ij,ijk->k", weights, D)
    l = robot.length_scale  # noqa: E741
    return StokesEstimate(float(total[0] / l), float(total[1] / l), float(total[2]), False, crossings, area, name)


# ---------------------------------------------------------------------------------------------------------
# The exact no-slip motion.


def _se2(v: np.ndarray) -> np.ndarray:
    x, y, th = v
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def _se2_vec(m: np.ndarray) -> np.ndarray:
    return np.array([m[0, 2], m[1, 2], math.atan2(m[1, 0], m[0, 0])])


def se2_log(g: np.ndarray) -> np.ndarray:
    """Exponential coordinates (x, y, theta) of the SE(2) element g = (x, y, theta) (|theta| < pi)."""
    x, y, th = (float(v) for v in g)
    if abs(th) < 1e-12:
        return np.array([x, y, th])
    a = th / 2.0 / math.tan(th / 2.0)
    b = th / 2.0
    return np.array([a * x + b * y, -b * x + a * y, th])


@dataclass(frozen=True)
class NoSlipMotion:
    """Net motion of one period of Eq. 6 (all wheels sticking), in ``frame`` at the period's start: Delta x / l,
    Delta y / l, Delta theta [rad], Delta d / l = |(Delta x, Delta y)| / l; ``log``: the same motion in
    exponential coordinates (x / l, y / l, theta), the quantity the Stokes estimate approximates."""

    delta_x_over_l: float
    delta_y_over_l: float
    delta_theta: float
    delta_d_over_l: float
    log: tuple[float, float, float]
    frame: str = "body"

    def as_dict(self) -> dict:
        return {"delta_x_over_l": self.delta_x_over_l, "delta_y_over_l": self.delta_y_over_l,
                "delta_theta": self.delta_theta, "delta_d_over_l": self.delta_d_over_l, "frame": self.frame}


def no_slip_motion(robot: Robot, gait, frame: MinimumPerturbationFrame | None = None) -> NoSlipMotion:
    """Integrate Eq. 6 over one period exactly (``analytic.kinematics.kinematic_period_motion``: solve_ivp
    DOP853, rtol 1e-11) from q_b = 0: the net motion in the body frame at the period's start. With ``frame``
    the motion of that frame, h(phi(0))^-1 g h(phi(0)). Raises KinematicSingularityError where the loop crosses
    the singular set breaking Eq. 8's range condition (the body velocity is unbounded: the ellipse)."""
    _require_three_links(robot)
    bad = [c for c in singular_crossings(robot, gait) if not c.bounded]
    if bad:
        c = bad[0]
        raise KinematicSingularityError(
            f"the gait crosses the singular set at t = {c.t:.6g} s, phi = ({c.phi1:.6g}, {c.phi2:.6g}) breaking the "
            f"range condition of Eq. 8 (residual {c.range_residual:.3g}): the no-slip body velocity is unbounded")
    g = kinematic_period_motion(robot, gait)
    name = "body"
    if frame is not None:
        h = _se2(frame.h_at(np.asarray(gait.shape(0.0)[0], float)))
        g = _se2_vec(np.linalg.inv(h) @ _se2(g) @ h)
        name = "minimum-perturbation"
    l = robot.length_scale  # noqa: E741
    lg = se2_log(g)
    return NoSlipMotion(float(g[0] / l), float(g[1] / l), float(g[2]), float(math.hypot(g[0], g[1]) / l),
                        (float(lg[0] / l), float(lg[1] / l), float(lg[2])), name)


# ---------------------------------------------------------------------------------------------------------
# Minimum-perturbation coordinates.


@dataclass(frozen=True, eq=False)
class MinimumPerturbationFrame:
    """A body frame h(phi) = (b_x [m], b_y [m], b_theta [rad]) relative to link 0's, on a grid over the shape
    domain phi1 x phi2 (module docstring), with the connection A' and curvature D' there.

    beta: (3, n2, n1), row-major in phi2 then phi1 (the grid of ``np.meshgrid(phi1, phi2)``); mask: the nodes
    solved (non-singular, connected to the centre). A_body, A_new (n2, n1, 3, 2) and D_body, D_new (n2, n1, 3):
    the connection and curvature in the two frames (NaN off the mask). cost_body, cost_new: the integrals of
    |A|^2 over the domain (translations over l) before and after."""

    phi1: np.ndarray
    phi2: np.ndarray
    beta: np.ndarray
    mask: np.ndarray
    A_body: np.ndarray
    A_new: np.ndarray
    D_body: np.ndarray
    D_new: np.ndarray
    cost_body: float
    cost_new: float
    length: float
    _interp: list = field(default_factory=list, repr=False, compare=False)

    def h_at(self, phi: np.ndarray) -> np.ndarray:
        """h = (b_x, b_y, b_theta) at shapes phi (..., 2), by cubic interpolation on the grid; NaN outside the
        domain and where the nearest node is off the mask (the spline is built on the mask's values extended
        to the other nodes by their nearest solved node)."""
        from scipy.interpolate import RegularGridInterpolator
        from scipy.ndimage import distance_transform_edt

        if not self._interp:
            idx = distance_transform_edt(~self.mask, return_distances=False, return_indices=True)
            filled = self.beta[:, idx[0], idx[1]]
            self._interp.extend(RegularGridInterpolator((self.phi2, self.phi1), filled[k], method="cubic",
                                                        bounds_error=False, fill_value=np.nan) for k in range(3))
            self._interp.append(RegularGridInterpolator((self.phi2, self.phi1), self.mask.astype(float),
                                                        method="nearest", bounds_error=False, fill_value=0.0))
        phi = np.asarray(phi, dtype=float)
        pts = phi[..., ::-1].reshape(-1, 2)  # (phi2, phi1): the grid's order
        ok = self._interp[3](pts) > 0.5
        out = np.stack([np.where(ok, f(pts), np.nan) for f in self._interp[:3]], axis=-1)
        return out.reshape(phi.shape[:-1] + (3,))


def _edges(mask: np.ndarray):
    """(p, q, axis) of the grid edges between two solved nodes (flat indices), axis 0: along phi1."""
    n2, n1 = mask.shape
    idx = np.arange(n1 * n2).reshape(n2, n1)
    out = []
    for axis, (a, b) in enumerate(((idx[:, :-1], idx[:, 1:]), (idx[:-1, :], idx[1:, :]))):
        ok = mask.ravel()[a.ravel()] & mask.ravel()[b.ravel()]
        out.append((a.ravel()[ok], b.ravel()[ok], axis))
    return out


def minimum_perturbation_frame(robot: Robot, center, half_width: float, n: int = 41) -> MinimumPerturbationFrame:
    """Hatton & Choset's (2011) minimum-perturbation coordinates on the square ``center`` +- ``half_width`` [rad]
    with n x n nodes: the frame change h(phi) minimising sum over grid edges of |A'|^2 (module docstring),
    A at the edges' midpoints, db by differences along the edge, b at the edge by the mean of its nodes.
    Nodes with |det W_b| / (h + l) < 1e-2 or not connected to the centre are left out (NaN)."""
    import scipy.sparse as sp
    from scipy.ndimage import label
    from scipy.sparse.linalg import spsolve

    _require_three_links(robot)
    c = np.asarray(center, dtype=float)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ValueError(f"center must be a shape (phi1, phi2), got {center!r}")
    if not (math.isfinite(half_width) and half_width > 0):
        raise ValueError(f"half_width must be > 0, got {half_width!r}")
    if n < 5:
        raise ValueError(f"n must be >= 5, got {n!r}")
    l = robot.length_scale  # noqa: E741
    p1 = c[0] + np.linspace(-half_width, half_width, n)
    p2 = c[1] + np.linspace(-half_width, half_width, n)
    step = p1[1] - p1[0]
    P = np.stack(np.meshgrid(p1, p2), axis=-1)
    A_nodes, det = connection_field(robot, P)
    rel = det / _scale(robot)
    lab, _ = label(np.abs(rel) >= 1e-2)
    ic = np.unravel_index(np.argmin(np.hypot(P[..., 0] - c[0], P[..., 1] - c[1])), rel.shape)
    if lab[ic] == 0:
        raise ValueError(f"the domain's centre ({c[0]:.4g}, {c[1]:.4g}) is (near) a singular shape (Eq. 7)")
    mask = lab == lab[ic]
    m = n * n
    eqs_t, rhs_t, eqs_b = [], [], []
    for a, b, axis in _edges(mask):
        mid = 0.5 * (P.reshape(-1, 2)[a] + P.reshape(-1, 2)[b])
        Am = connection_field(robot, mid)[0][:, :, axis]  # (E, 3): the column of the edge's direction
        eqs_t.append((a, b))
        rhs_t.append(Am[:, 2])
        eqs_b.append((a, b, Am))
    # theta: (beta_q - beta_p) / step = A_theta at the edge; plus the mean of beta_theta = 0 (its free constant).
    a = np.concatenate([e[0] for e in eqs_t])
    b = np.concatenate([e[1] for e in eqs_t])
    E = len(a)
    r = np.arange(E)
    G = sp.csr_matrix((np.r_[np.full(E, -1.0 / step), np.full(E, 1.0 / step)], (np.r_[r, r], np.r_[a, b])),
                      shape=(E, m))
    ones = sp.csr_matrix(mask.ravel().astype(float)[None, :])
    N_t = (G.T @ G + ones.T @ ones + sp.diags((~mask.ravel()).astype(float))).tocsc()
    beta_t = spsolve(N_t, G.T @ np.concatenate(rhs_t))
    # b (in units of l): residual a_v + a_th J (b_p + b_q) / 2 - (b_q - b_p) / step, J b = (-b_y, b_x).
    ri, ci, vals, rhs = [], [], [], []
    row = 0
    for a_, b_, Am in eqs_b:
        k = len(a_)
        th = Am[:, 2]
        rr = row + 2 * np.arange(k)
        # x row: a_x - a_th (b_y,p + b_y,q)/2 - (b_x,q - b_x,p)/step = 0 -> unknowns ordered (b_x nodes, b_y nodes)
        ri += [rr, rr, rr, rr]
        ci += [a_, b_, m + a_, m + b_]
        vals += [np.full(k, 1.0 / step), np.full(k, -1.0 / step), -0.5 * th, -0.5 * th]
        rhs.append(np.stack([-Am[:, 0] / l, -Am[:, 1] / l], axis=1).ravel())
        # y row: a_y + a_th (b_x,p + b_x,q)/2 - (b_y,q - b_y,p)/step = 0
        ri += [rr + 1] * 4
        ci += [a_, b_, m + a_, m + b_]
        vals += [0.5 * th, 0.5 * th, np.full(k, 1.0 / step), np.full(k, -1.0 / step)]
        row += 2 * k
    Gb = sp.csr_matrix((np.concatenate(vals), (np.concatenate(ri), np.concatenate(ci))), shape=(row, 2 * m))
    pad = sp.diags(np.r_[(~mask.ravel()).astype(float), (~mask.ravel()).astype(float)])
    N_b = (Gb.T @ Gb + pad).tocsc()
    sol_b = spsolve(N_b, Gb.T @ np.concatenate(rhs))
    beta = np.stack([sol_b[:m] * l, sol_b[m:] * l, beta_t]).reshape(3, n, n)
    beta = np.where(mask[None], beta, np.nan)
    # The connection and curvature in the new frame at the nodes: A' = Ad_{h^-1} A - h^-1 dh, D' = Ad_{h^-1} D.
    hn = np.moveaxis(beta, 0, -1)
    dh = np.stack([np.stack(np.gradient(beta[k], step, axis=(1, 0)), axis=-1) for k in range(3)], axis=-2)
    A_new = np.empty_like(A_nodes)
    for k in range(2):
        ad = adjoint_inverse(hn, A_nodes[..., :, k])
        cth, sth = np.cos(hn[..., 2]), np.sin(hn[..., 2])
        dbx, dby = dh[..., 0, k], dh[..., 1, k]
        A_new[..., 0, k] = ad[..., 0] - (cth * dbx + sth * dby)
        A_new[..., 1, k] = ad[..., 1] - (-sth * dbx + cth * dby)
        A_new[..., 2, k] = ad[..., 2] - dh[..., 2, k]
    D_body, _, _ = curvature_field(robot, P)
    D_new = adjoint_inverse(hn, D_body)
    wt = np.array([1.0 / l, 1.0 / l, 1.0])[:, None]
    in_mask = mask[..., None, None]

    def cost(Ax):
        v = np.where(in_mask, Ax * wt, 0.0)
        return float(np.nansum(v**2) * step**2)

    A_body = np.where(in_mask, A_nodes, np.nan)
    A_new = np.where(in_mask, A_new, np.nan)
    return MinimumPerturbationFrame(p1, p2, beta, mask, A_body, A_new, np.where(mask[..., None], D_body, np.nan),
                                    np.where(mask[..., None], D_new, np.nan), cost(A_body), cost(A_new), l)


def gait_frame(robot: Robot, gait, margin: float = 0.6, n: int = 41) -> MinimumPerturbationFrame:
    """The minimum-perturbation frame on a square around the gait's loop, centred on its Fourier offsets: half-width
    (1 + margin) x the loop's largest excursion, shrunk (to no less than 1.05 x it) while the square holds shapes
    closer to the singular set than half the loop's own closest approach (|det W_b|): A ~ 1/det would otherwise
    dominate the least squares and pull the frame's reference point far away."""
    _, phi, _ = _loop(gait)
    c = np.asarray(gait.fourier()[0], dtype=float)
    r = float(np.max(np.abs(phi - c)))
    nodes, _ = _sweep(gait)
    floor = 0.5 * float(np.min(np.abs(np.linalg.det(constraint_blocks(robot, nodes)[0]))))
    hw = (1.0 + margin) * r
    while hw > 1.05 * r:
        s = c + np.stack(np.meshgrid(*(np.linspace(-hw, hw, n),) * 2), axis=-1)
        if float(np.min(np.abs(np.linalg.det(constraint_blocks(robot, s)[0])))) >= floor:
            break
        hw = max(0.9 * hw, 1.05 * r)
    return minimum_perturbation_frame(robot, c, hw, n)


@dataclass(frozen=True)
class GeometryReport:
    """Stokes estimate and exact no-slip motion of a gait, in the body frame and (``min_frame``) in the
    minimum-perturbation frame where both exist."""

    stokes: StokesEstimate
    no_slip: NoSlipMotion | None
    no_slip_error: str
    stokes_min: StokesEstimate | None = None
    no_slip_min: NoSlipMotion | None = None

    @property
    def crosses_singular(self) -> bool:
        return self.stokes.crosses_singular


def analyse_gait(robot: Robot, gait, min_frame: bool = True,
                 frame: MinimumPerturbationFrame | None = None) -> GeometryReport:
    """Everything ``snake geometry`` prints for one gait: the body frame, and the minimum-perturbation frame
    (``frame``, or ``gait_frame(robot, gait)`` when None) when the loop avoids the singular set and ``min_frame``."""
    st = stokes_estimate(robot, gait)
    try:
        ns, err = no_slip_motion(robot, gait), ""
    except (KinematicSingularityError, RuntimeError) as exc:
        ns, err = None, str(exc)
    st_m = ns_m = None
    if min_frame and not st.crosses_singular:
        fr = frame if frame is not None else gait_frame(robot, gait)
        st_m = stokes_estimate(robot, gait, fr)
        ns_m = no_slip_motion(robot, gait, fr) if ns is not None else None
    return GeometryReport(st, ns, err, st_m, ns_m)
