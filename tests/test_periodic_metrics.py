"""Periodic solutions (Section 5.1) and the per-period metrics shared by both engines."""

import math

import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.kinematics import kinematic_period_motion
from analytic.metrics import cycle_metrics, slip_fractions
from analytic.periodic import body_frame_velocity, periodic_solution
from analytic.trajectory import Trajectory
from tests.conftest import cached_periodic


def test_converged_orbit_repeats(robot):
    """At convergence one more period from the final state reproduces the section velocity (to ~tol,
    allowing the contraction factor of the orbit), the mode, and the per-period metrics."""
    from analytic.hybrid import simulate

    res = cached_periodic("shifted-circle", 10.0)
    assert res.converged and res.periods > 3  # a real transient: the paper's Fig. 7 run needed ~3 periods
    g = preset_gait("shifted-circle", 10.0)
    tr = res.trajectory
    y_end = np.r_[tr.q[-1, :3], tr.qd[-1, :3]]
    k = res.periods
    nxt = simulate(robot, g, k * g.period, (k + 1) * g.period, y_end)
    a = body_frame_velocity(y_end, robot, 10.0)
    b = body_frame_velocity(nxt.y_end, robot, 10.0)
    assert np.max(np.abs(a - b)) < 1e-8
    m2 = cycle_metrics(nxt.trajectory, k * g.period, robot.l)
    # The section state is converged to 1e-8; Delta d moves by a few times that (measured 3e-8).
    assert m2.delta_d_over_l == pytest.approx(res.metrics.delta_d_over_l, abs=1e-7)
    assert m2.slip_percent == pytest.approx(res.metrics.slip_percent, abs=1e-6)


def test_period_cap_reports_non_convergence(robot):
    """Running out of periods is reported (converged = False), never hidden."""
    res = periodic_solution(robot, preset_gait("shifted-circle", 10.0), max_periods=2)
    assert not res.converged and res.periods == 2
    assert res.as_json()["converged"] is False


def test_bad_tolerance_refused(robot):
    with pytest.raises(ValueError, match="tol"):
        periodic_solution(robot, preset_gait("shifted-circle", 2.0), tol=math.nan)


CONTRACT = {"engine", "omega", "delta_d_over_l", "delta_theta", "slip_percent", "d_p_over_l", "gamma",
            "kappa", "mean_speed", "periods", "converged", "wall_s",
            "normal_force_ratio",  # [[min, max] of N_i / m_i g]: [1, 1] per wheel for the paper's N_i = m_i g
            "branch"}  # "periodic": the orbit reached from the paper's initial condition


def test_json_keys_are_the_cli_contract():
    """`snake periodic --json` keys of docs/design.md, plus which method ran (and, for the fixed-point
    method, the Floquet multipliers and stability of issue 5) - nothing else."""
    assert set(cached_periodic("shifted-circle", 3.6).as_json()) == CONTRACT | {"method"}
    from analytic.poincare import periodic_fixed_point

    fp = periodic_fixed_point(RobotParams(), preset_gait("shifted-circle", 10.0)).as_json()
    assert set(fp) == CONTRACT | {"method", "floquet", "stable", "section_mode"}  # each wheel's mode at t = 0
    assert fp["section_mode"] == [1, 0, 0]  # beyond the reversal wheel 0 slips all period, the side wheels stick
    from snake_mj.studies.engines import run_periodic

    # every engine's entry point adds the friction usage max |lambda_i| / (mu_i N_i) (docs/design.md)
    cli = run_periodic("analytic", RobotParams(), preset_gait("shifted-circle", 10.0)).as_json()
    # ... and slip % at the common floor (slip_percent_common) with the engine's own floor (slip_floor: 0 for the
    # hybrid model, whose slipping wheels move), docs/design.md "Slip %: one meaning"
    assert set(cli) == CONTRACT | {"method", "floquet", "stable", "friction_usage", "section_mode", "slip_floor",
                                   "slip_percent_common"}
    assert cli["slip_floor"] == 0.0 and cli["slip_percent_common"][0] < cli["slip_percent"][0]


def test_ellipse_symmetry_zero_rotation():
    """Section 5.2: the ellipse gait is symmetric about zero, so Delta theta = 0 even with slip."""
    m = cached_periodic("ellipse", 4.8).metrics
    assert min(m.slip_percent) > 0
    assert abs(m.delta_theta) < 1e-8
    assert m.d_p_over_l < 0  # "moves in the opposite direction" to the low-frequency shifted circle


def test_body_frame_velocity_rotation_invariant(robot):
    y = np.array([0.1, 0.2, 0.3, 0.4, -0.5, 0.6])
    a = 1.1
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    yr = np.r_[y[:2], y[2] + a, R @ y[3:5], y[5]]
    np.testing.assert_allclose(body_frame_velocity(yr, robot, 2.0), body_frame_velocity(y, robot, 2.0))


def _straight_line_trajectory(n=101, theta=0.3, speed=0.02, T=2.0):
    t = np.linspace(0, T, n)
    q = np.zeros((n, 5))
    q[:, 0] = speed * t * math.cos(theta)
    q[:, 1] = speed * t * math.sin(theta)
    q[:, 2] = theta
    slipping = np.zeros((n, 3), bool)
    slipping[: n // 4, 0] = True
    z3 = np.zeros((n, 3))
    return Trajectory(t, q, np.zeros((n, 5)), z3, z3, slipping, T)


def test_metrics_on_a_known_trajectory():
    """Eq. 21 on a hand-made trajectory: straight motion along the heading gives gamma = 0,
    d_p = Delta d, kappa = 0, slip % = the flagged share of the period."""
    tr = _straight_line_trajectory()
    m = cycle_metrics(tr, 0.0, l=0.1)
    assert m.delta_d_over_l == pytest.approx(0.4)
    assert m.d_p_over_l == pytest.approx(0.4)
    assert m.gamma == pytest.approx(0.0, abs=1e-7)
    assert m.kappa == 0.0 and m.delta_theta == 0.0
    assert m.mean_speed == pytest.approx(0.02)
    assert m.slip_percent[0] == pytest.approx(25.0) and m.slip_percent[1] == 0.0
    assert slip_fractions(tr)[0] == pytest.approx(0.25)


def test_metrics_reversed_motion_is_negative_dp():
    """d_p is signed: motion against the mean heading gives d_p = -Delta d, gamma = pi."""
    tr = _straight_line_trajectory(speed=-0.02)
    m = cycle_metrics(tr, 0.0, l=0.1)
    assert m.d_p_over_l == pytest.approx(-0.4) and m.gamma == pytest.approx(math.pi)


def test_metrics_refuse_a_short_window():
    tr = _straight_line_trajectory()
    with pytest.raises(ValueError, match="cover"):
        cycle_metrics(tr, 0.5, l=0.1)


def test_trajectory_shape_checked():
    with pytest.raises(ValueError, match="shape"):
        Trajectory(np.zeros(3), np.zeros((3, 4)), np.zeros((3, 5)), np.zeros((3, 3)), np.zeros((3, 3)),
                   np.zeros((3, 3), bool), 1.0)


def test_g_is_a_frequency_scale():
    """With N_i = m_i g the dynamics depend on omega only through omega^2 l / (mu g): scaling g by s
    and omega by sqrt(s) leaves every dimensionless metric unchanged."""
    a = periodic_solution(RobotParams(), preset_gait("shifted-circle", 5.0)).metrics
    b = periodic_solution(RobotParams(g=9.81 * 1.21), preset_gait("shifted-circle", 5.5)).metrics
    assert b.delta_d_over_l == pytest.approx(a.delta_d_over_l, abs=1e-7)
    assert b.delta_theta == pytest.approx(a.delta_theta, abs=1e-7)
    np.testing.assert_allclose(b.slip_percent, a.slip_percent, atol=1e-5)


@pytest.mark.parametrize("omega", [1.0, 2.0])
@pytest.mark.parametrize("method", ["transient", "fixed-point"])
def test_orbit_breaking_coulomb_law_is_not_converged(method, omega):
    """The circle gait crosses phi1 = phi2 with all wheels sticking; there the all-stick dynamics
    amplifies any deviation from the exact motion without bound, so the computed forces may break
    |lambda_i| <= mu_i N_i. Such an orbit must come back as not converged, with the reason, from
    either method; a run that does converge must be the exact no-slip motion (Delta d of Eq. 6, no
    slip, forces within the bound) - never a silent wrong result (the shifted circle passes the check)."""
    from snake_mj.studies.engines import run_periodic

    robot, gait = RobotParams(), preset_gait("circle", omega)
    res = run_periodic("analytic", robot, gait, method=method)
    if res.converged:
        exact = kinematic_period_motion(robot, gait)
        assert res.metrics.delta_d_over_l == pytest.approx(math.hypot(*exact[:2]) / robot.l, rel=1e-8)
        assert max(res.metrics.slip_percent) == 0.0 and res.info["coulomb_violation"] <= 1e-6
    else:
        assert "Coulomb" in res.info["reason"]
    good = run_periodic("analytic", RobotParams(), preset_gait("shifted-circle", 10.0), method=method)
    assert good.converged and good.info["coulomb_violation"] < 1e-12


def _traj(t, v, at_bound=None):
    from analytic.trajectory import Trajectory

    t, v = np.asarray(t, float), np.asarray(v, float)
    z = np.zeros((len(t), v.shape[1] + 2))
    return Trajectory(t, z, z.copy(), np.zeros_like(v), v, np.abs(v) > 0, 1.0, friction_at_bound=at_bound)


def test_slip_as_motion_places_each_crossing_of_the_floor_between_samples():
    """moving_percent (slip % above a floor, docs/design.md "Slip %: one meaning"): a velocity ramp crossing the
    floor between two samples counts from the crossing, not from a sample (the hybrid model's 256 samples a period
    would be off by up to 0.4 % per crossing); a sign change between samples dips through the floor; an event
    (a repeated sample time) has no length; floor 0 counts every instant of nonzero velocity."""
    from analytic.metrics import moving_percent

    t = np.linspace(0.0, 1.0, 11)
    ramp = np.c_[t - 0.25, np.zeros(11), -t]
    assert moving_percent(_traj(t, ramp), 0.5) == pytest.approx([25.0, 0.0, 50.0])
    assert moving_percent(_traj(t, ramp), 0.0) == pytest.approx([100.0, 0.0, 100.0])
    flip = _traj([0.0, 1.0], [[0.01, 0.0], [-0.01, 0.0]])  # |v| > 0.003 except for the middle 30 % of the step
    assert moving_percent(flip, 0.003) == pytest.approx([70.0, 0.0])
    event = _traj([0.0, 0.5, 0.5, 1.0], [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0]])  # a switch at 0.5
    assert moving_percent(event, 0.1) == pytest.approx([50.0, 0.0])


def test_force_count_is_the_share_at_the_cone_and_absent_where_the_flags_are_it():
    """force_percent: MuJoCo's friction-at-the-cone count (Trajectory.friction_at_bound, left-point rule); None for
    an engine that has no separate force flags (the rigid engines: a wheel at the bound moves)."""
    from analytic.metrics import force_percent

    t = [0.0, 0.25, 0.5, 1.0]
    v = [[0.0, 0.0]] * 4
    assert force_percent(_traj(t, v)) is None
    at = np.array([[True, False], [False, False], [True, True], [False, False]])
    assert force_percent(_traj(t, v, at)) == pytest.approx([75.0, 50.0])
