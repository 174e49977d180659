"""Failure paths no test reached (issue 19, item 8): each stop or refusal a user can hit, triggered for real and its
message checked - the integrators' stops, the validation of a recorded trajectory, the MuJoCo runner's step-size
refusals (CLI-reachable), and the engines that refuse a robot outside their model instead of ignoring part of it."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.robot import ChainParams, LoadGeometry


def test_reference_driver_stops_where_no_mode_is_coulomb_consistent_after_an_event():
    """hybrid.simulate's "no Coulomb-consistent mode after event" stop (Section 4's mode selection finds no
    candidate within consistency_tol): from a body spinning at 1e6 rad/s the first event leaves no consistent mode.
    The error carries the time, the pre-event state and the mode, and is genuine: selecting a mode again at that
    (t, y) gives a violation above the tolerance. The compiled driver stops too (HybridSimulationError, never a
    NaN state returned); 1e3 rad/s still runs."""
    from analytic.body_dynamics import BodyDynamics
    from analytic.fast_kernel import simulate_fast
    from analytic.hybrid import HybridOptions, HybridSimulationError, select_mode, simulate

    robot, gait = RobotParams(), preset_gait("shifted-circle", 3.6)
    spin = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1e6])
    with pytest.raises(HybridSimulationError, match=r"no Coulomb-consistent mode after event \(violation [0-9.e+]+\) "
                                                    r"\(t = ") as info:
        simulate(robot, gait, 0.0, gait.period, spin, record=False)
    err = info.value
    assert 0.0 < err.t < gait.period and np.all(np.isfinite(err.y)) and len(err.mode) == 3
    opts = HybridOptions()
    _, bad = select_mode(BodyDynamics(robot, gait), err.t, err.y, err.mode, opts)
    assert bad > opts.consistency_tol
    with pytest.raises(HybridSimulationError):
        simulate_fast(robot, gait, 0.0, gait.period, spin, record=False)
    simulate(robot, gait, 0.0, 0.05 * gait.period, np.r_[spin[:5], 1e3], record=False)


def test_torque_hybrid_stops_at_the_event_past_max_events():
    """simulate_torque_hybrid's event budget: with max_events = k it stops with a RuntimeError naming the budget
    and the time of the (k + 1)-th mode change - the same instant as that change in the unbounded run (periodic
    torques, A = 0.02 N m at 6 rad/s: 8 stick-slip events in 3 s), not earlier, not silently truncated."""
    from analytic.torque_hybrid import TorqueHybridOptions, TorqueInput, appendix_c_start, simulate_torque_hybrid

    robot = RobotParams()
    q0, qd0 = appendix_c_start()
    tq = TorqueInput((0.0, 0.0), (0.02, 0.02), (0.0, 0.5 * math.pi), 6.0)
    full = simulate_torque_hybrid(robot, tq, q0, qd0, 3.0, n_samples=301)
    events = [e["t"] for e in full.info["events"]]
    assert len(events) > 3
    with pytest.raises(RuntimeError, match=r"more than max_events = 2 mode changes before t = ([0-9.]+) s") as info:
        simulate_torque_hybrid(robot, tq, q0, qd0, 3.0, n_samples=301, options=TorqueHybridOptions(max_events=2))
    t_stop = float(str(info.value).split("before t = ")[1].split(" s")[0])
    assert t_stop == pytest.approx(events[2], rel=1e-7)
    with pytest.raises(ValueError, match="max_events must be an integer >= 1"):
        TorqueHybridOptions(max_events=0)


def test_a_trajectory_out_of_time_order_or_too_short_is_refused():
    """Result validation: a Trajectory whose times go backwards is refused (the left-point slip shares and the
    trapezoid heading of Eq. 21 would silently come out wrong on it), and the metrics of a window with fewer than
    3 samples are refused rather than computed from two points."""
    from analytic.metrics import cycle_metrics
    from analytic.trajectory import Trajectory

    def traj(t):
        n = len(t)
        z3 = np.zeros((n, 3))
        return Trajectory(np.asarray(t, float), np.zeros((n, 5)), np.zeros((n, 5)), z3, z3, np.zeros((n, 3), bool),
                          1.0)

    with pytest.raises(ValueError, match="Trajectory.t must be non-decreasing"):
        traj([0.0, 0.5, 0.4, 1.0])
    traj([0.0, 0.5, 0.5, 1.0])  # a repeated time (both sides of an event) is allowed
    with pytest.raises(ValueError, match=r"fewer than 3 samples in \[0.0, 1.0\]"):
        cycle_metrics(traj([0.0, 1.0]), 0.0, l=0.1)


@pytest.mark.parametrize("omega, words", [
    # beyond the step's 1571 rad/s and --omega's range (snake_mj.cli.ranges): the parser refuses it first
    ("5000", r"argument --omega: must be in 0.01 .. 1000 rad/s"),
    ("0.012", r"omega = 0.012 rad/s needs 2,617,994 MuJoCo steps per period .* raise omega"),
])
def test_mujoco_refuses_a_frequency_its_step_cannot_resolve(omega, words, capsys):
    """The MuJoCo runner checks the gait against its step before simulating (issue 19, item 3): a period shorter
    than 20 steps of dt_max (omega > 2 pi / (20 dt_max) = 1571 rad/s at 2e-4 s) or longer than the step cap is
    refused with the limit said; `snake periodic --engine mujoco` exits 2 with that one line, no traceback."""
    from snake_mj.cli.main import main
    from snake_mj.mujoco_engine.sim import check_resolved, max_resolved_omega

    assert max_resolved_omega(2e-4) == pytest.approx(2 * math.pi / (20 * 2e-4))
    if float(omega) > 1.0:
        with pytest.raises(ValueError, match="beyond what the MuJoCo step resolves"):
            check_resolved(float(omega), 2e-4)
        check_resolved(1500.0, 2e-4)
    assert main(["periodic", "--engine", "mujoco", "--omega", omega]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert re.search(words, err), err


def test_engines_refuse_a_robot_outside_their_model():
    """Engines that assume the paper's N_i = m_i g or three wheels refuse, naming why, a robot they would otherwise
    simulate wrongly: the smooth engine and the torque-input hybrid model a robot with a load geometry (coupled
    normal forces), the no-slip kinematics (Eq. 6) and the no-slip force ratio a four-link chain."""
    from analytic.gaits import wave_gait
    from analytic.kinematics import kinematic_body_velocity, no_slip_force_ratio
    from analytic.smooth import smooth_periodic
    from analytic.torque_hybrid import TorqueInput, appendix_c_start, simulate_torque_hybrid

    loaded = replace(RobotParams(), load=LoadGeometry(0.02, 0.08))
    with pytest.raises(ValueError, match="smooth engine takes the paper's constant normal forces"):
        smooth_periodic(loaded, preset_gait("shifted-circle", 3.6))
    q0, qd0 = appendix_c_start()
    with pytest.raises(ValueError, match=r"robot.load: the torque-input hybrid model takes the paper's N_i = m_i g"):
        simulate_torque_hybrid(loaded, TorqueInput.constant((0.05, 0.05)), q0, qd0, 0.1)
    chain = ChainParams.uniform(4)
    with pytest.raises(ValueError, match=r"the no-slip kinematics \(Eq. 6\) needs exactly 3 wheels, not 4"):
        kinematic_body_velocity(np.zeros(6), np.array([0.1, 0.0, -0.1]), chain)
    with pytest.raises(ValueError, match=r"the no-slip motion \(Eq. 6\) needs exactly 3 wheels, not 4"):
        no_slip_force_ratio(chain, wave_gait(3, 0.5, 1.0, 2.0))
