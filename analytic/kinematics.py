"""Kinematics of the snake (Section 2, Eq. 1-8), for the paper's three links and for chains of N.

q = (x, y, theta, phi_1 .. phi_{N-1}): r0 = (x, y) is the body link's centre, theta its heading; for
N = 3 link 1 heads at theta - phi1, link 2 at theta + phi2 (Eq. 1) and wheel i sits at its link's
centre r_i. Chains: analytic.robot (link numbering, ``link_geometry``). Eq. 6-8 (det W_b, the singular
curves, the crossing condition) are the paper's three-link forms.
"""

from __future__ import annotations

import math

import numpy as np

from analytic.gaits import Gait
from analytic.physics import terms_at
from analytic.robot import ChainParams, Robot, RobotParams, link_geometry


class KinematicSingularityError(ArithmeticError):
    """The no-slip kinematics (Eq. 6) is singular here: det W_b ~ 0 and the body velocity blows up."""


def link_headings(q: np.ndarray, robot: Robot | None = None) -> np.ndarray:
    """psi_i, the heading of link i: theta + sum_j H[i, j] phi_j (for N = 3: theta, theta - phi1,
    theta + phi2, Eq. 1); q (..., N + 2) -> (..., N). ``robot`` None means the paper's three links."""
    q = np.asarray(q)
    H = _headings_matrix(robot, q.shape[-1] - 2)
    return q[..., 2:3] + q[..., 3:] @ H.T


def _headings_matrix(robot: Robot | None, n_links: int) -> np.ndarray:
    if robot is None:
        robot = RobotParams() if n_links == 3 else ChainParams.uniform(n_links)
    return link_geometry(robot)[2]


def _unit(psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.cos(psi), np.sin(psi)


def wheel_positions(q: np.ndarray, robot: Robot) -> np.ndarray:
    """Wheel contact points w_i = r_0 + sum_k Pw[i, k] e(psi_k) (Eq. 1 for N = 3) as an (N, 2) array."""
    q = np.asarray(q, dtype=float)
    _, Pw, _ = link_geometry(robot)
    c, s = _unit(link_headings(q, robot))
    return q[:2] + np.stack([Pw @ c, Pw @ s], axis=-1)


def link_centres(q: np.ndarray, robot: Robot) -> np.ndarray:
    """Link centres r_i = r_0 + sum_k P[i, k] e(psi_k) as an (N, 2) array (they differ from the wheels
    only where an axle is offset)."""
    q = np.asarray(q, dtype=float)
    P, _, _ = link_geometry(robot)
    c, s = _unit(link_headings(q, robot))
    return q[:2] + np.stack([P @ c, P @ s], axis=-1)


def lateral_directions(q: np.ndarray, robot: Robot | None = None) -> np.ndarray:
    """u_i of Eq. 2 (unit vectors normal to each link in the plane): q (..., N + 2) -> (..., N, 2)."""
    psi = link_headings(q, robot)
    return np.stack([-np.sin(psi), np.cos(psi)], axis=-1)


def lateral_velocities(q: np.ndarray, qd: np.ndarray, robot: Robot) -> np.ndarray:
    """v = W(q) qdot (Eq. 3-4) for many samples at once: q, qd (..., N + 2) -> (..., N).

    v_i = u_i . rdot_0 + sum_k Pw[i, k] cos(psi_k - psi_i) psidot_k: the wheel's velocity across its link.
    """
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    _, Pw, H = link_geometry(robot)
    psi = q[..., 2:3] + q[..., 3:] @ H.T
    psid = qd[..., 2:3] + qd[..., 3:] @ H.T
    c, s = np.cos(psi), np.sin(psi)
    v = -s * qd[..., 0:1] + c * qd[..., 1:2]
    cross = c[..., :, None] * c[..., None, :] + s[..., :, None] * s[..., None, :]  # cos(psi_k - psi_i)
    return v + np.einsum("...ik,ik,...k->...i", cross, Pw, psid)


def constraint_matrix(q: np.ndarray, robot: Robot) -> np.ndarray:
    """W(q) of Eq. 4 (N x (N + 2)): row i gives the lateral slip velocity v_i = w_i . qdot (Eq. 3)."""
    q = np.asarray(q, dtype=float)
    n = len(q)
    # column j = W e_j: the n unit velocities at once (one call, not n: the paper's Fig. 3 builds W 4000 times)
    return lateral_velocities(np.broadcast_to(q, (n, n)), np.eye(n), robot).T


def body_constraint_singular_values(q: np.ndarray, robot: Robot, wheels=None) -> np.ndarray:
    """Singular values of W_S,b, the rows of the sticking wheels ``wheels`` (default all) on the body
    velocity (x, y, theta), in m/s units scaled by the length (h + l): a kinematic singularity of that
    stick set is where the smallest one vanishes, i.e. the rows lose rank (Eq. 7 for N = 3, all stick)."""
    W = constraint_matrix(q, robot)
    rows = list(range(len(W))) if wheels is None else list(wheels)
    Wb = W[rows, :3] * np.array([1.0, 1.0, 1.0 / (robot.h + robot.l)])
    return np.linalg.svd(Wb, compute_uv=False)


def det_wb(phi1: float | np.ndarray, phi2: float | np.ndarray, robot: RobotParams) -> float | np.ndarray:
    """det W_b of Eq. 4's body block: h sin(phi1 - phi2) + l (sin phi1 - sin phi2); zero at singular shapes.

    Eq. 7 prints the negative of this (a sign slip; with W as printed in Eq. 4 the determinant is
    this one). The singular set and Eq. 17, det A = det(W_b)^2, are unaffected.
    """
    return robot.h * np.sin(phi1 - phi2) + robot.l * (np.sin(phi1) - np.sin(phi2))


def singular_curves(eta: float, n: int = 721) -> list[tuple[np.ndarray, np.ndarray]]:
    """Curves of singular shapes (det W_b = 0, Eq. 7) in the (phi1, phi2) square [-pi, pi]^2 (Fig. 2a).

    Eq. 7 factors as 2 sin(d/2) [eta cos(d/2) + cos(s/2)] with d = phi2 - phi1, s = phi1 + phi2:
    the symmetric line phi1 = phi2 (d = 0) and the non-symmetric branch cos(s/2) = -eta cos(d/2).
    Returns a list of (phi1, phi2) polylines, the symmetric line first; the other branch is cut
    where it wraps around the square so each piece is continuous.
    """
    if not (math.isfinite(eta) and eta > 0):
        raise ValueError(f"eta must be finite and > 0, got {eta!r}")
    line = np.linspace(-math.pi, math.pi, n)
    curves = [(line, line.copy())]
    d = np.linspace(-2 * math.pi, 2 * math.pi, 4 * n)
    arg = -eta * np.cos(d / 2)
    ok = np.abs(arg) <= 1.0
    for sign in (1.0, -1.0):
        s = 2 * sign * np.arccos(np.clip(arg, -1.0, 1.0))
        p1 = np.angle(np.exp(1j * (s - d) / 2))
        p2 = np.angle(np.exp(1j * (s + d) / 2))
        # Split at invalid samples and at wrap-arounds of the square.
        jump = np.r_[True, (np.abs(np.diff(p1)) > 1.0) | (np.abs(np.diff(p2)) > 1.0) | ~ok[1:] | ~ok[:-1]]
        idx = np.flatnonzero(jump)
        for a, b in zip(idx, np.r_[idx[1:], len(d)]):
            seg = np.arange(a, b)
            seg = seg[ok[seg]]
            if len(seg) >= 2:
                curves.append((p1[seg], p2[seg]))
    return curves


def crossing_condition(phi1: float, phi2: float, phi1dot: float, phi2dot: float) -> float:
    """phi1dot sin phi2 + phi2dot sin phi1 (Eq. 8): zero where a singular crossing keeps qdot_b bounded."""
    return phi1dot * math.sin(phi2) + phi2dot * math.sin(phi1)


def kinematic_body_velocity(q: np.ndarray, qdot_s: np.ndarray, robot: Robot,
                            rel_det_tol: float = 1e-10) -> np.ndarray:
    """qdot_b = -W_b^{-1} W_s qdot_s (Eq. 6), the body velocity that keeps all three wheels from slipping.

    Raises KinematicSingularityError when |det W_b| / (h + l) < rel_det_tol: there the no-slip
    body velocity is unbounded (unless Eq. 8 holds, when it is only indeterminate). Three links only:
    with N != 3 wheels no-slip motion is over- or under-determined (``initial_body_velocity``).
    """
    if robot.n_links != 3:
        raise ValueError(f"the no-slip kinematics (Eq. 6) needs exactly 3 wheels, not {robot.n_links}")
    W = constraint_matrix(q, robot)
    det = float(np.linalg.det(W[:, :3])) if not isinstance(robot, RobotParams) else det_wb(q[3], q[4], robot)
    if abs(det) / (robot.h + robot.l) < rel_det_tol:
        raise KinematicSingularityError(
            f"det W_b = {det:.3e} at phi1 = {q[3]:.6f}, phi2 = {q[4]:.6f}: kinematic singularity (Eq. 7)")
    return -np.linalg.solve(W[:, :3], W[:, 3:] @ qdot_s)


def initial_body_velocity(q: np.ndarray, qdot_s: np.ndarray, robot: Robot) -> np.ndarray:
    """The start velocity of the paper's initial condition, generalised to N wheels.

    N = 3: the no-slip body velocity (Eq. 6). N > 3: the least-squares one, min sum_i v_i^2 (no velocity
    keeps every wheel from slipping). N = 2: of the body velocities that keep both wheels from slipping,
    the one with the least body kinetic energy (the constraints leave one direction free).
    """
    q, qdot_s = np.asarray(q, dtype=float), np.asarray(qdot_s, dtype=float)
    if robot.n_links == 3:
        return kinematic_body_velocity(q, qdot_s, robot)
    W = constraint_matrix(q, robot)
    Wb, rhs = W[:, :3], -W[:, 3:] @ qdot_s
    if robot.n_links > 3:
        return np.linalg.lstsq(Wb, rhs, rcond=None)[0]
    Mbb = terms_at(robot, q, np.zeros(len(q)))[0][:3, :3]
    MinvWt = np.linalg.solve(Mbb, Wb.T)
    return MinvWt @ np.linalg.solve(Wb @ MinvWt, rhs)


def kinematic_period_motion(robot: Robot, gait: Gait, rtol: float = 1e-11,
                            atol: float = 1e-13) -> np.ndarray:
    """q_b(T) from q_b(0) = 0 under the no-slip kinematics (Eq. 6): the time-invariant net motion."""

    def rhs(t: float, qb: np.ndarray) -> np.ndarray:
        qs, qds, _ = gait.shape(t)
        return kinematic_body_velocity(np.r_[qb, qs], qds, robot)

    from scipy.integrate import solve_ivp  # here: scipy.integrate costs every import of the package ~0.6 s

    sol = solve_ivp(rhs, (0.0, gait.period), np.zeros(3), method="DOP853", rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"kinematic integration failed: {sol.message}")
    return sol.y[:, -1]


def no_slip_force_ratio(robot: Robot, gait: Gait, n: int = 2048, options=None) -> tuple[float, float, int]:
    """(r, t*, i*): the largest max_t |lambda_i(t)| / (mu_i N_i) along the exact no-slip motion, its time
    and wheel - three wheels all sticking, on the constraint manifold (physics.evaluate_mode: at a singular
    crossing that satisfies Eq. 8, the forces' finite limit).

    The no-slip orbit is Coulomb-consistent iff r <= 1. Its forces scale exactly as omega^2 (Appendix A:
    Eq. 6 and 16 are homogeneous in the shape rate), so it exists up to omega* = omega / sqrt(r): the
    slip onset of a gait whose slip starts from the no-slip orbit. Sampled at n points, refined by
    bounded Brent maximisation around the best one. Raises where the forces are unbounded (a crossing
    that breaks Eq. 8: the ellipse) or for N != 3 wheels.
    """
    from scipy.optimize import minimize_scalar

    from analytic import physics
    from analytic.options import HybridOptions

    if robot.n_links != 3:
        raise ValueError(f"the no-slip motion (Eq. 6) needs exactly 3 wheels, not {robot.n_links}")
    geo, gp = physics.pack_chain(robot), physics.pack_gait(gait)
    opt = (options or HybridOptions()).as_array()
    work, out = physics.make_work(geo), physics.output_buffer(geo)
    mode = np.zeros(3, np.int64)
    bounds = robot.friction_bounds
    y = np.zeros(6)

    def ratios(t: float) -> np.ndarray:
        if not physics.evaluate_mode(geo, gp, opt, float(t), y, mode, out, work):
            raise KinematicSingularityError(f"no-slip forces are unbounded at t = {t:.12g} (a crossing breaking Eq. 8)")
        return np.abs(out[1, :3]) / bounds

    T = gait.period
    ts = np.arange(n) * (T / n)
    r = np.array([ratios(t) for t in ts])
    k, i = np.unravel_index(np.argmax(r), r.shape)
    if not np.isfinite(r[k, i]) or r[k, i] > 1e6:
        raise KinematicSingularityError(f"no-slip forces are unbounded near t = {ts[k]:.6g} (Eq. 8 fails)")
    res = minimize_scalar(lambda t: -ratios(t)[i], bounds=(ts[k] - T / n, ts[k] + T / n), method="bounded",
                          options={"xatol": 1e-12 * T})
    best = max(float(-res.fun), float(r[k, i]))
    return best, float(res.x if -res.fun >= r[k, i] else ts[k]), int(i)
