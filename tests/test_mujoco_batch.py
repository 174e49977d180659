"""MuJoCo periodic steady states stepped in batches (snake_mj.mujoco_engine.batch, issue 10 item 3): the same bits
as one sim.periodic per point, whatever the grouping, thread count or the points' stopping times."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from mujoco import rollout
from mujoco.batch import Batch

from analytic.gaits import preset_gait, wave_gait
from analytic.robot import ChainParams, RobotParams
from snake_mj.mujoco_engine.batch import group_cases, periodic_batch
from snake_mj.mujoco_engine.sim import RECORDED_STATE, Runner, periodic


def _robot(mu: float) -> RobotParams:
    return RobotParams(mu0=mu, mu1=mu, mu2=mu)


#: mu x beta at omega 4 (wheel 0 slips, 3 to 7 periods: the points leave the batch at different periods) and one
#: point at omega 8 (all three wheels slip, 8 periods): two groups of steps per period.
CASES = [(_robot(mu), preset_gait("amplitude-ellipse", 4.0, beta)) for mu in (0.2, 0.3) for beta in (0.4, 0.6)]
CASES.append((_robot(0.4), preset_gait("amplitude-ellipse", 8.0, 0.6)))


def _assert_same(a, b) -> None:
    """Bitwise equality of two PeriodicResults, wall time aside."""
    assert (a.periods, a.converged) == (b.periods, b.converged)
    assert a.metrics.delta_d_over_l == b.metrics.delta_d_over_l
    assert a.metrics.delta_theta == b.metrics.delta_theta
    assert list(a.metrics.slip_percent) == list(b.metrics.slip_percent)
    for key in ("history", "residual", "warnings", "start", "steps_per_period", "normal_force_ratio"):
        assert a.info[key] == b.info[key], key
    ta, tb = a.trajectory, b.trajectory
    for name in ("t", "q", "qd", "lam", "slip_velocity", "slipping", "tau", "normal"):
        np.testing.assert_array_equal(getattr(ta, name), getattr(tb, name), err_msg=name)


@pytest.fixture(scope="module")
def alone():
    """sim.periodic of each of CASES, one at a time (the reference)."""
    return [periodic(robot, gait) for robot, gait in CASES]


@pytest.mark.parametrize("nthread", [1, 2])
def test_batch_is_bitwise_periodic_per_point(alone, nthread):
    """Delta d, Delta theta, slip %, periods, the per-period history and every recorded sample (q, qdot, lambda_i,
    v_i, slip flags, servo torques, N_i) of each point equal sim.periodic's run of that point alone, to the bit:
    the batched rollout carries each point's warm start from period to period, and each Runner records its own
    slice. Fails if a point's state, warm start or controls leak into another's, or if a point stops at another
    point's period."""
    assert len({r.info["steps_per_period"] for r in alone}) == 2 and len({r.periods for r in alone}) >= 3
    for a, b in zip(alone, periodic_batch(CASES, nthread=nthread)):
        _assert_same(a, b)


def test_batch_keeps_periodic_settings():
    """max_periods, min_periods and tol act as in sim.periodic: a point that runs out of periods is reported
    not converged with the same residual; a loose tol stops at min_periods."""
    cases = CASES[-1:] + CASES[:1]  # 8 and 7 periods at the defaults
    for kwargs, periods, converged in (({"max_periods": 3}, 3, False), ({"tol": 1.0, "min_periods": 4}, 4, True)):
        for a, b in zip([periodic(r, g, **kwargs) for r, g in cases], periodic_batch(cases, **kwargs)):
            _assert_same(a, b)
            assert (b.periods, b.converged) == (periods, converged)


def test_one_failing_point_leaves_the_others(alone, monkeypatch):
    """A case that cannot be built (a two-joint gait on a four-link chain) and a point whose recording raises at
    its second period come back as their exceptions; the others finish, bitwise as alone."""
    record = Runner.trajectory

    def flaky(self, raw, slip_eps=None):
        if self.robot.mu0 == 0.3 and raw.k[0] > 0:
            raise RuntimeError("wheel lost contact (test)")
        return record(self, raw, slip_eps)

    monkeypatch.setattr(Runner, "trajectory", flaky)
    bad_gait = (ChainParams.uniform(4), preset_gait("ellipse", 4.0))
    res = periodic_batch([CASES[0], bad_gait, CASES[2], CASES[1]])
    assert isinstance(res[1], ValueError) and "joints" in str(res[1])
    assert isinstance(res[2], RuntimeError) and "test" in str(res[2])
    _assert_same(alone[0], res[0])
    _assert_same(alone[1], res[3])


def test_group_cases_by_steps_per_period_and_links():
    """Cases share a group when their period is the same number of MuJoCo steps and their chains the same links:
    omega 4 and 8 differ (7854 and 3927 steps at dt_max = 2e-4), a 4-link chain has a layout of its own, a
    case with no period is alone."""
    chain = (ChainParams.uniform(4), wave_gait(4, 0.5, 1.0, 4.0))
    cases = [*CASES, chain, (RobotParams(), None)]
    assert group_cases(cases) == [[0, 1, 2, 3], [4], [5], [6]]


def test_bad_settings_raise_for_the_call():
    """nthread < 1 and the settings sim.periodic refuses raise before any point runs, naming the parameter."""
    with pytest.raises(ValueError, match="nthread"):
        periodic_batch(CASES, nthread=0)
    with pytest.raises(ValueError, match="start"):
        periodic_batch(CASES, start="elsewhere")
    with pytest.raises(ValueError, match="min_periods"):
        periodic_batch(CASES, min_periods=1)
    assert periodic_batch([]) == []


def test_batch_rollout_is_mujoco_rollout_with_its_warm_start():
    """The premise of the batch: mujoco.batch.Batch.rollout steps a state row as mujoco.rollout steps the same
    state (states and sensor values equal to the bit, the warm start carried in the row), and the warm start
    matters to the bit (a period continued with a zero warm start differs), which is why mujoco.rollout, which
    returns no end warm start per trajectory, cannot batch periods exactly."""
    run = Runner(_robot(0.4), preset_gait("amplitude-ellipse", 8.0, 0.6))
    m, d, n = run.model, run.data, run.n
    s0 = run.initial_state()
    c1, c2 = run.controls(0, n), run.controls(n, n)
    st1, sd1 = rollout.rollout(m, d, s0[None], c1[None], nstep=n)
    ws = d.qacc_warmstart.copy()
    st2, sd2 = rollout.rollout(m, d, st1[0, -1][None], c2[None], nstep=n, initial_warmstart=ws[None])
    ws2 = d.qacc_warmstart.copy()
    cold, _ = rollout.rollout(m, d, st1[0, -1][None], c2[None], nstep=n)
    assert not np.array_equal(cold, st2)

    batch = Batch(m, nsim=1, nthread=1)
    batch.set_models([m])
    mujoco.mj_setState(m, d, s0, RECORDED_STATE)
    d.qacc_warmstart[:] = 0.0
    row = np.empty(batch.nstate)
    mujoco.mj_getState(m, d, row, mujoco.mjtState.mjSTATE_INTEGRATION)
    batch.state[0] = row
    for ctrl, st, sd in ((c1, st1, sd1), (c2, st2, sd2)):
        out = batch.rollout(n, ctrl[None], record=[RECORDED_STATE, "sensordata"])
        np.testing.assert_array_equal(out[RECORDED_STATE], st)
        np.testing.assert_array_equal(out["sensordata"], sd)
    np.testing.assert_array_equal(batch.bind("qacc_warmstart")[0], ws2)


@pytest.mark.slow
def test_batch_hybrid_start_is_bitwise_periodic():
    """start="hybrid" (the hybrid model's periodic orbit as the start, min 2 periods): the batch starts each point
    where sim.periodic does and gives the same bits."""
    cases = [CASES[0], CASES[3], CASES[4]]
    alone = [periodic(robot, gait, start="hybrid", min_periods=2) for robot, gait in cases]
    for a, b in zip(alone, periodic_batch(cases, nthread=2, start="hybrid", min_periods=2)):
        assert a.info["start"] == "hybrid"
        _assert_same(a, b)

