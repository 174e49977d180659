"""Kinematics of the three-link snake (Section 2, Eq. 1-8).

q = (x, y, theta, phi1, phi2): r0 = (x, y) is the middle link's centre, theta its heading; link 1
heads at theta - phi1, link 2 at theta + phi2 (Eq. 1). Wheel i sits at its link's centre r_i.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from analytic.gaits import Gait
from analytic.robot import RobotParams


class KinematicSingularityError(ArithmeticError):
    """The no-slip kinematics (Eq. 6) is singular here: det W_b ~ 0 and the body velocity blows up."""


def link_headings(q: np.ndarray) -> np.ndarray:
    """psi_i, the heading of link i: (theta, theta - phi1, theta + phi2); q (..., 5) -> (..., 3)."""
    q = np.asarray(q)
    th, p1, p2 = q[..., 2], q[..., 3], q[..., 4]
    return np.stack([th, th - p1, th + p2], axis=-1)


def wheel_positions(q: np.ndarray, robot: RobotParams) -> np.ndarray:
    """r_0, r_1, r_2 of Eq. 1 as a (3, 2) array."""
    x, y, th, p1, p2 = q[:5]
    h, l = robot.h, robot.l  # noqa: E741
    e0 = np.array([math.cos(th), math.sin(th)])
    e1 = np.array([math.cos(th - p1), math.sin(th - p1)])
    e2 = np.array([math.cos(th + p2), math.sin(th + p2)])
    r0 = np.array([x, y])
    return np.array([r0, r0 + h * e0 + l * e1, r0 - h * e0 - l * e2])


def lateral_directions(q: np.ndarray) -> np.ndarray:
    """u_0, u_1, u_2 of Eq. 2 (unit vectors normal to each link in the plane): q (..., 5) -> (..., 3, 2)."""
    psi = link_headings(q)
    return np.stack([-np.sin(psi), np.cos(psi)], axis=-1)


def lateral_velocities(q: np.ndarray, qd: np.ndarray, robot: RobotParams) -> np.ndarray:
    """v = W(q) qdot (Eq. 3-4) for many samples at once: q, qd (..., 5) -> (..., 3)."""
    q, qd = np.asarray(q), np.asarray(qd)
    th, p1, p2 = q[..., 2], q[..., 3], q[..., 4]
    xd, yd, thd, p1d, p2d = (qd[..., k] for k in range(5))
    h, l = robot.h, robot.l  # noqa: E741
    v0 = -np.sin(th) * xd + np.cos(th) * yd
    v1 = np.sin(p1 - th) * xd + np.cos(p1 - th) * yd + (h * np.cos(p1) + l) * thd - l * p1d
    v2 = -np.sin(p2 + th) * xd + np.cos(p2 + th) * yd - (h * np.cos(p2) + l) * thd - l * p2d
    return np.stack([v0, v1, v2], axis=-1)


def constraint_matrix(q: np.ndarray, robot: RobotParams) -> np.ndarray:
    """W(q) of Eq. 4 (3 x 5): row i gives the lateral slip velocity v_i = w_i . qdot (Eq. 3)."""
    _, _, th, p1, p2 = q[:5]
    h, l = robot.h, robot.l  # noqa: E741
    return np.array([
        [-math.sin(th), math.cos(th), 0.0, 0.0, 0.0],
        [math.sin(p1 - th), math.cos(p1 - th), h * math.cos(p1) + l, -l, 0.0],
        [-math.sin(p2 + th), math.cos(p2 + th), -h * math.cos(p2) - l, 0.0, -l],
    ])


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


def kinematic_body_velocity(q: np.ndarray, qdot_s: np.ndarray, robot: RobotParams,
                            rel_det_tol: float = 1e-10) -> np.ndarray:
    """qdot_b = -W_b^{-1} W_s qdot_s (Eq. 6), the body velocity that keeps all wheels from slipping.

    Raises KinematicSingularityError when |det W_b| / (h + l) < rel_det_tol: there the no-slip
    body velocity is unbounded (unless Eq. 8 holds, when it is only indeterminate).
    """
    W = constraint_matrix(q, robot)
    det = det_wb(q[3], q[4], robot)
    if abs(det) / (robot.h + robot.l) < rel_det_tol:
        raise KinematicSingularityError(
            f"det W_b = {det:.3e} at phi1 = {q[3]:.6f}, phi2 = {q[4]:.6f}: kinematic singularity (Eq. 7)")
    return -np.linalg.solve(W[:, :3], W[:, 3:] @ qdot_s)


def kinematic_period_motion(robot: RobotParams, gait: Gait, rtol: float = 1e-11,
                            atol: float = 1e-13) -> np.ndarray:
    """q_b(T) from q_b(0) = 0 under the no-slip kinematics (Eq. 6): the time-invariant net motion."""

    def rhs(t: float, qb: np.ndarray) -> np.ndarray:
        qs, qds, _ = gait.shape(t)
        return kinematic_body_velocity(np.r_[qb, qs], qds, robot)

    sol = solve_ivp(rhs, (0.0, gait.period), np.zeros(3), method="DOP853", rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"kinematic integration failed: {sol.message}")
    return sol.y[:, -1]
