"""Kinematics (Eq. 1-8): constraint matrix, singularities, the kinematic reconstruction."""

import math

import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.kinematics import (
    KinematicSingularityError,
    constraint_matrix,
    crossing_condition,
    det_wb,
    kinematic_body_velocity,
    kinematic_period_motion,
    lateral_directions,
    singular_curves,
    wheel_positions,
)

RNG = np.random.default_rng(7)


def test_constraint_matrix_is_lateral_velocity_of_wheels():
    """Eq. 3-4: W(q) qdot equals rdot_i . u_i with rdot_i differentiated from Eq. 1 numerically."""
    r = RobotParams(h=0.13, l=0.09)
    for _ in range(5):
        q, qd = RNG.normal(size=5), RNG.normal(size=5)
        e = 1e-6
        rdot = (wheel_positions(q + e * qd, r) - wheel_positions(q - e * qd, r)) / (2 * e)
        v = np.einsum("ia,ia->i", rdot, lateral_directions(q))
        np.testing.assert_allclose(constraint_matrix(q, r) @ qd, v, atol=1e-9)


def test_vectorised_lateral_velocities_match_constraint_matrix():
    """The many-samples form of Eq. 3 (used by the MuJoCo engine) equals W(q) qdot sample by sample."""
    from analytic.kinematics import lateral_velocities

    r = RobotParams(h=0.12)
    q, qd = RNG.normal(size=(7, 5)), RNG.normal(size=(7, 5))
    np.testing.assert_allclose(lateral_velocities(q, qd, r), [constraint_matrix(a, r) @ b for a, b in zip(q, qd)],
                               atol=1e-14)
    np.testing.assert_allclose(lateral_directions(q)[3], lateral_directions(q[3]))


def test_det_wb_matches_matrix_determinant():
    """Eq. 7 equals det of the body block of Eq. 4, for any eta."""
    r = RobotParams(h=0.15)
    for _ in range(5):
        q = RNG.normal(size=5)
        assert np.linalg.det(constraint_matrix(q, r)[:, :3]) == pytest.approx(det_wb(q[3], q[4], r), abs=1e-12)


@pytest.mark.parametrize("eta", [0.5, 1.0, 1.5])
def test_singular_curves_are_singular(eta):
    """Every point of every curve of Fig. 2a has det W_b = 0, symmetric line included."""
    r = RobotParams(h=0.1 * eta)
    curves = singular_curves(eta)
    assert np.allclose(curves[0][0], curves[0][1])
    assert len(curves) >= 2
    for p1, p2 in curves:
        assert np.max(np.abs(det_wb(p1, p2, r))) < 1e-12


def test_fig2c_asymmetric_singular_configuration():
    """Fig. 2c: eta = 1.5, phi1 = 65 deg is singular also at phi2 = 194.5 deg (printed to 0.1 deg)."""
    r = RobotParams(h=0.15)
    p1 = math.radians(65)
    from scipy.optimize import brentq

    p2 = brentq(lambda p: det_wb(p1, p, r), math.radians(180), math.radians(200))
    assert math.degrees(p2) == pytest.approx(194.5, abs=0.05)


def test_body_velocity_blows_up_at_singularity_with_clear_error():
    """Eq. 6 raises at phi1 = phi2 (det W_b = 0) instead of returning inf/NaN."""
    r = RobotParams()
    with pytest.raises(KinematicSingularityError, match="singular"):
        kinematic_body_velocity(np.array([0, 0, 0, 0.3, 0.3]), np.array([1.0, 0.5]), r)


def test_body_velocity_satisfies_constraints():
    """Eq. 6 output makes W qdot = 0 exactly (no wheel slips)."""
    r = RobotParams()
    q, qds = np.array([0.1, 0.2, 0.3, -0.5, 0.6]), np.array([0.7, -0.2])
    qdb = kinematic_body_velocity(q, qds, r)
    np.testing.assert_allclose(constraint_matrix(q, r) @ np.r_[qdb, qds], 0, atol=1e-14)


def test_crossing_condition_circle_vs_ellipse():
    """Eq. 8 at the singular crossing phi1 = phi2: zero for the circle gait, not for the ellipse."""
    for name, expect_zero in (("circle", True), ("ellipse", False)):
        g = preset_gait(name, 1.0)
        from scipy.optimize import brentq

        ts = brentq(lambda t, g=g: np.subtract(*g.shape(t)[0]), 0.1, 1.5)
        (p1, p2), (d1, d2), _ = g.shape(ts)
        c = crossing_condition(p1, p2, d1, d2)
        assert (abs(c) < 1e-9) == expect_zero


def test_kinematic_net_motion_is_papers_section3():
    """Section 3: the shifted circle gives Delta d = 0.52 l and no net rotation (symmetry about phi1 = -phi2)."""
    r = RobotParams()
    qb = kinematic_period_motion(r, preset_gait("shifted-circle", 1.0))
    assert math.hypot(qb[0], qb[1]) / r.l == pytest.approx(0.52, abs=0.01)
    assert abs(qb[2]) < 1e-10
    # Time invariance (Section 2): the same at another omega.
    qb2 = kinematic_period_motion(r, preset_gait("shifted-circle", 7.0))
    np.testing.assert_allclose(qb2, qb, atol=1e-10)
