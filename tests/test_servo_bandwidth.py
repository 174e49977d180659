"""The prototype's torque-limited servo against the MuJoCo step (issue 19: `--servo-bandwidth 1e4` with the prototype's
torque limit ran its 200 periods without converging, 72 s, instead of being refused). The bound is
prototype.max_servo_bandwidth: where the limit clamps, MuJoCo steps the servo explicitly, and that step is stable for
w dt < 2 / (zeta + sqrt(zeta^2 + 1)) (0.828 critically damped: 4142 rad/s at 2e-4 s)."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np
import pytest

from snake_mj.mujoco_engine.prototype import SERVO_STEP, PrototypeOptions, max_servo_bandwidth

LIMIT = max_servo_bandwidth()


def _explicit_step(w: float, dt: float, zeta: float) -> np.ndarray:
    """The matrix of one explicit servo step on the error (x, v) of J x'' = -kp x - kv x', kp = J w^2,
    kv = 2 zeta J w (J cancels): v' = v + dt (-w^2 x - 2 zeta w v), x' = x + dt v' (MuJoCo's position update)."""
    a = 1.0 - 2.0 * zeta * w * dt
    return np.array([[1.0 - (w * dt) ** 2, dt * a], [-w * w * dt, a]])


@pytest.mark.parametrize("zeta", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("dt", [1e-4, 2e-4, 1e-3])
def test_the_bound_is_where_the_explicit_servo_step_turns_unstable(zeta, dt):
    """max_servo_bandwidth(dt, zeta) is the explicit step's stability limit: its spectral radius is below 1 at
    0.999 of the bound and above 1 at 1.001 of it (a wrong formula, e.g. the undamped 2 / dt, fails here)."""
    w = max_servo_bandwidth(dt, zeta)
    radius = {f: max(abs(np.linalg.eigvals(_explicit_step(f * w, dt, zeta)))) for f in (0.999, 1.001)}
    assert radius[0.999] < 1.0 < radius[1.001], radius


def test_the_critically_damped_bound_at_the_engines_step():
    """The prototype's servo (zeta = 1) at the longest step a run takes (2e-4 s): 2 (sqrt 2 - 1) / dt = 4142 rad/s."""
    assert SERVO_STEP == 2e-4
    assert LIMIT == pytest.approx(2.0 * (math.sqrt(2.0) - 1.0) / 2e-4, rel=1e-12)
    assert math.floor(LIMIT) == 4142


def test_a_torque_limited_servo_is_refused_just_above_the_bound_and_built_just_below():
    """With a torque limit, a bandwidth just above the bound is refused naming the field and the largest value the
    step resolves; just below it the options build (the old options took any positive bandwidth)."""
    PrototypeOptions(servo_bandwidth=LIMIT * (1 - 1e-9), servo_torque_limit=0.18)
    for w in (LIMIT * (1 + 1e-9), 1e4):
        with pytest.raises(ValueError, match=r"servo_bandwidth .* the largest resolvable bandwidth is 4142 rad/s"):
            PrototypeOptions(servo_bandwidth=w, servo_torque_limit=0.18)
    with pytest.raises(ValueError, match="4142 rad/s"):  # the prototype's own 0.18 N m limit
        replace(PrototypeOptions.prototype(), servo_bandwidth=1e4)


def test_without_a_torque_limit_any_bandwidth_is_allowed():
    """No clamp, no explicit step: MuJoCo's discrete integrator takes kp and kv implicitly, stable at any bandwidth
    (measured: w dt = 20 converges in two periods), so a servo without a limit is not bounded."""
    for w in (1e4, 1e5):
        assert PrototypeOptions(servo_bandwidth=w).servo_bandwidth == w


def test_the_command_line_takes_a_bandwidth_just_below_the_bound():
    """`--model prototype --servo-bandwidth 4142` (just below) gives the prototype with that servo; 4143 is refused
    naming --servo-bandwidth and the bound (the refusal's exit code and one line: tests/test_attacks.py)."""
    from snake_mj.cli.args import MODEL_KNOBS, prototype_from_args

    a = argparse.Namespace(model="prototype", **dict.fromkeys(MODEL_KNOBS))
    a.servo_bandwidth = 4142.0
    p = prototype_from_args(a)
    assert p.servo_bandwidth == 4142.0 and p.servo_torque_limit == PrototypeOptions.prototype().servo_torque_limit
    a.servo_bandwidth = 4143.0
    with pytest.raises(ValueError, match=r"--servo-bandwidth.*4142 rad/s"):
        prototype_from_args(a)


def test_a_run_just_below_the_bound_stays_physical():
    """Just below the bound the prototype steps without MuJoCo's instability (a fifth of a period of the shifted
    circle at 3.6 rad/s: finite states, no unstable-state warning)."""
    from analytic.gaits import preset_gait
    from analytic.robot import RobotParams
    from snake_mj.mujoco_engine.sim import simulate

    p = replace(PrototypeOptions.prototype(), servo_bandwidth=LIMIT * 0.999)
    tr = simulate(RobotParams(), preset_gait("shifted-circle", 3.6), 0.2, prototype=p)
    assert np.isfinite(tr.q).all() and np.isfinite(tr.tau).all()


def test_a_runner_with_a_longer_step_bounds_the_servo_at_its_own_step():
    """PrototypeOptions bounds a torque-limited servo at the commands' step (2e-4 s); a runner given a longer
    dt_max resolves less, and the bound follows its step (issue 19: it assumed 2e-4 s whatever the runner's):
    3000 rad/s builds at 2e-4 s (3000 < 4142) and is refused at 4e-4 s (bound 2071 rad/s), naming the shorter
    step that would resolve it; without a torque limit any step takes it."""
    from snake_mj.mujoco_engine.sim import SimOptions

    p = PrototypeOptions(servo_bandwidth=3000.0, servo_torque_limit=0.18)
    SimOptions(prototype=p)
    with pytest.raises(ValueError, match=r"dt_max = 0.0004 s .* the largest is 2071 rad/s .* below 0.000276 s"):
        SimOptions(dt_max=4e-4, prototype=p)
    SimOptions(dt_max=4e-4, prototype=PrototypeOptions(servo_bandwidth=3000.0))
