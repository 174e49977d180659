"""The MuJoCo prototype (snake_mj.mujoco_engine.prototype): every idealisation of the paper switchable on its own.

Checks: the ideal preset is today's model; a free chain at rest carries its weight as a rigid body on equal
springs; on wheel pairs with the centre of mass at the axle (ladder rung a) it moves as the ideal and hybrid
models do; the swing of N_i grows with the centre-of-mass height as the zero-moment point says; the servo torque
limit holds; bad combinations and CLI values are refused.
"""

from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.poincare import periodic_fixed_point
from analytic.robot import ChainParams, LinkParams
from snake_mj.cli.main import main
from snake_mj.mujoco_engine.model import build_model
from snake_mj.mujoco_engine.prototype import (
    FREE_CHAIN_IMPEDANCE,
    ModelLayout,
    PrototypeOptions,
    build_prototype_model,
)
from snake_mj.mujoco_engine.sim import Runner, SimOptions, normal_force_summary, periodic, simulate
from snake_mj.studies.engines import PeriodicPoint, run_periodic
from tests.conftest import cached_periodic

RUNG_A = PrototypeOptions(free_chain=True, track=0.08)
ARRAYS = ("body_pos", "body_ipos", "body_mass", "body_inertia", "pair_friction", "pair_solref", "actuator_gainprm",
          "actuator_biasprm", "jnt_type", "geom_size", "opt_timestep")


@pytest.mark.parametrize("robot", [RobotParams(), ChainParams.uniform(4)])
def test_ideal_preset_is_todays_model(robot):
    """PrototypeOptions.ideal() compiles to build_model's model in every array compared, bit for bit."""
    a, b = build_model(robot), build_prototype_model(robot, PrototypeOptions.ideal())
    for name in ARRAYS:
        name = name.replace("opt_", "")
        x, y = ((getattr(a.opt, name), getattr(b.opt, name)) if name == "timestep"
                else (getattr(a, name), getattr(b, name)))
        assert np.array_equal(x, y), name
    assert PrototypeOptions.ideal().is_ideal and not PrototypeOptions.prototype().is_ideal


def test_prototype_links_keep_mass_and_yaw_inertia():
    """Each link + its wheels keeps m_i, its centre of mass sits com_height above the axle at the link centre, and
    its inertia about the vertical through the centre is I_i (like-for-like with the hybrid model)."""
    robot = RobotParams(h=0.12, m0=0.2, m2=0.15)
    p = PrototypeOptions.prototype()
    m = build_prototype_model(robot, p)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    ix = ModelLayout.of(m)
    for i in range(3):
        bodies = [ix.link_body[i]] + [ix.wheel_body[k] for k in np.flatnonzero(ix.wheel_link == i)]
        mass = sum(m.body_mass[b] for b in bodies)
        com = sum(m.body_mass[b] * d.xipos[b] for b in bodies) / mass
        assert mass == pytest.approx(robot.masses[i], rel=1e-12)
        centre = d.xpos[ix.link_body[i]] + d.xmat[ix.link_body[i]].reshape(3, 3)[:, 0] * (
            0.0 if i == 0 else (robot.l if i == 1 else -robot.l))
        np.testing.assert_allclose(com, centre + [0, 0, p.com_height], atol=1e-12)
        izz = 0.0
        for b in bodies:  # body inertia (principal, aligned with the link frame here) + parallel axes
            izz += m.body_inertia[b][2] + m.body_mass[b] * np.sum((d.xipos[b] - centre)[:2] ** 2)
        assert izz == pytest.approx(robot.inertias[i], rel=1e-9)


@pytest.mark.parametrize("shape", [(0.0, 0.0), (0.8, -0.5)])
def test_static_load_of_a_free_chain_splits_as_on_equal_springs(shape):
    """At rest the wheels carry the weight (sum N_k = sum m_i g), split as a rigid body on equal linear springs:
    N_k = a + b . (p_k - c), with sum N_k = W and no moment about the centre of mass c (first principles; equal
    masses on a straight chain: m g / 2 per wheel)."""
    robot = RobotParams()
    m = build_prototype_model(robot, RUNG_A)
    d = mujoco.MjData(m)
    ix = ModelLayout.of(m)
    d.qpos[ix.phi_qpos] = shape
    d.ctrl[ix.ctrl_pos] = shape
    for _ in range(4000):
        mujoco.mj_step(m, d)
    f = np.array([d.sensordata[a + 3] for a in ix.force_adr])
    weight = robot.masses.sum() * robot.g
    assert f.sum() == pytest.approx(weight, rel=1e-6)
    p = np.array([d.xpos[b, :2] for b in ix.wheel_body])
    c = d.subtree_com[ix.link_body[0], :2]
    q = p - c
    A = np.block([[np.array([[len(q)]]), q.sum(axis=0)[None, :]], [q.sum(axis=0)[:, None], q.T @ q]])
    coef = np.linalg.solve(A, np.r_[weight, 0.0, 0.0])
    expected = coef[0] + q @ coef[1:]
    np.testing.assert_allclose(f, expected, rtol=2e-3)


def test_rung_a_against_ideal_and_hybrid():
    """Free chain on wheel pairs, centre of mass at the axle (rung a), shifted circle at omega = 3.6.

    Its normal forces swing by delta = max |N_i / (m_i g) - 1|; a relative change delta of every friction bound
    mu_i N_i moves Delta d at most as much as the ideal model's Delta d moves for mu (1 +- delta). That bound,
    measured, is the test's tolerance against the ideal model; against the hybrid model the ideal model's own
    difference from it is added."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 3.6)
    a = periodic(robot, gait, prototype=RUNG_A)
    ideal = periodic(robot, gait)
    delta = max(abs(x - 1.0) for pair in a.info["normal_force_ratio"] for x in pair)
    assert 0 < delta < 0.02
    lo, hi = (periodic(RobotParams.with_mu(0.2 * s), gait).metrics.delta_d_over_l for s in (1 - delta, 1 + delta))
    bound = abs(hi - lo) / 2
    diff = abs(a.metrics.delta_d_over_l - ideal.metrics.delta_d_over_l)
    assert diff <= bound
    hybrid = cached_periodic("shifted-circle", 3.6).metrics.delta_d_over_l
    assert abs(a.metrics.delta_d_over_l - hybrid) <= bound + abs(ideal.metrics.delta_d_over_l - hybrid)
    assert a.metrics.slip_percent[1:] == (0.0, 0.0)


def test_normal_force_ratio_of_the_ideal_model():
    """On the ideal model the measured N_i is m_i g (vertical slides): normal_force_ratio ~ [1, 1] per link, in
    res.info and in the --json dict; Trajectory.normal is filled."""
    res = periodic(RobotParams(), preset_gait("shifted-circle", 3.6))
    assert res.trajectory.normal is not None and res.trajectory.normal.shape == res.trajectory.lam.shape
    np.testing.assert_allclose(res.info["normal_force_ratio"], np.ones((3, 2)), atol=1e-9)
    assert res.as_json()["normal_force_ratio"] == res.info["normal_force_ratio"]


def test_normal_force_swing_grows_with_com_height():
    """The swing of N_i / (m_i g) grows with the centre-of-mass height H = r + Delta z and, for small H, in
    proportion: the zero-moment point moves by H a / g (the accelerations a hardly change with H). Side links at
    shifted circle omega = 2 (no slip); link 0 swings least and only has to grow."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 2.0)
    r = PrototypeOptions().radius()
    swings = []
    for dz in (0.0, 0.005, 0.01):
        t = simulate(robot, gait, 2.0, prototype=replace(RUNG_A, com_height=dz))
        w = t.window(t.period, 2 * t.period)
        ratio = w.normal / (robot.masses * robot.g)
        swings.append(ratio.max(axis=0) - ratio.min(axis=0))
    swings = np.array(swings)
    assert np.all(np.diff(swings, axis=0) > 0)
    for k, dz in enumerate((0.005, 0.01), start=1):
        np.testing.assert_allclose(swings[k, 1:] / swings[0, 1:], (r + dz) / r, rtol=0.03)


def test_servo_torque_limit():
    """With a bandwidth-limited servo and a limit T below what the ellipse at omega = 4.8 needs, the limit binds and
    the applied torque never passes T by more than the servo law's change over one step, kp |phidot| dt +
    kv |d phidot|: MuJoCo clamps the law at the start of a step (against the next target) and otherwise applies
    the implicit end-of-step law (Runner.clamp_torques)."""
    robot, gait = RobotParams(), preset_gait("ellipse", 4.8)
    free = PrototypeOptions(servo_bandwidth=30.0)
    need = np.abs(simulate(robot, gait, 1.0, prototype=free).tau).max()
    T = 0.5 * need
    runner = Runner(robot, gait, SimOptions(prototype=replace(free, servo_torque_limit=T)))
    raw, _, _ = runner.run(runner.initial_state(), None, 0, runner.n)
    tau = np.abs(raw.tau)
    assert np.isclose(tau, T, rtol=1e-12).mean() > 0.2  # the limit binds
    kp = runner.model.actuator_gainprm[runner.ix.ctrl_pos, 0]
    kv = runner.model.actuator_gainprm[runner.ix.ctrl_vel, 0]
    phid = raw.qd[:, 3:]
    step = kp * np.abs(phid).max(axis=0) * runner.dt + kv * np.abs(np.diff(phid, axis=0)).max(axis=0)
    assert np.all(tau.max(axis=0) <= T + step)


@pytest.mark.parametrize("kw, word", [
    (dict(free_chain=True), "track"),
    (dict(com_height=0.01), "com_height"),
    (dict(com_height=0.01, track=0.08), "com_height"),
    (dict(track=-0.1), "track"),
    (dict(wheel_radius=0.0), "wheel_radius"),
    (dict(wheel_mass=-1.0), "wheel_mass"),
    (dict(com_height=-0.01, free_chain=True, track=0.08), "com_height"),
    (dict(servo_torque_limit=0.1), "servo_bandwidth"),
    (dict(servo_bandwidth=float("nan")), "servo_bandwidth"),
])
def test_bad_combinations_raise(kw, word):
    """Combinations that cannot stand, and negative or non-finite values, raise ValueError naming the option."""
    with pytest.raises(ValueError, match=word):
        PrototypeOptions(**kw)


def test_too_heavy_wheels_raise():
    with pytest.raises(ValueError, match="wheel_mass"):
        build_prototype_model(RobotParams(), PrototypeOptions(free_chain=True, track=0.08, wheel_mass=0.1))


@pytest.mark.parametrize("argv", [
    ["--engine", "mujoco", "--wheel-pairs", "-0.1"],
    ["--engine", "mujoco", "--com-height", "-0.01", "--wheel-pairs", "0.08"],
    ["--engine", "mujoco", "--com-height", "0.01"],
    ["--engine", "mujoco", "--servo-torque-limit", "0.1"],
    ["--engine", "mujoco", "--wheel-radius", "0"],
    ["--engine", "analytic", "--servo-bandwidth", "30"],
    ["--engine", "analytic", "--wheel-mass", "0.01"],
])
def test_cli_knobs_exit_2(argv, capsys):
    """Bad --model knobs, and MuJoCo-only knobs with the hybrid model, exit 2 with a message naming the flag."""
    assert main(["periodic", "--omega", "3.6", *argv]) == 2
    err = capsys.readouterr().err
    assert "--" in err and "error" in err


def test_engines_and_identity():
    """run_periodic and PeriodicPoint take the prototype; its identity is plain JSON; default identities unchanged."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 2.0)
    res = run_periodic("mujoco", robot, gait, prototype=RUNG_A)
    assert res.info["prototype"] == RUNG_A.identity()
    point = PeriodicPoint("mujoco", robot, gait, options=(("prototype", RUNG_A),))
    ident = point.identity()
    assert ident["options"] == [["prototype", RUNG_A.identity()]]
    json.dumps(ident)
    assert PeriodicPoint("mujoco", robot, gait).identity()["options"] == []
    assert PrototypeOptions.prototype().load_geometry().com_height == pytest.approx(0.04)
    assert PrototypeOptions().load_geometry() is None


def test_free_chain_coordinates_follow_the_ideal_model():
    """On a free chain q = (x, y, theta, phi) are the paper's coordinates: a straight-line gait (ellipse, Delta theta
    = 0 by symmetry) at low frequency, where no wheel slips, moves the free chain as the ideal model to 1e-3 l, and
    theta(t) stays continuous."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 1.0)
    a = simulate(robot, gait, 1.0, prototype=RUNG_A)
    b = simulate(robot, gait, 1.0)
    np.testing.assert_allclose(a.q, b.q, atol=1e-3 * robot.l)
    assert np.max(np.abs(np.diff(a.q[:, 2]))) < 0.01
    np.testing.assert_allclose(a.qd[:, :3], b.qd[:, :3], atol=1e-2 * robot.l)


def test_chains_of_n_links():
    """The prototype builds for N-link chains (here 4, with an offset axle) and runs a wave gait."""
    from analytic.gaits import wave_gait

    chain = ChainParams((LinkParams(0.1, 0.17, 0.2), LinkParams(0.1, 0.17, 0.2, axle=0.02), LinkParams(0.1, 0.17, 0.2),
                         LinkParams(0.1, 0.17, 0.2)))
    t = simulate(chain, wave_gait(3, 0.5, 1.0, 3.0), 1.0, prototype=PrototypeOptions.prototype())
    assert t.normal.shape == (len(t.t), 4)
    assert t.normal.sum(axis=1) == pytest.approx(chain.masses.sum() * chain.g, rel=0.05)


def test_free_chain_at_omega_10_follows_the_coupled_hybrid_model():
    """Rung (a) with the prototype's 0.02 m wheels (H = 0.02 m), shifted circle at omega = 10: the free chain's
    normal forces follow the rigid-body load transfer of the coupled hybrid model (robot.load, docs/design.md),
    with no wheel leaving the floor and no one-step spikes (the split solve's artefact that FREE_CHAIN_IMPEDANCE
    removes: before, N_i / (m_i g) spiked to 0.46 .. 1.76 and periodic did not converge in 200 periods). Delta d
    agrees with the coupled model at least as well as the two engines agree on the ideal model at this gait."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 10.0)
    p = replace(RUNG_A, wheel_radius=0.02)
    a = periodic(robot, gait, prototype=p, max_periods=60)
    assert a.converged
    assert a.trajectory.info["wheel_hops"] == {}
    s = normal_force_summary(a.trajectory, robot)
    assert s.spikes == [0, 0, 0]
    np.testing.assert_allclose(s.filtered, s.raw, atol=0.01)
    hybrid = periodic_fixed_point(replace(robot, load=p.load_geometry()), gait)
    swing_mj = max(abs(x - 1.0) for pair in s.raw for x in pair)
    swing_hy = max(abs(x - 1.0) for pair in hybrid.info["normal_force_ratio"] for x in pair)
    assert 0.5 * swing_hy < swing_mj < 2.0 * swing_hy
    ideal_gap = abs(periodic(robot, gait).metrics.delta_d_over_l
                    - cached_periodic("shifted-circle", 10.0).metrics.delta_d_over_l)
    assert abs(a.metrics.delta_d_over_l - hybrid.metrics.delta_d_over_l) <= ideal_gap


def test_free_chain_contacts_only_in_the_free_chain():
    """The split-solve impedance (FREE_CHAIN_IMPEDANCE) and its solreffriction scaling reach a free chain's wheel
    contacts only; the ideal model keeps the XML's contacts; the product dmax x solreffriction timeconst (the
    noslip pass's deadbeat damping b = 2 / (dmax tc)) is the XML's in both."""
    robot = RobotParams()
    ideal, free = build_model(robot), build_prototype_model(robot, replace(RUNG_A, wheel_radius=0.02))
    np.testing.assert_array_equal(free.pair_solimp[:, :2], FREE_CHAIN_IMPEDANCE)
    assert not np.any(ideal.pair_solimp[:, :2] == FREE_CHAIN_IMPEDANCE)
    b_ideal = ideal.pair_solimp[0, 1] * ideal.pair_solreffriction[0, 0]
    np.testing.assert_allclose(free.pair_solimp[:, 1] * free.pair_solreffriction[:, 0], b_ideal, rtol=1e-12)


def test_normal_force_summary_ignores_isolated_spikes():
    """normal_force_summary: a one-step spike is counted and left out of the filtered range, a lasting step of the
    load (a real load transfer) is kept; hops are summed per link from the wheel names."""
    robot = RobotParams()
    t = np.arange(101) * 2e-4
    normal = np.tile(robot.masses * robot.g, (101, 1))
    normal[40:, 1] *= 1.03            # a load transfer that lasts
    normal[20, 0] *= 1.7              # one-step spikes
    normal[70, 2] *= 0.5
    traj = SimpleNamespace(t=t, normal=normal, n_links=3, info={"contact_timeconst": 2e-3,
                                                                "wheel_hops": {"wheel2l": 1, "wheel2r": 2}})
    s = normal_force_summary(traj, robot)
    assert s.window_steps == 10 and s.spikes == [1, 0, 1] and s.hops == [0, 0, 3]
    assert s.raw[0][1] == pytest.approx(1.7) and s.raw[2][0] == pytest.approx(0.5)
    np.testing.assert_allclose(s.filtered, [[1, 1], [1, 1.03], [1, 1]], atol=1e-12)
    with pytest.raises(ValueError, match="threshold"):
        normal_force_summary(traj, robot, threshold=0.0)
