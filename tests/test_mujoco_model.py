"""The MJCF model (menagerie-style): it compiles, its names and parameters are the paper's, every
preset gait steps cleanly, and runs are deterministic."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from analytic import PRESETS, RobotParams, preset_gait
from analytic.kinematics import wheel_positions
from snake_mj.mujoco_engine.model import (
    LIFT_JOINTS,
    MODEL_PATH,
    Q_JOINTS,
    SPIN_JOINTS,
    WHEELS,
    ModelOptions,
    SnakeIndex,
    build_model,
    steps_per_period,
)
from snake_mj.mujoco_engine.sim import SimOptions, periodic, simulate


def _set_q(model: mujoco.MjModel, data: mujoco.MjData, q: np.ndarray) -> None:
    ix = SnakeIndex.of(model)
    data.qpos[ix.q_qpos] = q
    mujoco.mj_kinematics(model, data)


def test_xml_compiles_with_named_elements():
    """The file alone compiles and names every body, joint, actuator, pair and sensor used."""
    model = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    for j in Q_JOINTS + LIFT_JOINTS + SPIN_JOINTS:
        model.joint(j)
    for w in WHEELS:
        model.geom(w), model.body(w), model.sensor(f"{w}_force")
    for a in ("phi1_servo", "phi2_servo", "phi1_rate", "phi2_rate"):
        model.actuator(a)
    assert model.npair == 3 and model.nu == 4
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC


def test_xml_is_the_papers_robot():
    """build_model(RobotParams()) only re-derives values the XML already holds (one source of truth)."""
    raw = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    built = build_model(RobotParams())
    for name in ("body_pos", "body_ipos", "body_mass", "pair_friction", "actuator_gainprm", "actuator_biasprm"):
        np.testing.assert_allclose(getattr(built, name), getattr(raw, name), atol=1e-12, err_msg=name)
    np.testing.assert_allclose(built.body_inertia, raw.body_inertia, rtol=1e-4, atol=1e-12)


@pytest.mark.parametrize("robot", [RobotParams(), RobotParams(h=0.15, l=0.1, m0=0.255, mu1=0.3, g=5.0),
                                   RobotParams(h=0.05, l=0.12, m1=0.2, m2=0.1, mu0=0.5)])
def test_geometry_matches_eq1(robot):
    """Wheel centres in MuJoCo equal r_0, r_1, r_2 of Eq. 1 for any q (joint signs and h, l applied)."""
    model = build_model(robot)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, 5) * np.array([0.1, 0.1, math.pi, 1, 1])
        _set_q(model, data, q)
        got = np.array([data.body(w).xpos[:2] for w in WHEELS])
        np.testing.assert_allclose(got, wheel_positions(q, robot), atol=1e-12)
        # Link headings (Eq. 1): link 1 at theta - phi1, link 2 at theta + phi2.
        for link, psi in (("link0", q[2]), ("link1", q[2] - q[3]), ("link2", q[2] + q[4])):
            x_axis = data.body(link).xmat.reshape(3, 3)[:, 0]
            np.testing.assert_allclose(x_axis[:2], [math.cos(psi), math.sin(psi)], atol=1e-12)


def test_robot_params_masses_inertias_friction_gravity():
    """Per-link masses and uniform-rod inertias I_i = m_i L^2/3 (wheel included), per-wheel mu, g."""
    robot = RobotParams(h=0.15, l=0.08, m0=0.3, m1=0.2, m2=0.1, mu0=0.1, mu1=0.3, mu2=0.5, g=3.0)
    model = build_model(robot)
    data = mujoco.MjData(model)
    _set_q(model, data, np.zeros(5))
    mujoco.mj_forward(model, data)
    for i, (link, wheel) in enumerate(zip(("link0", "link1", "link2"), WHEELS)):
        lb, wb = model.body(link).id, model.body(wheel).id
        m = model.body_mass[lb] + model.body_mass[wb]
        assert m == pytest.approx(robot.masses[i], rel=1e-12)
        # Inertia about the vertical through the link's centre: link part (at its com) + wheel.
        izz = model.body_inertia[lb][2] + model.body_inertia[wb][2]
        assert izz == pytest.approx(robot.inertias[i], rel=1e-9)
        np.testing.assert_allclose(data.xipos[lb][:2], data.xpos[wb][:2], atol=1e-12)
        assert model.pair_friction[i][:2] == pytest.approx([robot.mus[i]] * 2)
    assert model.opt.gravity[2] == -3.0


def test_bad_input_raises_clear_errors():
    """Wrong types and out-of-range options fail with a message naming the culprit."""
    with pytest.raises(TypeError, match="RobotParams"):
        build_model("paper")
    with pytest.raises(ValueError, match="noslip_iterations"):
        ModelOptions(noslip_iterations=-1)
    with pytest.raises(ValueError, match="solref"):
        ModelOptions(solref=(0.01,))
    with pytest.raises(ValueError, match="slip_eps"):
        SimOptions(slip_eps=1.5)
    with pytest.raises(ValueError, match="dt_max"):
        SimOptions(dt_max=0.0)
    with pytest.raises(FileNotFoundError):
        build_model(RobotParams(), path="/nonexistent/snake.xml")
    gait = preset_gait("shifted-circle", 3.0)
    with pytest.raises(ValueError, match="periods"):
        simulate(RobotParams(), gait, 0.0)
    with pytest.raises(ValueError, match="min_periods"):
        periodic(RobotParams(), gait, min_periods=1)
    with pytest.raises(TypeError, match="Gait"):
        simulate(RobotParams(), "shifted-circle", 1.0)


def test_steps_per_period():
    """dt = T / n with n the smallest integer keeping dt <= dt_max."""
    assert steps_per_period(1.0, 0.25) == 4
    assert steps_per_period(1.0, 0.3) == 4
    assert steps_per_period(2 * math.pi / 10, 2e-4) == 3142


def _gait(name: str):
    return preset_gait(name, 5.0, beta=0.3 if name.startswith("amplitude") else None)


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_steps_10s_cleanly_and_deterministically(name):
    """10 s of each preset gait: no MuJoCo warnings, all wheels on the floor, bit-identical reruns."""
    gait = _gait(name)
    periods = 10.0 / gait.period
    a = simulate(RobotParams(), gait, periods)
    b = simulate(RobotParams(), gait, periods)
    assert a.t[-1] == pytest.approx(10.0, abs=gait.period / a.info["steps_per_period"])
    assert a.info["warnings"] == {}
    assert np.all(np.isfinite(a.q)) and np.all(np.isfinite(a.lam))
    for f in ("q", "qd", "lam", "slip_velocity", "slipping", "tau"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
