"""Hybrid stick-slip dynamics (Section 4, Eq. 18-20): Coulomb consistency, invariances, scaling."""

import math

import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.body_dynamics import BodyDynamics
from analytic.dynamics import kinetic_energy
from analytic.hybrid import HybridOptions, HybridSimulationError, initial_state, select_mode, simulate
from analytic.kinematics import kinematic_period_motion
from tests.conftest import cached_periodic

SLIP_CASES = [("shifted-circle", 3.6), ("shifted-circle", 10.0), ("ellipse", 4.8)]


@pytest.mark.parametrize("gait,omega", SLIP_CASES)
def test_sticking_wheels_satisfy_constraint(gait, omega, robot):
    """Eq. 18: a sticking wheel has zero lateral velocity (residual relative to l omega)."""
    tr = cached_periodic(gait, omega).trajectory
    stick = ~tr.slipping
    assert stick.any()
    assert np.max(np.abs(tr.slip_velocity[stick])) < 1e-9 * robot.l * omega


@pytest.mark.parametrize("gait,omega", SLIP_CASES)
def test_forces_within_coulomb_bound_and_oppose_slip(gait, omega, robot):
    """Eq. 18-19: |lambda_i| <= mu_i N_i always; a slipping wheel's force is -mu_i N_i sgn(v_i)."""
    tr = cached_periodic(gait, omega).trajectory
    bound = robot.friction_bounds
    assert np.all(np.abs(tr.lam) <= bound * (1 + 1e-9))
    slip = tr.slipping & (np.abs(tr.slip_velocity) > 1e-9)
    assert slip.any()
    np.testing.assert_allclose(tr.lam[slip], (-bound * np.sign(tr.slip_velocity))[slip], rtol=1e-12)


@pytest.mark.parametrize("gait,omega", SLIP_CASES)
def test_friction_dissipates(gait, omega, robot):
    """Coulomb friction only removes energy: lambda_i v_i <= 0 on every wheel at every sample
    (up to the ~1e-11 l omega constraint drift of sticking wheels)."""
    tr = cached_periodic(gait, omega).trajectory
    assert np.all(tr.lam * tr.slip_velocity <= 1e-9 * robot.friction_bounds * robot.l * omega)


def test_energy_balance():
    """dT/dt = tau . phidot + Lambda . v (power of the joints and of the friction forces), integrated."""
    r = RobotParams()
    g = preset_gait("shifted-circle", 10.0)
    T = g.period
    run = simulate(r, g, 0.0, T, initial_state(r, g), options=HybridOptions(samples_per_period=4000))
    tr = run.trajectory
    ke = np.array([kinetic_energy(q, qd, r) for q, qd in zip(tr.q, tr.qd)])
    power = np.einsum("ij,ij->i", tr.tau, tr.qd[:, 3:]) + np.einsum("ij,ij->i", tr.lam, tr.slip_velocity)
    # Trapezoid per interval; zero-length intervals at events contribute nothing.
    work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(tr.t))])
    scale = np.sum(np.abs(power[1:]) * np.diff(tr.t))
    assert np.max(np.abs((ke - ke[0]) - work)) < 1e-5 * scale


def test_se2_invariance(robot):
    """A rotated and translated start gives the rotated and translated motion (gauge symmetry)."""
    g = preset_gait("shifted-circle", 10.0)
    T = g.period
    y0 = initial_state(robot, g)
    a, dx, dy = 0.7, 0.3, -0.2
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    y0r = np.r_[R @ y0[:2] + [dx, dy], y0[2] + a, R @ y0[3:5], y0[5]]
    e1 = simulate(robot, g, 0, 2 * T, y0, record=False).y_end
    e2 = simulate(robot, g, 0, 2 * T, y0r, record=False).y_end
    np.testing.assert_allclose(e2[:2], R @ e1[:2] + [dx, dy], atol=1e-10)
    assert e2[2] == pytest.approx(e1[2] + a, abs=1e-10)
    np.testing.assert_allclose(e2[3:5], R @ e1[3:5], atol=1e-9)


def test_constraint_forces_scale_as_omega_squared(robot):
    """Appendix A: without slip, lambda_i(omega t) scales exactly as omega^2."""
    tr1 = cached_periodic("shifted-circle", 1.0).trajectory
    tr2 = cached_periodic("shifted-circle", 2.5).trajectory
    assert not tr1.slipping.any() and not tr2.slipping.any()
    # Same phase omega t at the same sample index (uniform samples, no events without slip).
    np.testing.assert_allclose(tr2.lam, 2.5**2 * tr1.lam, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("omega", [0.5, 1.0, 2.0, 2.6])
def test_no_slip_below_onset_is_the_kinematic_motion(omega, robot):
    """Below slip onset (~2.69 rad/s) Delta d does not depend on omega and equals Eq. 6's result;
    the shifted circle, symmetric about phi1 = -phi2, gives zero net rotation."""
    res = cached_periodic("shifted-circle", omega)
    kin = kinematic_period_motion(robot, preset_gait("shifted-circle", omega))
    assert res.metrics.slip_percent == (0.0, 0.0, 0.0)
    assert res.metrics.delta_d_over_l == pytest.approx(math.hypot(*kin[:2]) / robot.l, abs=1e-8)
    assert abs(res.metrics.delta_theta) < 1e-9


def test_simultaneous_events_are_resolved(robot):
    """At omega = 10 wheel 0's slip reversal makes a side wheel start slipping at the same instant
    (the coincidences that left gaps in the paper's Fig. 9): the switch changes two wheels at once."""
    res = cached_periodic("shifted-circle", 10.0)
    events = res.trajectory.info["events"]
    double = [e for e in events if sum(a != b for a, b in zip(e["from"], e["to"])) >= 2]
    assert double, events
    assert all(e["violation"] <= 1e-9 for e in events)


def test_mode_selection_sticking_force_over_bound_slips_against_it(robot):
    """A wheel at rest whose no-slip force would exceed mu N slips, with lambda = mu N kept in the
    same direction (v_i opposite in sign to the would-be sticking force)."""
    g = preset_gait("shifted-circle", 8.0)
    dyn = BodyDynamics(robot, g)
    opts = HybridOptions()
    for t in np.linspace(0, g.period, 40):
        y = initial_state(robot, g, t)
        lam = dyn.evaluate(t, y, (0, 0, 0))[1]
        over = np.abs(lam) > robot.friction_bounds * 1.01
        if over.sum() == 1:
            mode, bad = select_mode(dyn, t, y, (0, 0, 0), opts)
            i = int(np.flatnonzero(over)[0])
            assert mode[i] == -np.sign(lam[i]) and bad < 1e-9
            return
    pytest.fail("no state with exactly one wheel over its bound found")


def test_bad_initial_state_is_refused(robot):
    g = preset_gait("shifted-circle", 2.0)
    with pytest.raises(ValueError, match="finite"):
        simulate(robot, g, 0, 1, np.array([0, 0, 0, math.nan, 0, 0]))


def test_failure_reports_time_state_and_mode(robot):
    """A failing integration raises with t, state and mode; never a silent NaN."""
    g = preset_gait("shifted-circle", 10.0)
    opts = HybridOptions(max_events_per_period=0)  # the Zeno guard trips at the first event
    with pytest.raises(HybridSimulationError, match="chattering") as info:
        simulate(robot, g, 0, g.period, initial_state(robot, g), options=opts)
    assert info.value.t > 0 and len(info.value.y) == 6 and len(info.value.mode) == 3
    err = HybridSimulationError("boom", 1.25, np.zeros(6), (1, 0, 0))
    assert "t = 1.25" in str(err) and "(1, 0, 0)" in str(err)
