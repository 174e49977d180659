"""The circle gait (alpha = 0, beta1 = beta2 = 0.3 pi; paper Figs. 3-4): all-stick singular crossings.

The gait crosses the singular line phi1 = phi2 at omega t = pi/4 and 5 pi/4 with phi1dot = -phi2dot
(Eq. 8), so the no-slip body velocity (Eq. 6) and - on the exact no-slip motion - the constraint
forces stay finite. The hybrid model integrates the all-stick mode on the constraint manifold and
takes the forces' limit at the crossing (analytic.physics.evaluate_mode; docs/design.md, "The
circle gait"). Each test names the physics it checks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from analytic import physics
from analytic.dynamics import no_slip_forces
from analytic.gaits import preset_gait
from analytic.hybrid import HybridOptions, initial_state, simulate
from analytic.kinematics import det_wb, kinematic_period_motion, no_slip_force_ratio
from analytic.poincare import periodic_fixed_point
from analytic.robot import ChainParams, RobotParams

ROBOT = RobotParams()
OPT = HybridOptions().as_array()
ALL = np.zeros(3, np.int64)


def _eval(gait, t, y=None, mode=ALL, robot=ROBOT):
    geo, gp = physics.pack_chain(robot), physics.pack_gait(gait)
    work, out = physics.make_work(geo), physics.output_buffer(geo)
    y = np.zeros(6) if y is None else np.asarray(y, dtype=float)
    ok = physics.evaluate_mode(geo, gp, OPT, float(t), y, np.asarray(mode, np.int64), out, work)
    return ok, out.copy(), work[0][physics.ROW_VBODY, :3].copy()


def test_all_stick_forces_at_the_singular_instant_are_the_limit_of_the_exact_no_slip_forces():
    """At t_c = pi / (4 omega) det W_b = 0; the all-stick forces there are the limit of the exact no-slip
    forces (Eq. 6 velocity, Eq. 16 forces; analytic.dynamics, an independent path) from both sides,
    and the body velocity is Eq. 6's finite limit. A division by det W_b at the instant gives inf/NaN."""
    g = preset_gait("circle", 1.0)
    tc = math.pi / 4
    assert abs(det_wb(*g.shape(tc)[0], ROBOT)) < 1e-15
    ok, out, vb = _eval(g, tc)
    assert ok
    lam_c = out[1, :3]
    side = no_slip_forces(ROBOT, g, tc + np.array([-1e-3, 1e-3]))[0]
    np.testing.assert_allclose(lam_c, side.mean(axis=0), atol=1e-7)
    assert 0.005 < np.abs(lam_c).max() < 0.01  # ~ 0.008 N: finite, as the Fig. 4 finding says
    qs, qds, _ = g.shape(tc - 1e-4)
    from analytic.kinematics import kinematic_body_velocity

    v_side = kinematic_body_velocity(np.r_[0.0, 0.0, 0.0, qs], qds, ROBOT)
    np.testing.assert_allclose(vb, v_side, atol=2e-4 * np.abs(v_side).max())
    assert np.all(np.isfinite(vb))


def test_all_stick_mode_uses_the_manifold_velocity_not_the_state_velocity():
    """Three sticking wheels pin the body velocity (Eq. 6): the mode's dynamics cannot depend on the
    state's velocity, so drift off W qdot = 0 cannot feed into the forces (it did: 1e21 at the crossing)."""
    g = preset_gait("circle", 2.0)
    t = math.pi / 8 - 1e-6  # inside the singular band
    y0 = initial_state(ROBOT, g)
    _, a, va = _eval(g, t, np.r_[0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    _, b, vb = _eval(g, t, np.r_[0.1, -0.2, 0.3, y0[3] + 1e-3, y0[4] - 2e-3, y0[5] + 0.5])
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-14)
    np.testing.assert_allclose(va, vb, rtol=0, atol=1e-15)


def test_ellipse_crossing_breaks_eq8_and_gets_no_limit():
    """The ellipse crosses phi1 = phi2 with phi1dot != -phi2dot: the no-slip velocity is unbounded there
    (Eq. 6-8), so nothing may be interpolated across it - its all-stick forces must grow without bound."""
    g = preset_gait("ellipse", 1.0)
    geo, gp = physics.pack_chain(ROBOT), physics.pack_gait(g)
    work = physics.make_work(geo)
    # phi1 = phi2: 0.25 sin = 0.3 cos -> t = atan(1.2)
    tc = math.atan(1.2)
    ok, _, _ = physics.locate_crossing(geo, gp, OPT, tc + 1e-5, ALL, work)
    assert not ok
    f = [np.abs(_eval(g, tc + d)[1][1, :3]).max() for d in (1e-2, 1e-3, 1e-4)]
    assert f[1] > 50 * f[0] and f[2] > 50 * f[1]  # ~ 1/det^2
    with pytest.raises(Exception, match="unbounded"):
        no_slip_force_ratio(ROBOT, g)
    gc = preset_gait("circle", 1.0)
    ok, tcc, _ = physics.locate_crossing(geo, physics.pack_gait(gc), OPT, math.pi / 4 + 1e-5, ALL, work)
    assert ok and abs(tcc - math.pi / 4) < 1e-13


@pytest.mark.parametrize("kernel", ["fast", "reference"])
@pytest.mark.parametrize("omega", [1.0, 2.0, 4.0])
def test_circle_gait_below_onset_is_the_exact_no_slip_orbit(omega, kernel):
    """Below its slip onset the circle gait's periodic orbit is all-stick: converged, no slip, the
    recorded period within the Coulomb law, and Delta d / l the time-invariant value of Eq. 6 alone
    (kinematic_period_motion), the same at every omega. Both drivers."""
    g = preset_gait("circle", omega)
    res = periodic_fixed_point(ROBOT, g, kernel=kernel)
    assert res.converged, res.info.get("reason")
    assert res.info["method"] == "exact-all-stick"
    assert res.metrics.slip_percent == (0.0, 0.0, 0.0)
    assert res.info["coulomb_violation"] < 1e-9
    kin = kinematic_period_motion(ROBOT, g)
    assert res.metrics.delta_d_over_l == pytest.approx(math.hypot(*kin[:2]) / ROBOT.l, abs=1e-9)
    assert res.metrics.delta_d_over_l == pytest.approx(5.1543250998, abs=1e-9)
    assert abs(res.metrics.delta_theta) < 1e-10  # the reflection + half-period symmetry: straight line
    lam = np.abs(res.trajectory.lam).max(axis=0) / ROBOT.friction_bounds
    assert np.all(np.isfinite(lam)) and lam.max() < 1.0


def test_circle_slip_onset_is_where_the_no_slip_forces_reach_the_coulomb_bound():
    """Appendix A: on the no-slip orbit Lambda scales as omega^2, so the orbit stays Coulomb-consistent up
    to omega* = omega / sqrt(max |lambda_i| / mu_i N_i). Just below omega* the hybrid orbit is all-stick,
    just above it a wheel slips (the onset the hybrid model finds is the one the scaling predicts)."""
    r1, _, i1 = no_slip_force_ratio(ROBOT, preset_gait("circle", 1.0))
    r2, _, i2 = no_slip_force_ratio(ROBOT, preset_gait("circle", 2.0))
    assert r2 == pytest.approx(4 * r1, rel=1e-9) and i1 == i2 == 1
    w_star = 1.0 / math.sqrt(r1)
    assert w_star == pytest.approx(5.5823, abs=1e-3)
    below = periodic_fixed_point(ROBOT, preset_gait("circle", w_star * (1 - 1e-4)))
    above = periodic_fixed_point(ROBOT, preset_gait("circle", w_star * (1 + 1e-3)))
    assert below.converged and below.metrics.slip_percent == (0.0, 0.0, 0.0)
    assert above.converged and max(above.metrics.slip_percent) > 0.0
    assert above.metrics.slip_percent[i1] > 0.0


@pytest.mark.parametrize("omega", [6.5, 8.0])
def test_circle_gait_above_onset_drivers_agree_and_obey_coulomb(omega):
    """Above the onset (stick-slip through the crossings) both drivers reach the same orbit, within the
    friction law, with zero net rotation (the gait's reflection + half-period symmetry)."""
    g = preset_gait("circle", omega)
    fast = periodic_fixed_point(ROBOT, g, kernel="fast")
    ref = periodic_fixed_point(ROBOT, g, kernel="reference")
    for r in (fast, ref):
        assert r.converged and r.info["coulomb_violation"] < 1e-9
        assert abs(r.metrics.delta_theta) < 1e-9
    assert fast.metrics.delta_d_over_l == pytest.approx(ref.metrics.delta_d_over_l, abs=1e-7)
    np.testing.assert_allclose(fast.metrics.slip_percent, ref.metrics.slip_percent, atol=1e-5)
    assert max(fast.metrics.slip_percent) > 10.0


def test_forced_stick_set_of_a_longer_chain_pins_the_body_velocity():
    """In a chain of N > 3 links any three sticking wheels with independent rows pin the body velocity
    as the all-stick mode does for N = 3: on the manifold those wheels have v_i = 0 whatever the state."""
    from analytic.gaits import wave_gait

    robot = ChainParams.uniform(4)
    g = wave_gait(3, 0.4, 1.0, 2.0)
    mode = np.array([0, 0, 1, 0], np.int64)
    _, out, vb = _eval(g, 0.3, np.r_[0.0, 0.0, 0.2, 0.05, -0.04, 0.7], mode=mode, robot=robot)
    stick = mode == 0
    assert np.abs(out[2, :4][stick]).max() < 1e-14
    assert abs(out[2, 2]) > 1e-6  # the slipping wheel does move laterally


def test_hybrid_run_through_the_crossing_stays_on_the_manifold():
    """Over one period of the all-stick circle gait the recorded lateral velocities of the sticking
    wheels stay zero and the forces finite at every sample, through both singular crossings."""
    g = preset_gait("circle", 4.0)
    run = simulate(ROBOT, g, 0.0, g.period, initial_state(ROBOT, g), (0, 0, 0))
    tr = run.trajectory
    assert not run.events
    assert np.all(np.isfinite(tr.lam)) and np.abs(tr.slip_velocity).max() < 1e-12
    assert np.abs(tr.lam).max() < ROBOT.friction_bounds.min()


def test_all_stick_cannot_be_entered_off_the_manifold_at_a_crossing():
    """At a singular crossing with Eq. 8, any velocity V_c + s n (n the null direction of W_b) leaves all
    three wheels at rest. With constant normal forces friction has no impulses, so all-stick - which
    pins the velocity to V_c - is open only for s = 0: off the manifold a wheel must slip."""
    from analytic.body_dynamics import BodyDynamics
    from analytic.hybrid import select_mode

    g = preset_gait("circle", 1.0)
    tc = math.pi / 4
    _, out, vc = _eval(g, tc)
    d = BodyDynamics(ROBOT, g)
    wb = d.constraint_rows(tc, np.zeros(6))[0]
    n = np.linalg.svd(wb)[2][-1]
    y_on = np.r_[0.0, 0.0, 0.0, vc]
    y_off = np.r_[0.0, 0.0, 0.0, vc + 0.05 * ROBOT.l * n]
    assert np.abs(d.evaluate(tc, y_off, (1, 1, 1))[2]).max() < 1e-12  # all three at rest off the manifold too
    assert select_mode(d, tc, y_on, (0, 0, 0), HybridOptions())[0] == (0, 0, 0)
    mode, bad = select_mode(d, tc, y_off, (0, 0, 0), HybridOptions())
    assert mode != (0, 0, 0) and bad <= HybridOptions().consistency_tol


@pytest.mark.parametrize("kernel", ["fast", "reference"])
def test_circle_gait_at_omega_6_converges_without_a_jump_into_all_stick(kernel):
    """omega = 6 stopped with "no Coulomb-consistent mode" at the crossing t = T / 8 (issue 12). On the
    manifold with the no-impulse rule both drivers converge; at each crossing two sticking wheels force
    the third to rest and the selected mode lets wheels slip (no all-stick entry off the manifold)."""
    g = preset_gait("circle", 6.0)
    res = periodic_fixed_point(ROBOT, g, kernel=kernel)
    assert res.converged and res.info["coulomb_violation"] < 1e-9
    assert res.metrics.delta_d_over_l == pytest.approx(4.4209, abs=2e-4)
    assert res.metrics.slip_percent[1] > 99.0
    T = g.period
    at_crossing = [e for e in res.trajectory.info["events"] if min(abs(e["t"] / T - c) for c in (0.125, 0.625)) < 1e-9]
    assert len(at_crossing) == 2
    assert all(list(e["to"]).count(0) < 3 for e in at_crossing)


def test_reflection_symmetry_of_gaits():
    """S (mirror reflection + half-period shift) is a symmetry of the circle and the ellipse (phi(t + T/2)
    = -phi(t)), not of the shifted circle (offsets alpha != 0)."""
    from analytic.poincare import reflection_symmetric

    assert reflection_symmetric(preset_gait("circle", 3.0)) and reflection_symmetric(preset_gait("ellipse", 3.0))
    assert not reflection_symmetric(preset_gait("shifted-circle", 3.0))


def test_mirror_image_of_a_symmetric_orbit_is_itself_and_orbits_json_is_checked():
    """An S-symmetric orbit maps to itself under S (mirror of the half-period state = the section state):
    the circle gait's orbits move straight (Delta theta = 0). `snake orbits --json` lists each orbit with
    the periodic --json keys, its basin share (fractions of the starts, summing to <= 1) and the branch
    `snake periodic` returns."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "snake_mj.cli.main", "orbits", "--gait", "circle", "--omega", "6.5",
                          "--starts", "3", "--json"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["starts"] == 3 and data["symmetric_gait"] is True and data["orbits"]
    keys = {"delta_d_over_l", "slip_percent", "floquet", "stable", "converged", "basin", "branch", "symmetric"}
    for o in data["orbits"]:
        assert keys <= set(o) and o["converged"] and o["coulomb_violation"] < 1e-9
    assert sum(o["basin"] for o in data["orbits"]) <= 1.0 + 1e-12
    periodic = [o for o in data["orbits"] if o["branch"] == "periodic"]
    assert len(periodic) == 1 and periodic[0]["symmetric"] is True
    assert abs(periodic[0]["delta_theta"]) < 1e-9
    assert periodic[0]["delta_d_over_l"] == pytest.approx(3.5438807, abs=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("omega", [2.0, 7.0, 8.0, 9.0])
def test_circle_gait_cross_validates_against_mujoco(omega):
    """Both engines on the circle gait, below its slip onset (2 rad/s: the exact no-slip orbit, which MuJoCo's
    soft contacts follow with some slip near the singular crossing - issue 12, item 3) and above it (7, 8, and 9,
    where a fast-sliding wheel used to lift off through the main solver's normal-force inflation at impratio
    1e-4): Delta d within 0.3 % (the agreement of the other gaits); above onset also each wheel's slip % within 1.5
    points of the hybrid model's exact slip % or null with slip_unresolved's reason, MuJoCo's motion count against
    the hybrid model's at the same (common) floor (measured <= 0.77) and its friction-at-the-cone count against the
    exact slip % (measured <= 0.50)."""
    from snake_mj.studies.engines import run_periodic

    a = run_periodic("analytic", RobotParams(), preset_gait("circle", omega))
    m = run_periodic("mujoco", RobotParams(), preset_gait("circle", omega))
    assert a.converged and m.converged
    assert m.metrics.delta_d_over_l == pytest.approx(a.metrics.delta_d_over_l, rel=3e-3)
    if omega > 5.6:
        for x, y, why in zip(a.metrics.slip_percent, m.metrics.slip_percent, m.info["slip_unresolved"]):
            assert (y is None and why) or abs(x - y) < 1.5
        assert max(abs(x - y) for x, y in zip(a.info["slip_percent_common"], m.info["slip_percent_common"])) < 1.5
        assert max(abs(x - y) for x, y in zip(a.metrics.slip_percent, m.info["slip_percent_force"])) < 1.5
    else:
        assert max(a.metrics.slip_percent) == 0.0
