"""Constrained Lagrange dynamics (Section 3-4, Eq. 10-20; Appendix C) in matrix form, for any (q, qdot).

M(q), B(q, qdot), W(q) and Wdot qdot come from analytic.physics (derived there from the kinetic
energy of Eq. 11 for chains of N links); this module assembles the full linear systems of the paper:
the (n + N) x (n + N) system of a stick-slip mode in z = (qddot_b, tau, Lambda) (Eq. 14-16, 20) and
the torque-input system of Appendix C. Table 1 of the paper is *not* used here; tests/test_dynamics.py
compares against it and re-derives M and B by finite differences of the Lagrangian.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analytic import physics
from analytic.robot import Robot

#: Wheel mode codes: 0 = sticking, +1 / -1 = slipping with sgn(v_i) = +1 / -1 (Eq. 19-20).
STICK = 0


class DynamicsSingularError(ArithmeticError):
    """The linear system of a mode (Eq. 16/20, or Appendix C) is singular at this state."""


@dataclass(frozen=True)
class DynamicTerms:
    """Everything the equations of motion need at one (q, qdot) of a chain of N links (n = N + 2).

    M: (n, n) inertia matrix M(q) (Eq. 13). B: (n,) velocity terms B(q, qdot) (Eq. 13).
    W: (N, n) constraint matrix (Eq. 4). Wdot_qdot: (N,) Wdot(q, qdot) qdot (Eq. 15).
    v: (N,) lateral slip velocities v_i = w_i . qdot (Eq. 3).
    """

    M: np.ndarray
    B: np.ndarray
    W: np.ndarray
    Wdot_qdot: np.ndarray
    v: np.ndarray


def dynamic_terms(q: np.ndarray, qd: np.ndarray, robot: Robot) -> DynamicTerms:
    """M, B, W and Wdot qdot at (q, qdot) (physics.chain_terms)."""
    M, B, W, wdq = physics.terms_at(robot, q, qd)
    return DynamicTerms(M=M, B=B, W=W, Wdot_qdot=wdq, v=W @ np.asarray(qd, dtype=float))


def mass_matrix(q: np.ndarray, robot: Robot) -> np.ndarray:
    """M(q) of Eq. 13 (derived from Eq. 11)."""
    return dynamic_terms(q, np.zeros(len(q)), robot).M


def bias_vector(q: np.ndarray, qd: np.ndarray, robot: Robot) -> np.ndarray:
    """B(q, qdot) of Eq. 13 (derived from Eq. 11)."""
    return dynamic_terms(q, qd, robot).B


def kinetic_energy(q: np.ndarray, qd: np.ndarray, robot: Robot) -> float:
    """T = 1/2 qdot^T M(q) qdot (Eq. 11)."""
    return 0.5 * float(qd @ mass_matrix(q, robot) @ qd)


def mode_system(terms: DynamicTerms, qdd_s: np.ndarray, robot: Robot,
                mode: tuple[int, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of the (n + N) linear system in z = (qddot_b, tau, Lambda) for a stick-slip mode.

    Rows 0-2 and the N - 1 joint rows are Eq. 14: M_bb qddot_b - W_b^T Lambda = -M_bs qddot_s - B_b and
    M_bs^T qddot_b - tau - W_s^T Lambda = -M_ss qddot_s - B_s. Row n + i is, per Eq. 20,
    w_i . qddot + wdot_i . qdot = 0 for a sticking wheel (mode[i] = 0; all sticking gives Eq. 16) or
    lambda_i = -mu_i N_i sgn(v_i) for a slipping wheel (mode[i] = sgn(v_i) = +-1). Default: all stick.
    """
    M, W = terms.M, terms.W
    N, n = W.shape
    J = n - 3
    mode = (STICK,) * N if mode is None else mode
    A = np.zeros((n + N, n + N))
    b = np.empty(n + N)
    A[0:3, 0:3] = M[:3, :3]
    A[0:3, n:] = -W[:, :3].T
    A[3:n, 0:3] = M[:3, 3:].T
    A[3:n, 3:n] = -np.eye(J)
    A[3:n, n:] = -W[:, 3:].T
    b[0:3] = -M[:3, 3:] @ qdd_s - terms.B[:3]
    b[3:n] = -M[3:, 3:] @ qdd_s - terms.B[3:]
    bounds = robot.friction_bounds
    for i in range(N):
        if mode[i] == STICK:
            A[n + i, 0:3] = W[i, :3]
            b[n + i] = -W[i, 3:] @ qdd_s - terms.Wdot_qdot[i]
        else:
            A[n + i, n + i] = 1.0
            b[n + i] = -bounds[i] * mode[i]
    return A, b


def solve_mode(terms: DynamicTerms, qdd_s: np.ndarray, robot: Robot,
               mode: tuple[int, ...] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qddot_b, tau, Lambda) from the mode's linear system (Eq. 16/20); raises if it is singular."""
    A, b = mode_system(terms, qdd_s, robot, mode)
    try:
        z = np.linalg.solve(A, b)
    except np.linalg.LinAlgError as exc:
        raise DynamicsSingularError(f"mode {mode}: singular linear system (Eq. 20)") from exc
    if not np.all(np.isfinite(z)):
        raise DynamicsSingularError(f"mode {mode}: non-finite solution of Eq. 20")
    n = terms.M.shape[0]
    return z[0:3], z[3:n], z[n:]


def torque_input_system(terms: DynamicTerms, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) for z = (qddot_b, qddot_s, Lambda) under prescribed joint torques, no slip (Appendix C).

    M qddot - W^T Lambda = E tau - B (Eq. 13) and W qddot = -Wdot qdot (Eq. 15).
    """
    N, n = terms.W.shape
    A = np.zeros((n + N, n + N))
    A[:n, :n] = terms.M
    A[:n, n:] = -terms.W.T
    A[n:, :n] = terms.W
    b = np.concatenate([np.r_[0.0, 0.0, 0.0, tau] - terms.B, -terms.Wdot_qdot])
    return A, b


def torque_input_accelerations(q: np.ndarray, qd: np.ndarray, tau: np.ndarray, robot: Robot
                               ) -> tuple[np.ndarray, np.ndarray]:
    """(qddot, Lambda) of the no-slip robot driven by joint torques tau (Appendix C)."""
    A, b = torque_input_system(dynamic_terms(q, qd, robot), np.asarray(tau, dtype=float))
    z = np.linalg.solve(A, b)
    n = len(q)
    return z[:n], z[n:]


def no_slip_forces(robot: Robot, gait, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
