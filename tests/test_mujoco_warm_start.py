"""MuJoCo started from the hybrid model's periodic orbit as a whole state (snake_mj.mujoco_engine.sim.start_state,
issue 21): the default start of sim.periodic and `snake periodic --engine mujoco`, with the paper's cold start kept."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analytic.gaits import preset_gait
from analytic.robot import RobotParams
from snake_mj.mujoco_engine.sim import Runner, SimOptions, periodic, start_state

#: Two runs that each pass the periodicity test (consecutive periods within tol = 1e-6 in Delta d / l, Delta theta
#: and slip % / 100) land on one orbit to a few tol: each can still be up to tol per period off its limit, and a
#: contraction of rate rho leaves tol rho / (1 - rho); 1e-5 (ten tol) is the bar, slip % within 1e-3 points.
SAME_ORBIT = 1e-5


def _same_orbit(a, b):
    assert abs(a.metrics.delta_d_over_l - b.metrics.delta_d_over_l) < SAME_ORBIT
    assert abs(a.metrics.delta_theta - b.metrics.delta_theta) < SAME_ORBIT
    # The convergence test's own count (slip_percent_common) is compared; the reported slip % is the estimate, null
    # on the same wheels of one orbit (MuJoCo cannot resolve them, analytic.slip_estimate) and close elsewhere.
    np.testing.assert_allclose(a.info["slip_percent_common"], b.info["slip_percent_common"], rtol=0,
                               atol=100 * SAME_ORBIT)
    sa, sb = a.metrics.slip_percent, b.metrics.slip_percent
    assert [x is None for x in sa] == [x is None for x in sb]
    np.testing.assert_allclose([x for x in sa if x is not None], [x for x in sb if x is not None], rtol=0,
                               atol=100 * SAME_ORBIT)


@pytest.mark.parametrize("gait_name, omega", [("circle", 3.0), ("shifted-circle", 6.0)])
def test_orbit_start_reaches_the_paper_starts_orbit_in_two_periods(gait_name, omega):
    """No-slip-dominated gaits (circle 3: wheel 0 at the cone 10 %; shifted circle 6): from the hybrid orbit's whole
    state (servos on their discrete tracking, lead-in) MuJoCo's own criterion holds after the fewest periods the test
    allows (2), on the orbit the cold paper start reaches (Delta d / l, Delta theta, slip % within SAME_ORBIT)."""
    robot, gait = RobotParams(), preset_gait(gait_name, omega)
    warm = periodic(robot, gait)
    cold = periodic(robot, gait, start="paper")
    assert warm.converged and cold.converged
    assert warm.info["start"] == "hybrid" and cold.info["start"] == "paper"
    assert warm.periods == 2 < cold.periods
    _same_orbit(warm, cold)


@pytest.mark.slow
@pytest.mark.parametrize("gait_name, omega", [("ellipse", 4.8), ("shifted-circle", 10.0)])
def test_orbit_start_keeps_the_orbit_where_wheels_slip(gait_name, omega):
    """Slipping gaits (ellipse 4.8, shifted circle 10: wheel 0 slides all period): the start carries the hybrid
    model's slip state, which MuJoCo's differs from; the same criterion then takes more periods, and the orbit is
    still the paper start's and the velocity-only start's (within SAME_ORBIT)."""
    robot, gait = RobotParams(), preset_gait(gait_name, omega)
    warm, cold = periodic(robot, gait), periodic(robot, gait, start="paper")
    old = periodic(robot, gait, start="hybrid-velocity")
    assert warm.converged and cold.converged and old.converged
    assert warm.periods <= cold.periods
    _same_orbit(warm, cold)
    _same_orbit(warm, old)


def test_servo_tracking_state_delivers_the_torque():
    """The shape the orbit start gives the servos: phidot is the step's backward difference of the gait and the
    servo law at that state gives back the requested joint torques (to rounding)."""
    robot, gait = RobotParams(), preset_gait("ellipse", 4.0)
    run = Runner(robot, gait, SimOptions())
    tau = np.array([-0.024, -0.032])
    phi, phid = run.servo_tracking(0.0, tau)
    qs, qds, _ = gait.shape(0.0)
    np.testing.assert_allclose(phid, (qs - gait.shape(-run.dt)[0]) / run.dt, rtol=1e-12)
    kp = run.model.actuator_gainprm[run.ix.ctrl_pos, 0]
    kv = run.model.actuator_gainprm[run.ix.ctrl_vel, 0]
    np.testing.assert_allclose(kp * (qs - phi) + kv * (qds - phid), tau, rtol=1e-9)
    with pytest.raises(ValueError, match="servo_torque"):
        run.servo_tracking(0.0, np.array([np.nan, 0.0]))


def test_start_state_is_at_t0_after_the_lead_in():
    """The orbit start hands the first period a state at t = 0 with the lead-in's warm start; the paper's start
    none; a fresh runner (a freshly compiled model) gives the same bits as a second start on the same runner."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 6.0)
    run = Runner(robot, gait, SimOptions())
    s1, ws1, label = start_state(run, "hybrid")
    assert label == "hybrid" and ws1 is not None and s1[0] == pytest.approx(0.0, abs=1e-12)
    s2, ws2, _ = start_state(Runner(robot, gait, SimOptions()), "hybrid")
    np.testing.assert_array_equal(s1, s2)
    np.testing.assert_array_equal(ws1, ws2)
    s3, ws3, label3 = start_state(run, "paper")
    assert label3 == "paper" and ws3 is None


def test_cli_mujoco_start_flag(capsys):
    """`snake periodic --engine mujoco --mujoco-start paper` runs from the paper's start and says so in the JSON;
    the default is the hybrid orbit; a bad value exits 2 naming the flag; the flag with another engine exits 2."""
    from snake_mj.cli.main import main

    base = ["periodic", "--engine", "mujoco", "--gait", "shifted-circle", "--omega", "6", "--json"]
    assert main(base + ["--mujoco-start", "paper"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["start"] == "paper" and out["periods"] >= 3
    assert main(base) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["start"] == "hybrid" and out["periods"] == 2
    assert main(base + ["--mujoco-start", "warm"]) == 2
    assert "--mujoco-start" in capsys.readouterr().err
    code = main(["periodic", "--gait", "shifted-circle", "--omega", "6", "--mujoco-start", "paper"])
    assert code == 2
    assert "--mujoco-start" in capsys.readouterr().err


def test_sweep_identity_tells_the_starts_apart():
    """The sweep cache identity (PeriodicPoint.identity) of a MuJoCo sweep includes the start, so runs from the
    paper's start and from the hybrid orbit never share a cache file."""
    import argparse

    from snake_mj.cli.args import engine_options_from_args
    from snake_mj.studies.engines import PeriodicPoint

    gait = preset_gait("shifted-circle", 6.0)
    ids = [PeriodicPoint("mujoco", RobotParams(), gait, options=engine_options_from_args(
        argparse.Namespace(engine="mujoco", mujoco_start=s))).identity() for s in ("hybrid", "paper")]
    assert ids[0] != ids[1]
    assert ["start", "hybrid"] in ids[0]["options"] and ["start", "paper"] in ids[1]["options"]
