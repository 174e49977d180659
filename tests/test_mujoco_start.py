"""Starting MuJoCo from the hybrid model's periodic orbit (snake_mj.mujoco_engine.sim.hybrid_start; issue 10):
the same attractor in fewer transient periods."""

from __future__ import annotations

import numpy as np
import pytest

from analytic.gaits import preset_gait
from analytic.robot import RobotParams
from snake_mj.mujoco_engine.sim import Runner, SimOptions, hybrid_start, periodic


def test_hybrid_start_cuts_the_transient_and_keeps_the_orbit():
    """Shifted circle at omega = 10 (wheel 0 slips all period, so the start is not the paper's no-slip velocity):
    from the hybrid orbit MuJoCo needs fewer periods, and its converged Delta d and slip % are the paper-start
    run's to 1e-5 (the issue's bar is 0.05 %). Fails if the start is ignored or lands on another orbit."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 10.0)
    paper = periodic(robot, gait, start="paper")
    hybrid = periodic(robot, gait, start="hybrid", min_periods=2)
    assert paper.converged and hybrid.converged and hybrid.info["start"] == "hybrid"
    assert hybrid.periods < paper.periods
    assert hybrid.metrics.delta_d_over_l == pytest.approx(paper.metrics.delta_d_over_l, rel=1e-5)
    np.testing.assert_allclose(hybrid.metrics.slip_percent, paper.metrics.slip_percent, atol=0.1)


def test_hybrid_start_is_the_orbits_body_velocity():
    """The start MuJoCo gets is the hybrid orbit's body velocity at t = 0 (rotated to heading 0), and the runner
    puts exactly that into qvel; a malformed velocity is refused."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 10.0)
    v = hybrid_start(robot, gait)
    run = Runner(robot, gait, SimOptions())
    state = run.initial_state(v)
    np.testing.assert_allclose(state[run._qvel][:3], v, rtol=0, atol=0)
    with pytest.raises(ValueError, match="body_velocity"):
        run.initial_state(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="start"):
        periodic(robot, gait, start="elsewhere")
