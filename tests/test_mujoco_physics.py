"""Physics the MuJoCo model must honour (Sections 2-4): Coulomb lateral friction (stick below
mu_i N_i, slide at the bound), free rolling along the link, N_i = m_i g, the paper's joint signs,
servo tracking, the initial condition, and agreement with the analytic engine."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.kinematics import kinematic_body_velocity, kinematic_period_motion
from analytic.metrics import cycle_metrics
from snake_mj.mujoco_engine.model import WHEELS, SnakeIndex, build_model, wheel_contact_forces
from snake_mj.mujoco_engine.sim import Runner, periodic, simulate

ROBOT = RobotParams()
UNEVEN = RobotParams(h=0.15, l=0.1, m0=0.3, m1=0.12, m2=0.2, mu0=0.15, mu1=0.25, mu2=0.3)
# Front-back symmetric (m1 = m2, mu1 = mu2): a sideways slide is then a pure translation.
SYMMETRIC = RobotParams(h=0.15, l=0.1, m0=0.3, m1=0.12, m2=0.12, mu0=0.15, mu1=0.3, mu2=0.3)


def _straight_robot(robot: RobotParams, vx: float = 0.0, vy: float = 0.0):
    """A straight robot (phi = 0) held by its servos, resting on its wheels, moving at (vx, vy)."""
    model = build_model(robot)
    data = mujoco.MjData(model)
    ix = SnakeIndex.of(model)
    for _ in range(400):  # settle onto the contacts
        mujoco.mj_step(model, data)
    data.qvel[ix.q_dof[0]], data.qvel[ix.q_dof[1]] = vx, vy
    data.qvel[ix.spin_dof] = vx / ix.wheel_radius  # rolling along x (all links along x)
    return model, data, ix


def test_free_rolling_along_the_link():
    """Pushed along its links, the robot coasts: no longitudinal friction, no lateral drift."""
    model, data, ix = _straight_robot(ROBOT, vx=0.2)
    for _ in range(2500):  # 0.5 s
        mujoco.mj_step(model, data)
    assert data.qvel[ix.q_dof[0]] == pytest.approx(0.2, rel=1e-6)
    assert abs(data.qvel[ix.q_dof[1]]) < 1e-9


def test_coulomb_sliding_at_the_bound():
    """Pushed sideways, every wheel slides at |lambda_i| = mu_i N_i: deceleration sum(mu_i m_i) g / M."""
    robot = SYMMETRIC
    model, data, ix = _straight_robot(robot, vy=0.1)
    steps = 100
    for _ in range(steps):
        mujoco.mj_step(model, data)
    t = steps * model.opt.timestep
    decel = float(robot.friction_bounds.sum() / robot.masses.sum())
    assert data.qvel[ix.q_dof[1]] == pytest.approx(0.1 - decel * t, rel=1e-3)
    assert abs(data.qvel[ix.q_dof[2]]) < 1e-9  # no yaw: pure translation
    f = wheel_contact_forces(model, data)
    np.testing.assert_allclose(np.abs(f[:, 1]), robot.friction_bounds, rtol=1e-3)
    assert np.all(f[:, 1] < 0)  # opposing the slip


def test_no_lateral_slip_below_the_bound():
    """A lateral push below sum(mu_i N_i) is held by static friction: the robot does not move."""
    model, data, ix = _straight_robot(ROBOT)
    push = 0.5 * ROBOT.friction_bounds.sum()
    data.xfrc_applied[model.body("link0").id, 1] = push
    for _ in range(2000):
        mujoco.mj_step(model, data)
    assert abs(data.qvel[ix.q_dof[1]]) < 1e-9
    assert abs(data.qpos[ix.q_qpos[1]]) < 1e-7
    f = wheel_contact_forces(model, data)
    assert f[:, 1].sum() == pytest.approx(-push, rel=1e-6)
    assert np.all(np.abs(f[:, 1]) <= ROBOT.friction_bounds * (1 + 1e-9))


@pytest.mark.parametrize("robot", [ROBOT, UNEVEN])
def test_normal_forces_equal_link_weights_in_any_shape(robot):
    """N_i = m_i g on every wheel (mj_contactForce), for arbitrary static shapes (Section 4)."""
    model = build_model(robot)
    data = mujoco.MjData(model)
    ix = SnakeIndex.of(model)
    for phi in ((0.0, 0.0), (1.0, -0.4), (-1.2, 1.3), (2.0, 2.0)):
        mujoco.mj_resetData(model, data)
        data.qpos[ix.q_qpos[3:]] = phi
        data.ctrl[ix.ctrl_pos] = phi
        for _ in range(500):
            mujoco.mj_step(model, data)
        f = wheel_contact_forces(model, data)
        np.testing.assert_allclose(f[:, 2], robot.normal_forces, rtol=1e-9)
        # The sensors report the same forces.
        sens = np.array([data.sensordata[a + 1:a + 4] for a in ix.force_adr])
        np.testing.assert_allclose(sens, f, atol=1e-9)


def test_normal_forces_constant_while_sliding():
    """N_i = m_i g at every step of a gait in which every wheel slips (omega = 10): no contact bounce."""
    runner = Runner(UNEVEN, preset_gait("shifted-circle", 10.0))
    raw, _, _ = runner.run(runner.initial_state(), None, 0, runner.n)
    traj = runner.trajectory(raw)
    assert traj.slipping[:, 0].mean() > 0.9 and traj.slipping[:, 1].any()
    np.testing.assert_allclose(raw.force[:, :, 2], np.broadcast_to(UNEVEN.normal_forces, (len(raw.k), 3)),
                               rtol=1e-9)


def test_stick_and_slip_in_a_gait():
    """omega = 3.6 (Section 5.1): wheel 0 alternates stick/slip at |lambda_0| = mu_0 N_0, the side
    wheels stick; slipping friction opposes the slip velocity, sticking wheels do not creep."""
    traj = simulate(ROBOT, preset_gait("shifted-circle", 3.6), 2.0)
    n = traj.info["steps_per_period"]
    lam, v, s = traj.lam[n:], traj.slip_velocity[n:], traj.friction_at_bound[n:]
    bound, lw = ROBOT.friction_bounds, ROBOT.l * 3.6
    assert s[:, 0].any() and not s[:, 1:].any()
    np.testing.assert_allclose(np.abs(lam[s[:, 0], 0]), bound[0], rtol=1e-3)
    assert np.all(np.abs(lam[~s]) < bound[np.nonzero(~s)[1]])
    moving = s[:, 0] & (np.abs(v[:, 0]) > 1e-3 * lw)
    assert np.all(np.sign(lam[moving, 0]) == -np.sign(v[moving, 0]))
    assert np.abs(v[:, 1:]).max() < 1e-3 * lw


def test_no_slip_at_low_frequency():
    """omega = 2: no wheel slips (Fig. 5c), lateral velocities stay at the O(dt) discretisation level."""
    res = periodic(ROBOT, preset_gait("shifted-circle", 2.0))
    traj = res.trajectory
    assert not traj.slipping.any()
    assert np.abs(traj.slip_velocity).max() < 5e-4 * ROBOT.l * 2.0
    assert np.all(np.abs(traj.lam) < ROBOT.friction_bounds)


def test_joint_torque_sign_convention():
    """tau_i is conjugate to phi_i: a positive phi1 step needs tau1 > 0 and turns link 1 clockwise."""
    model = build_model(ROBOT)
    data = mujoco.MjData(model)
    ix = SnakeIndex.of(model)
    data.ctrl[ix.ctrl_pos[0]] = 0.05
    mujoco.mj_step(model, data)
    assert data.sensor("tau1").data[0] > 0
    for _ in range(200):
        mujoco.mj_step(model, data)
    phi1 = data.qpos[ix.q_qpos[3]]
    assert phi1 > 0.01
    mujoco.mj_kinematics(model, data)
    psi1 = math.atan2(data.body("link1").xmat[3], data.body("link1").xmat[0])
    assert psi1 == pytest.approx(data.qpos[ix.q_qpos[2]] - phi1, abs=1e-12)


def test_servo_tracking_at_omega_10():
    """The servos keep |phi_i - phi_i(t)| < 1e-3 rad over the whole shifted-circle gait at omega = 10."""
    gait = preset_gait("shifted-circle", 10.0)
    traj = simulate(ROBOT, gait, 3.0)
    err = np.abs(traj.q[:, 3:] - gait.shape(traj.t)[0].T).max()
    assert err < 1e-3
    assert err < 1e-5  # what the stiff servos actually achieve (measured ~2e-6)


def test_initial_condition_matches_analytic():
    """q_b(0) = 0, qdot_b(0) from the no-slip constraints (Eq. 6), shape from the gait at t = 0."""
    gait = preset_gait("ellipse", 4.8)
    traj = simulate(ROBOT, gait, 0.01)
    qs, qds, _ = gait.shape(0.0)
    np.testing.assert_allclose(traj.q[0], np.r_[0, 0, 0, qs], atol=1e-15)
    np.testing.assert_allclose(traj.qd[0, :3], kinematic_body_velocity(np.r_[0, 0, 0, qs], qds, ROBOT),
                               atol=1e-15)
    np.testing.assert_allclose(traj.qd[0, 3:], qds, atol=1e-15)


def test_periodic_result_contract():
    """periodic() measures exactly one period [kT, (k+1)T]; cycle_metrics reproduces its metrics but slip % (its
    flags give the motion count, slip_percent_common; the result's slip % is analytic.slip_estimate's)."""
    gait = preset_gait("shifted-circle", 6.0)
    res = periodic(ROBOT, gait)
    traj = res.trajectory
    assert res.engine == traj.engine == "mujoco" and res.converged
    assert traj.t[0] == pytest.approx((res.periods - 1) * gait.period, rel=1e-14)
    assert traj.t[-1] - traj.t[0] == pytest.approx(gait.period, rel=1e-12)
    m = cycle_metrics(traj, traj.t[0], ROBOT.l)
    assert dataclasses.replace(m, slip_percent=res.metrics.slip_percent) == res.metrics
    assert list(m.slip_percent) == res.info["slip_percent_common"]
    assert res.info["residual"] < res.info["tol"]
    assert len(res.info["history"]) == res.periods
    assert traj.tau.shape == (len(traj.t), 2)


def test_low_frequency_matches_kinematic_motion():
    """omega = 1, no slip: Delta d equals the no-slip kinematic net motion (Eq. 6), 0.5118 l."""
    gait = preset_gait("shifted-circle", 1.0)
    res = periodic(ROBOT, gait)
    dq = kinematic_period_motion(ROBOT, gait)
    assert res.metrics.delta_d_over_l == pytest.approx(math.hypot(dq[0], dq[1]) / ROBOT.l, rel=1e-3)
    assert res.metrics.slip_percent == (0.0, 0.0, 0.0)


def test_agrees_with_analytic_where_wheel_0_slips():
    """omega = 3.6: Delta d within 1%, Delta theta within 3%; slip % within 0.1 point of the hybrid model's exact
    slip % (measured 0.01), its motion count (slip_percent_common) within 0.1 point of the hybrid model's at the
    same floor (measured 6e-5) and its friction-at-the-cone count within 0.3 point of the exact one (0.06)."""
    from analytic.metrics import common_slip_percent
    from analytic.periodic import periodic_solution

    gait = preset_gait("shifted-circle", 3.6)
    rm, ra = periodic(ROBOT, gait), periodic_solution(ROBOT, gait)
    mj, an = rm.metrics, ra.metrics
    assert mj.delta_d_over_l == pytest.approx(an.delta_d_over_l, rel=0.01)
    assert mj.delta_theta == pytest.approx(an.delta_theta, rel=0.03)
    np.testing.assert_allclose(mj.slip_percent, an.slip_percent, atol=0.1)
    np.testing.assert_allclose(rm.info["slip_percent_common"], common_slip_percent(ra, ROBOT.length_scale), atol=0.1)
    np.testing.assert_allclose(rm.info["slip_percent_force"], an.slip_percent, atol=0.3)


@pytest.mark.slow
@pytest.mark.parametrize("name,omega", [("shifted-circle", 2.0), ("shifted-circle", 6.0),
                                        ("shifted-circle", 10.0), ("ellipse", 4.8)])
def test_agrees_with_analytic(name, omega):
    """Delta d within 1% (no slip) / 3% (slip) and slip % within 0.5 point of the hybrid model's exact slip %
    (measured <= 0.16, the ellipse)."""
    from analytic.periodic import periodic_solution

    gait = preset_gait(name, omega)
    ra = periodic_solution(ROBOT, gait)
    mj, an = periodic(ROBOT, gait).metrics, ra.metrics
    rel = 0.01 if max(an.slip_percent) == 0 else 0.03
    assert mj.delta_d_over_l == pytest.approx(an.delta_d_over_l, rel=rel)
    np.testing.assert_allclose(mj.slip_percent, an.slip_percent, atol=0.5)


def test_wheel_names_cover_all_contacts():
    """Exactly one contact per wheel, all between a wheel and the floor."""
    model = build_model(ROBOT)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    names = sorted(model.geom(int(c.geom[1])).name for c in data.contact[:data.ncon])
    assert names == list(WHEELS)


@pytest.mark.parametrize("name,omega", [("shifted-circle", 3.6), ("ellipse", 4.8), ("circle", 4.0)])
def test_a_wheel_moving_above_the_common_floor_has_its_friction_at_the_cone(name, omega):
    """Slip as motion is MuJoCo's slip %: the common floor (3e-3 l omega) must sit above its contacts' creep, so a
    wheel that moves faster than the floor has its friction force on the Coulomb cone at every such step (Eq. 19);
    sticking wheels creep at up to 1.3e-3 l omega (the ellipse). A floor below the creep would count the circle
    gait's sticking wheels below its onset as slipping."""
    from analytic.metrics import COMMON_SLIP_FLOOR

    traj = periodic(ROBOT, preset_gait(name, omega)).trajectory
    assert np.all(traj.friction_at_bound[traj.slipping])
    inside = ~traj.friction_at_bound
    assert np.abs(traj.slip_velocity[inside]).max() < 0.5 * COMMON_SLIP_FLOOR * ROBOT.l * omega
