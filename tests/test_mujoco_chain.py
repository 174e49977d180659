"""The MuJoCo engine for wheeled chains of N links (snake_mj.mujoco_engine.chain_model): the MjSpec builder reproduces
models/snake.xml for N = 3, and chains of N = 2 .. 8 honour the paper's physics (Sections 2-4): the
geometry of analytic.robot.link_geometry, N_i = m_i g, free rolling, Coulomb sliding, servo tracking,
the work-energy balance, and agreement with the hybrid model."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.gaits import wave_gait
from analytic.kinematics import link_centres, link_headings, wheel_positions
from analytic.robot import ChainParams, LinkParams, spatial_order
from snake_mj.mujoco_engine.chain_model import link_names, wheel_names
from snake_mj.mujoco_engine.model import (
    MODEL_PATH,
    ModelOptions,
    SnakeIndex,
    build_model,
    joint_inertias,
    wheel_contact_forces,
)
from snake_mj.mujoco_engine.sim import Runner, SimOptions, periodic, simulate

#: Non-uniform chains: different lengths, masses, mus, a given inertia and offset wheel axles.
CHAINS = {
    2: ChainParams((LinkParams(0.1, 0.2, 0.2, axle=0.03), LinkParams(0.12, 0.15, 0.3))),
    4: ChainParams((LinkParams(0.1, 0.2, 0.2, axle=0.02), LinkParams(0.09, 0.15, 0.25),
                    LinkParams(0.11, 0.17, 0.2, axle=-0.03), LinkParams(0.1, 0.12, 0.3, inertia=8e-4))),
    5: ChainParams((LinkParams(0.08, 0.1, 0.2), LinkParams(0.1, 0.17, 0.15, axle=0.05), LinkParams(0.1, 0.17, 0.2),
                    LinkParams(0.12, 0.2, 0.25, axle=-0.04), LinkParams(0.1, 0.14, 0.3))),
}
#: A three-link ChainParams beyond RobotParams: unequal side links, offset axles.
CHAIN3 = ChainParams((LinkParams(0.1, 0.17, 0.2, axle=0.03), LinkParams(0.12, 0.2, 0.25, axle=0.05),
                      LinkParams(0.08, 0.15, 0.3, axle=-0.02)))


#: Wave-gait frequencies at which wheels of CHAINS[n] both stick and slip.
OMEGA = {2: 12.0, 4: 6.0, 5: 6.0}


def _wave(n_links: int, omega: float, beta: float = 0.8):
    """phi_j = beta sin(omega t - (j - 1) pi / 2)."""
    return wave_gait(n_links - 1, beta, math.pi / 2, omega)


def _settled(robot, phi=None, steps: int = 400):
    """The chain at rest in shape ``phi`` (held by its servos) after settling onto its wheels."""
    model = build_model(robot)
    data = mujoco.MjData(model)
    ix = SnakeIndex.of(model)
    if phi is not None:
        data.qpos[ix.q_qpos[3:]] = phi
        data.ctrl[ix.ctrl_pos] = phi
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return model, data, ix


@pytest.mark.parametrize("n", [2, 4, 5, 8])
def test_chain_compiles_with_indexed_names_and_the_files_settings(n):
    """An N-link chain has snake.xml's options and per-link elements named by index: N wheels, pairs
    and force sensors, N - 1 joints with two servos and a torque sensor each; hinges ahead of the body
    link turn about -z, behind it about +z (heading(next towards tail) = heading(previous) + phi_j)."""
    model = build_model(ChainParams.uniform(n))
    ref = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    assert model.nq == model.nv == 3 * n + 2  # x, y, theta, N - 1 phi, N lifts, N spins
    assert (model.npair, model.nu, model.nsensor) == (n, 2 * (n - 1), 2 * n - 1)
    for attr in ("integrator", "cone", "impratio", "iterations", "tolerance", "noslip_iterations",
                 "noslip_tolerance", "gravity"):
        np.testing.assert_array_equal(getattr(model.opt, attr), getattr(ref.opt, attr), err_msg=attr)
    np.testing.assert_array_equal(model.pair_solref, np.repeat(ref.pair_solref[:1], n, axis=0))
    np.testing.assert_array_equal(model.pair_solreffriction, np.repeat(ref.pair_solreffriction[:1], n, axis=0))
    ix = SnakeIndex.of(model)
    assert ix.n_links == n and len(ix.tau_adr) == n - 1
    b = spatial_order(n).index(0)
    for j in range(1, n):
        axis = model.joint(f"phi{j}").axis
        np.testing.assert_array_equal(axis, [0, 0, -1] if j <= b else [0, 0, 1])


@pytest.mark.parametrize("robot", [RobotParams(), RobotParams(h=0.15, l=0.1, m0=0.3, m1=0.12, m2=0.2, mu1=0.3),
                                   CHAIN3], ids=["paper", "uneven", "chain3"])
def test_three_link_builder_equals_the_xml(robot):
    """The MjSpec builder at N = 3 compiles to the file's model: every numeric array of the compiled
    models is identical (bodies, joints, inertias, gains, pairs, sensors, options, element order)."""
    xml, built = build_model(robot), build_model(robot, ModelOptions(rebuild=True))
    for name in dir(xml):
        a = getattr(xml, name)
        if isinstance(a, np.ndarray) and not name.startswith("_"):
            np.testing.assert_array_equal(getattr(built, name), a, err_msg=name)


def test_three_link_builder_gives_the_xml_trajectory():
    """Same dynamics, not only the same arrays: one period of the shifted circle at omega = 3.6 (wheel 0
    stick-slip) on the rebuilt model matches the file's run to 1e-9 in every recorded quantity."""
    gait = preset_gait("shifted-circle", 3.6)
    a = simulate(RobotParams(), gait, 1.0)
    b = simulate(RobotParams(), gait, 1.0, options=SimOptions(model=ModelOptions(rebuild=True)))
    for f in ("q", "qd", "lam", "slip_velocity", "tau"):
        np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=0, atol=1e-9, err_msg=f)
    assert np.array_equal(a.slipping, b.slipping)


@pytest.mark.parametrize("robot", list(CHAINS.values()) + [CHAIN3], ids=["N2", "N4", "N5", "N3"])
def test_geometry_matches_link_geometry(robot):
    """Wheels at w_i, links along psi_i of analytic.robot.link_geometry (Eq. 1 generalised, axles
    offset towards the head), and each link + wheel has m_i, I_i about the vertical and its centre
    of mass at the link centre r_i, for random q."""
    model = build_model(robot)
    data = mujoco.MjData(model)
    ix = SnakeIndex.of(model)
    n = robot.n_links
    rng = np.random.default_rng(1)
    for _ in range(4):
        q = np.r_[rng.uniform(-0.1, 0.1, 2), rng.uniform(-math.pi, math.pi), rng.uniform(-1.5, 1.5, n - 1)]
        data.qpos[ix.q_qpos] = q
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(data.xpos[ix.wheel_body, :2], wheel_positions(q, robot), atol=1e-12)
        psi = link_headings(q, robot)
        x_axes = data.xmat[ix.link_body].reshape(n, 3, 3)[:, :2, 0]
        np.testing.assert_allclose(x_axes, np.c_[np.cos(psi), np.sin(psi)], atol=1e-12)
        link, wheel = ix.link_body, ix.wheel_body
        m_l, m_w = model.body_mass[link], model.body_mass[wheel]
        centre = link_centres(q, robot)
        com = (m_l[:, None] * data.xipos[link, :2] + m_w[:, None] * data.xipos[wheel, :2]) / (m_l + m_w)[:, None]
        np.testing.assert_allclose(m_l + m_w, robot.masses, rtol=1e-12)
        np.testing.assert_allclose(com, centre, atol=1e-12)
        # Parallel axes about the link centre: rod and wheel at their own centres of mass.
        izz = (model.body_inertia[link, 2] + m_l * np.sum((data.xipos[link, :2] - centre) ** 2, axis=1)
               + model.body_inertia[wheel, 2] + m_w * np.sum((data.xipos[wheel, :2] - centre) ** 2, axis=1))
        np.testing.assert_allclose(izz, robot.inertias, rtol=1e-9)


@pytest.mark.parametrize("n", [2, 4, 5])
def test_chain_stands_on_its_wheels(n):
    """N_i = m_i g on every wheel (Section 4's assumption) in arbitrary static shapes, by mj_contactForce
    and by the wheel force sensors, with each wheel's friction inside its Coulomb disc."""
    robot = CHAINS[n]
    rng = np.random.default_rng(n)
    for phi in (np.zeros(n - 1), rng.uniform(-1.3, 1.3, n - 1)):
        model, data, ix = _settled(robot, phi, steps=500)
        f = wheel_contact_forces(model, data)
        np.testing.assert_allclose(f[:, 2], robot.normal_forces, rtol=1e-9)
        sens = np.array([data.sensordata[a + 1:a + 4] for a in ix.force_adr])
        np.testing.assert_allclose(sens, f, atol=1e-9)
        assert np.all(np.hypot(f[:, 0], f[:, 1]) <= robot.friction_bounds)


def test_servo_gains_scale_with_the_inertia_each_joint_swings():
    """kp_j, kv_j = (XML gain) J_j / J_ref, J_j the straight-chain inertia beyond joint j about it: the
    paper's side link gets the XML's gains, and the joint next to the body link of a long chain the most."""
    ref = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    kp0, kv0 = ref.actuator("phi1_servo").gainprm[0], ref.actuator("phi1_rate").gainprm[0]
    robot = RobotParams()
    np.testing.assert_allclose(joint_inertias(robot), 4 / 3 * robot.m1 * robot.l**2, rtol=1e-14)
    for n in (2, 4, 5, 8):
        chain = CHAINS.get(n, ChainParams.uniform(n))
        model = build_model(chain)
        ix = SnakeIndex.of(model)
        J = joint_inertias(chain)
        np.testing.assert_allclose(model.actuator_gainprm[ix.ctrl_pos, 0] / J, kp0 / joint_inertias(robot)[0])
        np.testing.assert_allclose(model.actuator_gainprm[ix.ctrl_vel, 0] / J, kv0 / joint_inertias(robot)[0])
    # Uniform chain of 4: joint 1 swings link 1 (4 m l^2/3), joint 2 links 2 and 3 (m l^2 (4/3 + 28/3)).
    np.testing.assert_allclose(joint_inertias(ChainParams.uniform(4)) / (0.17 * 0.01), [4 / 3, 32 / 3, 4 / 3])


@pytest.mark.parametrize("n", [2, 4, 5])
def test_straight_chain_rolls_freely_along_itself(n):
    """Pushed along its links, a straight chain coasts: no longitudinal friction (kinetic energy kept),
    no lateral drift, no yaw."""
    model, data, ix = _settled(CHAINS[n])
    data.qvel[ix.q_dof[0]] = 0.2
    data.qvel[ix.spin_dof] = 0.2 / ix.wheel_radius
    for _ in range(2500):  # 0.5 s
        mujoco.mj_step(model, data)
    assert data.qvel[ix.q_dof[0]] == pytest.approx(0.2, rel=1e-6)
    assert abs(data.qvel[ix.q_dof[1]]) < 1e-9 and abs(data.qvel[ix.q_dof[2]]) < 1e-9


@pytest.mark.parametrize("n", [2, 4, 5])
def test_straight_chain_slides_sideways_at_the_coulomb_bound(n):
    """Pushed sideways with equal mu, every wheel slides at |lambda_i| = mu m_i g against the slip, so each
    link decelerates at mu g and the chain translates without internal force or yaw, whatever its masses."""
    # Wheels at the link centres: an offset wheel's friction would also torque the chain.
    links = tuple(LinkParams(k.half_length, k.mass, 0.2) for k in CHAINS[n].links)
    robot = ChainParams(links)
    model, data, ix = _settled(robot)
    data.qvel[ix.q_dof[1]] = 0.1
    for _ in range(100):
        mujoco.mj_step(model, data)
    t = 100 * model.opt.timestep
    assert data.qvel[ix.q_dof[1]] == pytest.approx(0.1 - 0.2 * robot.g * t, rel=1e-3)
    assert abs(data.qvel[ix.q_dof[2]]) < 1e-9
    f = wheel_contact_forces(model, data)
    np.testing.assert_allclose(-f[:, 1], robot.friction_bounds, rtol=1e-3)


@pytest.mark.parametrize("n", [2, 4, 5])
def test_joints_track_a_wave_gait_and_friction_obeys_coulomb(n):
    """Two periods of a wave gait (wheels stick and slip): the servos hold every phi_j to within 1e-4 rad
    of the gait (measured 1e-5 at omega 6, 3.3e-5 at 12: the lag grows with beta omega^2), no MuJoCo
    warnings; the Trajectory has N wheels; sliding wheels sit at |lambda_i| = mu_i N_i, sticking ones
    inside it and nearly at rest: |v_i| < 3e-3 l omega (measured <= 1.7e-3; the three-link model's
    residual at the same wave amplitude, omega 6, is 1.2e-3, and shrinks only slowly with dt)."""
    robot, gait = CHAINS[n], _wave(n, OMEGA[n])
    traj = simulate(robot, gait, 2.0)
    assert traj.q.shape[1] == n + 2 and traj.lam.shape[1] == traj.slipping.shape[1] == n
    assert traj.tau.shape[1] == n - 1 and traj.info["warnings"] == {}
    assert np.abs(traj.q[:, 3:] - gait.shape(traj.t)[0].T).max() < 1e-4
    bound = np.broadcast_to(robot.friction_bounds, traj.lam.shape)
    s = traj.friction_at_bound
    assert s.any() and (~s).any()
    np.testing.assert_allclose(np.abs(traj.lam[s]), bound[s], rtol=1e-3)
    assert np.all(np.abs(traj.lam[~s]) < bound[~s])
    assert np.abs(traj.slip_velocity[~s]).max() < 3e-3 * robot.length_scale * gait.omega


@pytest.mark.parametrize("n", [2, 4, 5])
def test_servo_work_balances_friction_dissipation(n):
    """Periodic state: the kinetic energy repeats, so the servos' work over a period equals the energy the
    sliding wheels dissipate, sum_j int tau_j phidot_j dt = -sum_i int lambda_i v_i dt (measured within
    2 %; the gap is the residual velocity of sticking wheels)."""
    robot, gait = CHAINS[n], _wave(n, OMEGA[n])
    res = periodic(robot, gait)
    tr = res.trajectory
    dt = np.diff(tr.t)[:, None]
    work = float(np.sum(tr.tau[:-1] * tr.qd[1:, 3:] * dt))  # tau of step k acts at its end state
    loss = -float(np.sum(tr.lam[:-1] * tr.slip_velocity[:-1] * dt))
    assert work > 0 and loss == pytest.approx(work, rel=0.05)


def test_gait_must_match_the_chain():
    """A gait for the wrong number of joints fails with a message naming both counts."""
    with pytest.raises(ValueError, match="3 joints but the robot has 5 links"):
        Runner(ChainParams.uniform(5), wave_gait(3, 0.5, 1.0, 3.0))
    with pytest.raises(ValueError, match="2 joints but the robot has 4 links"):
        simulate(ChainParams.uniform(4), preset_gait("shifted-circle", 3.0), 1.0)
    with pytest.raises(TypeError, match="RobotParams or ChainParams"):
        build_model("snake")


def test_periodic_json_has_one_slip_entry_per_wheel():
    """periodic() on a chain reports slip_percent for each of its N wheels, and names them link{i}/wheel{i}."""
    res = periodic(CHAINS[4], _wave(4, 6.0))
    out = res.as_json()
    assert res.converged and len(out["slip_percent"]) == 4
    model = build_model(CHAINS[4])
    for name in link_names(4) + wheel_names(4):
        model.body(name)


#: (robot, gait, Delta d / l measured with mujoco 4.0.1: MuJoCo, hybrid model's transient engine).
AGREEMENT = {
    "N2-omega12": (CHAINS[2], _wave(2, 12.0), (1.85973, 1.86265)),                  # -0.16 %
    "N4-omega3": (ChainParams.uniform(4), _wave(4, 3.0), (5.55616, 5.55619)),      # -0.001 %
    "N4-omega6": (ChainParams.uniform(4), _wave(4, 6.0), (5.52425, 5.52212)),      # +0.04 %
    "N5-omega3": (ChainParams.uniform(5), _wave(5, 3.0, 0.5), (5.99373, 5.99411)),  # -0.006 %
}


@pytest.mark.slow
@pytest.mark.parametrize("case", AGREEMENT)
def test_chain_agrees_with_hybrid_model(case):
    """Wave gaits (lag pi/2) with stick-slip on chains of 2, 4, 5 links: Delta d / l within 0.5 % and Delta
    theta within 1e-3 rad of run_periodic("analytic", ...); each wheel's slip % within 3 points of the hybrid
    model's exact slip % or null with slip_unresolved's reason, its motion count (slip_percent_common) within 5
    points of the hybrid model's at the same floor, and MuJoCo's friction-at-the-cone count within 5 points of the
    hybrid model's exact slip % (measured <= 0.16 %, 0 rad, 3.75 points (N4 at 6 rad/s), 2.4 points)."""
    from snake_mj.studies.engines import run_periodic

    robot, gait, _ = AGREEMENT[case]
    an = run_periodic("analytic", robot, gait, method="transient")
    mj = periodic(robot, gait)
    assert an.converged and mj.converged
    a, m = an.metrics, mj.metrics
    assert m.delta_d_over_l == pytest.approx(a.delta_d_over_l, rel=5e-3)
    assert m.delta_theta == pytest.approx(a.delta_theta, abs=1e-3)
    for x, y, why in zip(a.slip_percent, m.slip_percent, mj.info["slip_unresolved"]):
        assert (y is None and why) or abs(x - y) <= 3.0
    np.testing.assert_allclose(mj.info["slip_percent_common"], an.info["slip_percent_common"], atol=5.0)
    np.testing.assert_allclose(mj.info["slip_percent_force"], a.slip_percent, atol=5.0)
