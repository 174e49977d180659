"""Dynamics (Section 3, Table 1, Eq. 13-17, Appendix C) checked from first principles.

M and B are re-derived here from the kinetic energy of Eq. 11 alone (link velocities by numerical
differentiation of the positions of Eq. 1, Euler-Lagrange terms by finite differences), then
compared with analytic.dynamics and with the paper's Table 1.
"""

import itertools
import math

import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.body_dynamics import BodyDynamics
from analytic.dynamics import (
    dynamic_terms,
    mode_system,
    solve_mode,
    torque_input_system,
)
from analytic.kinematics import det_wb, wheel_positions

RNG = np.random.default_rng(11)


def _d4(f, e):
    """Fourth-order central difference of f at 0 (truncation ~e^4, roundoff ~eps/e)."""
    return (-f(2 * e) + 8 * f(e) - 8 * f(-e) + f(-2 * e)) / (12 * e)


def kinetic_energy_from_eq11(q, qd, r: RobotParams) -> float:
    """T = 1/2 sum(m_i |rdot_i|^2 + I_i omega_i^2) with rdot_i differentiated from Eq. 1."""
    rdot = _d4(lambda s: wheel_positions(q + s * qd, r), 1e-3)
    omega = np.array([qd[2], qd[2] - qd[3], qd[2] + qd[4]])
    return 0.5 * float(np.sum(r.masses * np.sum(rdot**2, axis=1)) + np.sum(r.inertias * omega**2))


def mass_matrix_from_lagrangian(q, r):
    """M_ij = d^2 T / d qdot_i d qdot_j (T is exactly quadratic in qdot)."""
    E = np.eye(5)
    M = np.empty((5, 5))
    for i in range(5):
        for j in range(5):
            M[i, j] = (kinetic_energy_from_eq11(q, E[i] + E[j], r) - kinetic_energy_from_eq11(q, E[i] - E[j], r)) / 2
    return M


def bias_from_lagrangian(q, qd, r):
    """B = d/dt(dT/dqdot) - dT/dq at qddot = 0: (dM/dq . qdot) qdot - 1/2 qdot^T dM/dq qdot."""
    dM = np.empty((5, 5, 5))  # dM[l] = dM/dq_l
    for k in range(5):
        dM[k] = _d4(lambda s, k=k: mass_matrix_from_lagrangian(q + s * np.eye(5)[k], r), 1e-3)
    Mdot = np.einsum("lij,l->ij", dM, qd)
    return Mdot @ qd - 0.5 * np.einsum("kij,i,j->k", dM, qd, qd)


ROBOTS = [RobotParams(), RobotParams(h=0.15, m0=0.255), RobotParams(h=0.07, m0=0.2, m1=0.1, m2=0.3)]


@pytest.mark.parametrize("r", ROBOTS, ids=["paper", "eta1.5", "uneven"])
def test_mass_and_bias_from_kinetic_energy(r):
    """M(q), B(q, qdot) of the code equal the Euler-Lagrange terms of Eq. 11, for any eta and masses."""
    for _ in range(3):
        q, qd = RNG.normal(size=5), RNG.normal(size=5)
        terms = dynamic_terms(q, qd, r)
        np.testing.assert_allclose(terms.M, mass_matrix_from_lagrangian(q, r), atol=1e-11)
        np.testing.assert_allclose(terms.B, bias_from_lagrangian(q, qd, r), atol=1e-9)


def table1(q, qd, r: RobotParams, corrected: bool):
    """Table 1 as printed (m0 = eta m1, m1 = m2). ``corrected``: rows 3-5 of B read s_i = sin(phi_i)."""
    _, _, th, p1, p2 = q
    thd, p1d, p2d = qd[2:]
    eta, l, m1 = r.eta, r.l, r.m1
    c1, s1, c2, s2 = math.cos(p1 - th), math.sin(p1 - th), math.cos(p2 + th), math.sin(p2 + th)
    M = m1 * np.array([
        [eta + 2, 0, l * (s1 + s2), -l * s1, l * s2],
        [0, eta + 2, l * (c1 - c2), -l * c1, -l * c2],
        [l * (s1 + s2), l * (c1 - c2), l**2 / 3 * (6 * eta * (math.cos(p1) + math.cos(p2)) + eta**3 + 6 * eta**2 + 8),
         -l**2 / 3 * (3 * eta * math.cos(p1) + 4), l**2 / 3 * (3 * eta * math.cos(p2) + 4)],
        [-l * s1, -l * c1, -l**2 / 3 * (3 * eta * math.cos(p1) + 4), 4 / 3 * l**2, 0],
        [l * s2, -l * c2, l**2 / 3 * (3 * eta * math.cos(p2) + 4), 0, 4 / 3 * l**2],
    ])
    t1, t2 = (math.sin(p1), math.sin(p2)) if corrected else (s1, s2)
    B = m1 * l * np.array([
        thd**2 * (c2 - c1) - p1d**2 * c1 + p2d**2 * c2 + 2 * thd * (p1d * c1 + p2d * c2),
        thd**2 * (s1 + s2) + p1d**2 * s1 + p2d**2 * s2 + 2 * thd * (p2d * s2 - p1d * s1),
        -l * eta * (2 * thd * (p1d * t1 + p2d * t2) + p2d**2 * t2 - p1d**2 * t1),
        l * eta * thd**2 * t1,
        l * eta * thd**2 * t2,
    ])
    return M, B


@pytest.mark.parametrize("r", ROBOTS[:2], ids=["paper", "eta1.5"])
def test_table1_mass_matrix_agrees(r):
    """Table 1's M(q) equals the derivation (robots with m0 = eta m1, as Table 1 assumes)."""
    for _ in range(3):
        q, qd = RNG.normal(size=5), RNG.normal(size=5)
        np.testing.assert_allclose(dynamic_terms(q, qd, r).M, table1(q, qd, r, True)[0], atol=1e-14)


def test_table1_bias_needs_sin_phi_in_rows_3_to_5():
    """Table 1's B agrees only if s_i in its rows 3-5 means sin(phi_i), not sin(phi_1 - theta) etc.

    As printed those rows depend on theta, which rotation invariance forbids; the derivation wins.
    """
    r = ROBOTS[1]
    for _ in range(3):
        q, qd = RNG.normal(size=5), RNG.normal(size=5)
        B = dynamic_terms(q, qd, r).B
        np.testing.assert_allclose(B, table1(q, qd, r, corrected=True)[1], atol=1e-14)
        assert np.max(np.abs(B[2:] - table1(q, qd, r, corrected=False)[1][2:])) > 1e-6


@pytest.mark.parametrize("mode", [(0, 0, 0), (1, 0, 0), (0, -1, 0)])
def test_det_A_is_det_Wb_squared(mode):
    """Eq. 17: det A = det(W_b)^2 for the all-stick system; other modes replace rows (Eq. 20)."""
    r = ROBOTS[2]
    q, qd = RNG.normal(size=5), RNG.normal(size=5)
    A, _ = mode_system(dynamic_terms(q, qd, r), np.zeros(2), r, mode)
    if mode == (0, 0, 0):
        assert np.linalg.det(A) == pytest.approx(det_wb(q[3], q[4], r) ** 2, rel=1e-10)
    else:
        assert abs(np.linalg.det(A)) > 0


def test_hot_path_equals_reference_in_every_mode():
    """The closed-form BodyDynamics gives the same qddot_b, Lambda, v as the 8x8 systems, all 27 modes."""
    r = ROBOTS[2]
    g = preset_gait("ellipse", 3.3)
    bd = BodyDynamics(r, g)
    for mode in itertools.product((0, 1, -1), repeat=3):
        t, y = RNG.uniform(0, 2), RNG.normal(size=6)
        qs, qds, qdds = g.shape(t)
        terms = dynamic_terms(np.r_[y[:3], qs], np.r_[y[3:], qds], r)
        qdd_b, _, lam = solve_mode(terms, qdds, r, mode)
        a, lam2, v, vdot = bd.evaluate(t, y, mode)
        np.testing.assert_allclose(a, qdd_b, atol=1e-12)
        np.testing.assert_allclose(lam2, lam, atol=1e-12)
        np.testing.assert_allclose(v, terms.v, atol=1e-12)
        np.testing.assert_allclose(vdot, terms.W @ np.r_[qdd_b, qdds] + terms.Wdot_qdot, atol=1e-12)
        stick = [i for i in range(3) if mode[i] == 0]
        np.testing.assert_allclose(vdot[stick], 0, atol=1e-10)


def test_slipping_wheel_force_is_coulomb():
    """Eq. 19: a slipping wheel's force is -mu_i N_i sgn(v_i)."""
    r = RobotParams(mu0=0.3, mu1=0.1)
    q, qd = RNG.normal(size=5), RNG.normal(size=5)
    _, _, lam = solve_mode(dynamic_terms(q, qd, r), np.zeros(2), r, (1, -1, 0))
    assert lam[0] == pytest.approx(-0.3 * r.m0 * r.g)
    assert lam[1] == pytest.approx(+0.1 * r.m1 * r.g)


def test_torque_input_system_never_singular():
    """Appendix C: the torque-driven 8x8 system stays regular, even at phi1 = phi2 (kinematic singularity)."""
    r = RobotParams()
    for p in np.linspace(-3, 3, 13):
        q = np.array([0, 0, 0.4, p, p])
        A, _ = torque_input_system(dynamic_terms(q, np.zeros(5), r), np.zeros(2))
        assert abs(np.linalg.det(A)) > 1e-12


def test_circle_gait_forces_stay_finite_through_the_singular_crossing():
    """Paper Fig. 4 claims the no-slip forces of the circle gait grow unbounded at phi1 = phi2.
    On the exact no-slip motion they do not: the force along the null direction of W_b^T vanishes as
    fast as det W_b, so Lambda has a finite limit (the test would fail for a 1/(t - t_c) growth)."""
    from analytic.dynamics import no_slip_forces

    r = RobotParams()
    tc = math.pi / 4
    lam, _ = no_slip_forces(r, preset_gait("circle", 1.0), tc - np.array([1e-2, 1e-3, 1e-4, -1e-3]))
    np.testing.assert_allclose(lam[1:], np.broadcast_to(lam[1], lam[1:].shape), atol=3e-4)
    assert np.abs(lam).max() < 0.01  # ~ 0.008 N, while det W_b has fallen by 100x
    g = preset_gait("circle", 1.0)
    near, far = (abs(det_wb(*g.shape(tc - d)[0], r)) for d in (1e-4, 1e-2))
    assert near < 0.02 * far  # the singularity is really being approached
