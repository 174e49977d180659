"""Constrained Lagrange dynamics (Section 3-4, Eq. 10-20; Appendix C).

M(q) and B(q, qdot) are built from the kinetic energy (Eq. 11) of three rigid links:
T = 1/2 sum_i (m_i |rdot_i|^2 + I_i omega_i^2), rdot_i = J_i(q) qdot, omega_i = j_i . qdot,
so M = sum_i (m_i J_i^T J_i + I_i j_i j_i^T) and B = sum_i m_i J_i^T (Jdot_i qdot): the
Euler-Lagrange equations of T are exactly sum_i J_i^T m_i rddot_i + I_i j_i omegadot_i.
Table 1 of the paper is *not* used here; tests/test_dynamics.py compares against it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analytic.robot import RobotParams

#: Wheel mode codes: 0 = sticking, +1 / -1 = slipping with sgn(v_i) = +1 / -1 (Eq. 19-20).
STICK = 0

#: Angular-velocity rows j_i: omega_0 = thetadot, omega_1 = thetadot - phi1dot,
#: omega_2 = thetadot + phi2dot (Section 3).
_ANGULAR_ROWS = np.array([[0, 0, 1, 0, 0], [0, 0, 1, -1, 0], [0, 0, 1, 0, 1]], dtype=float)


class DynamicsSingularError(ArithmeticError):
    """The linear system of a mode (Eq. 16/20, or Appendix C) is singular at this state."""


@dataclass(frozen=True)
class DynamicTerms:
    """Everything the equations of motion need at one (q, qdot).

    M: (5, 5) inertia matrix M(q) (Eq. 13). B: (5,) velocity terms B(q, qdot) (Eq. 13).
    W: (3, 5) constraint matrix (Eq. 4). Wdot_qdot: (3,) Wdot(q, qdot) qdot (Eq. 15).
    v: (3,) lateral slip velocities v_i = w_i . qdot (Eq. 3).
    """

    M: np.ndarray
    B: np.ndarray
    W: np.ndarray
    Wdot: np.ndarray
    Wdot_qdot: np.ndarray
    v: np.ndarray


def link_jacobians(q: np.ndarray, qd: np.ndarray, robot: RobotParams
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(J, Jdot, psi, psidot): J[i] = d r_i / d q (2 x 5), its time derivative, link headings and rates."""
    th, p1, p2 = q[2], q[3], q[4]
    thd, p1d, p2d = qd[2], qd[3], qd[4]
    h, l = robot.h, robot.l  # noqa: E741
    psi = np.array([th, th - p1, th + p2])
    psid = np.array([thd, thd - p1d, thd + p2d])
    c, s = np.cos(psi), np.sin(psi)
    J = np.zeros((3, 2, 5))
    J[:, 0, 0] = 1.0
    J[:, 1, 1] = 1.0
    # r1 = r0 + h e(theta) + l e(psi1); r2 = r0 - h e(theta) - l e(psi2)   (Eq. 1)
    J[1, :, 2] = [-h * s[0] - l * s[1], h * c[0] + l * c[1]]
    J[1, :, 3] = [l * s[1], -l * c[1]]
    J[2, :, 2] = [h * s[0] + l * s[2], -h * c[0] - l * c[2]]
    J[2, :, 4] = [l * s[2], -l * c[2]]
    Jd = np.zeros((3, 2, 5))
    Jd[1, :, 2] = [-h * c[0] * thd - l * c[1] * psid[1], -h * s[0] * thd - l * s[1] * psid[1]]
    Jd[1, :, 3] = [l * c[1] * psid[1], l * s[1] * psid[1]]
    Jd[2, :, 2] = [h * c[0] * thd + l * c[2] * psid[2], h * s[0] * thd + l * s[2] * psid[2]]
    Jd[2, :, 4] = [l * c[2] * psid[2], l * s[2] * psid[2]]
    return J, Jd, psi, psid


def dynamic_terms(q: np.ndarray, qd: np.ndarray, robot: RobotParams) -> DynamicTerms:
    """M, B, W, Wdot and Wdot qdot at (q, qdot), from the kinetic energy and Eq. 1-3."""
    J, Jd, psi, psid = link_jacobians(q, qd, robot)
    m, inertia = robot.masses, robot.inertias
    M = np.einsum("i,iak,ial->kl", m, J, J) + np.einsum("i,ik,il->kl", inertia, _ANGULAR_ROWS, _ANGULAR_ROWS)
    acc = Jd @ qd  # (3, 2): centripetal part of rddot_i
    B = np.einsum("i,iak,ia->k", m, J, acc)
    u = np.stack([-np.sin(psi), np.cos(psi)], axis=1)  # u_i (Eq. 2)
    ud = -psid[:, None] * np.stack([np.cos(psi), np.sin(psi)], axis=1)
    W = np.einsum("ia,iak->ik", u, J)
    Wdot = np.einsum("ia,iak->ik", ud, J) + np.einsum("ia,iak->ik", u, Jd)
    return DynamicTerms(M=M, B=B, W=W, Wdot=Wdot, Wdot_qdot=Wdot @ qd, v=W @ qd)


def mass_matrix(q: np.ndarray, robot: RobotParams) -> np.ndarray:
    """M(q) of Eq. 13 (derived from Eq. 11)."""
    return dynamic_terms(q, np.zeros(5), robot).M


def bias_vector(q: np.ndarray, qd: np.ndarray, robot: RobotParams) -> np.ndarray:
    """B(q, qdot) of Eq. 13 (derived from Eq. 11)."""
    return dynamic_terms(q, qd, robot).B


def kinetic_energy(q: np.ndarray, qd: np.ndarray, robot: RobotParams) -> float:
    """T = 1/2 qdot^T M(q) qdot (Eq. 11)."""
    return 0.5 * float(qd @ mass_matrix(q, robot) @ qd)


def mode_system(terms: DynamicTerms, qdd_s: np.ndarray, robot: RobotParams,
                mode: tuple[int, int, int] = (0, 0, 0)) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of the 8 x 8 linear system in z = (qddot_b, tau, Lambda) for a stick-slip mode.

    Rows 0-4 are Eq. 14: M_bb qddot_b - W_b^T Lambda = -M_bs qddot_s - B_b and
    M_bs^T qddot_b - tau - W_s^T Lambda = -M_ss qddot_s - B_s. Row 5 + i is, per Eq. 20,
    w_i . qddot + wdot_i . qdot = 0 for a sticking wheel (mode[i] = 0; all sticking gives Eq. 16) or
    lambda_i = -mu_i N_i sgn(v_i) for a slipping wheel (mode[i] = sgn(v_i) = +-1).
    """
    M, W = terms.M, terms.W
    A = np.zeros((8, 8))
    b = np.empty(8)
    A[0:3, 0:3] = M[:3, :3]
    A[0:3, 5:8] = -W[:, :3].T
    A[3:5, 0:3] = M[:3, 3:].T
    A[3:5, 3:5] = -np.eye(2)
    A[3:5, 5:8] = -W[:, 3:].T
    b[0:3] = -M[:3, 3:] @ qdd_s - terms.B[:3]
    b[3:5] = -M[3:, 3:] @ qdd_s - terms.B[3:]
    bounds = robot.friction_bounds
    for i in range(3):
        if mode[i] == STICK:
            A[5 + i, 0:3] = W[i, :3]
            b[5 + i] = -W[i, 3:] @ qdd_s - terms.Wdot_qdot[i]
        else:
            A[5 + i, 5 + i] = 1.0
            b[5 + i] = -bounds[i] * mode[i]
    return A, b


def solve_mode(terms: DynamicTerms, qdd_s: np.ndarray, robot: RobotParams,
               mode: tuple[int, int, int] = (0, 0, 0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qddot_b, tau, Lambda) from the mode's linear system (Eq. 16/20); raises if it is singular."""
    A, b = mode_system(terms, qdd_s, robot, mode)
    try:
        z = np.linalg.solve(A, b)
    except np.linalg.LinAlgError as exc:
        raise DynamicsSingularError(f"mode {mode}: singular linear system (Eq. 20)") from exc
    if not np.all(np.isfinite(z)):
        raise DynamicsSingularError(f"mode {mode}: non-finite solution of Eq. 20")
    return z[0:3], z[3:5], z[5:8]


def torque_input_system(terms: DynamicTerms, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) for z = (qddot_b, qddot_s, Lambda) under prescribed joint torques, no slip (Appendix C).

    M qddot - W^T Lambda = E tau - B (Eq. 13) and W qddot = -Wdot qdot (Eq. 15).
    """
    A = np.zeros((8, 8))
    A[:5, :5] = terms.M
    A[:5, 5:] = -terms.W.T
    A[5:, :5] = terms.W
    b = np.concatenate([np.r_[0.0, 0.0, 0.0, tau] - terms.B, -terms.Wdot_qdot])
    return A, b


def torque_input_accelerations(q: np.ndarray, qd: np.ndarray, tau: np.ndarray, robot: RobotParams
                               ) -> tuple[np.ndarray, np.ndarray]:
    """(qddot, Lambda) of the no-slip robot driven by joint torques tau (Appendix C)."""
    A, b = torque_input_system(dynamic_terms(q, qd, robot), np.asarray(tau, dtype=float))
    z = np.linalg.solve(A, b)
    return z[:5], z[5:]


def no_slip_forces(robot: RobotParams, gait, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Lambda, tau) at times t along the exact no-slip motion (Eq. 6 velocities, Eq. 16 forces).

    Lambda and tau do not depend on the body position or heading (SE(2) symmetry), so q_b = 0 is
    used. Raises KinematicSingularityError exactly at a singular shape.
    """
    from analytic.kinematics import kinematic_body_velocity

    lam, tau = [], []
    for tk in np.atleast_1d(t):
        qs, qds, qdds = gait.shape(tk)
        q = np.r_[0.0, 0.0, 0.0, qs]
        qdb = kinematic_body_velocity(q, qds, robot, rel_det_tol=0.0)
        _, ta, la = solve_mode(dynamic_terms(q, np.r_[qdb, qds], robot), qdds, robot)
        lam.append(la)
        tau.append(ta)
    return np.array(lam), np.array(tau)
