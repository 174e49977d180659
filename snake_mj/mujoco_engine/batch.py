"""Many MuJoCo periodic steady states stepped together: one batched rollout per period for a group of points.

:func:`periodic_batch` gives, case by case, exactly what :func:`snake_mj.mujoco_engine.sim.periodic` gives (the
same bits: every recorded sample, Delta d, Delta theta, slip %, periods, history, warnings; only ``wall_s``
differs), but steps the points that share a step count per period n (and a model layout) in one call per period,
one model per point, on ``nthread`` threads, while each point's Runner records and post-processes its own slice
(Runner.record) and checks its own convergence (the criterion of Section 5.1 as ``sim.periodic`` applies it). A
point leaves the batch when it converges, runs out of periods or fails; the others go on.

Why ``mujoco.batch.Batch.rollout`` and not ``mujoco.rollout.rollout`` with a list of models: a point's next period
must start from the warm start (qacc_warmstart) its last period ended with, or the constraint solver's first
iterate, and so the bits, change (4e-8 in the state after one period, shifted circle at omega 4). mujoco.rollout
returns states and sensor values only, and leaves on each of its nthread MjData the warm start of whichever
rollout that thread ran last; Batch keeps each simulation's full integration state, warm start included, in a row
of its own, and steps the rows as mujoco.rollout does (the same mj_step sequence, the same stop at a warning: its
outputs equal mujoco.rollout's bit for bit, tested in tests/test_mujoco_batch.py).

Memory: a call records n steps of every point in it (~300 B a step); a group is cut into calls of at most
MAX_BATCH_BYTES.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco.batch import Batch, SimulationError

from analytic.gaits import AnyGait
from analytic.robot import Robot, as_chain
from analytic.trajectory import PeriodicResult
from snake_mj.mujoco_engine.model import steps_per_period
from snake_mj.mujoco_engine.prototype import PrototypeOptions
from snake_mj.mujoco_engine.sim import (
    DEFAULT_START,
    RECORDED_STATE,
    PeriodLoop,
    Runner,
    SimOptions,
    check_periodic,
    periodic_result,
    resolve_options,
    start_state,
)

#: Largest recording (states + sensor values of every point in one call) [bytes]; bigger groups are split.
MAX_BATCH_BYTES = 1 << 29
_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION

Case = tuple[Robot, AnyGait]


def group_cases(cases: Sequence[Case], *, options: SimOptions | None = None,
                prototype: PrototypeOptions | None = None) -> list[list[int]]:
    """Indices of ``cases`` grouped as :func:`periodic_batch` steps them: same steps per period n, same links.

    Cheap (no model is built): n = ceil(T / dt_max) (model.steps_per_period), the chain's link count from the
    robot. A case whose n cannot be computed (bad gait) gets a group of its own, where periodic_batch reports
    its error. Groups in order of their first case; a caller splitting a map into batches can send each group
    (or slices of one) to one worker.
    """
    dt_max = resolve_options(options, prototype).dt_max
    groups: dict[object, list[int]] = {}
    for i, (robot, gait) in enumerate(cases):
        try:
            key: object = (steps_per_period(gait.period, dt_max), as_chain(robot).n_links)
        except Exception:  # noqa: BLE001 - reported by periodic_batch, per case
            key = ("alone", i)
        groups.setdefault(key, []).append(i)
    return list(groups.values())


@dataclass
class _Point:
    """One case's run in a batch: sim.periodic's loop variables, advanced one period at a time."""

    index: int
    runner: Runner
    started: str
    state: np.ndarray            # full-physics state at the start of the next period
    warm: np.ndarray | None      # the warm start (qacc_warmstart) of the first period; None: zero
    t_own: float                 # seconds this point's own work took (setup, recording) plus its share of the calls
    loop: PeriodLoop


def _layout(runner: Runner) -> tuple:
    """What one Batch needs its models to share: the MjData layout, and the steps per period."""
    m, d = runner.model, runner.data
    return (runner.n, m.nq, m.nv, m.nu, m.na, m.nbody, m.ngeom, m.nsensordata, d.nbuffer, d.narena)


def periodic_batch(cases: Sequence[Case], *, nthread: int = 1, tol: float = 1e-6, max_periods: int = 200,
                   min_periods: int | None = None, options: SimOptions | None = None,
                   prototype: PrototypeOptions | None = None, start: str = DEFAULT_START
                   ) -> list[PeriodicResult | Exception]:
    """:func:`snake_mj.mujoco_engine.sim.periodic` for each (robot, gait) of ``cases``, stepped in batches.

    The keyword arguments are periodic's, the same for every case. Returns, in the order of ``cases``, each
    case's PeriodicResult (bitwise what periodic returns, but ``wall_s``: the point's own setup and recording
    time plus its share of the batched steps) or the exception its run raised (bad robot or gait, lost
    contact, a MuJoCo error); one point's failure leaves the others running. nthread: threads stepping a
    batch (>= 1; 1 steps on the calling thread). Bad settings (tol, periods, start, nthread) raise ValueError
    or TypeError for the whole call, as periodic would for every case.
    """
    tol, min_periods = check_periodic(tol, max_periods, min_periods, start)
    if not isinstance(nthread, int) or isinstance(nthread, bool) or nthread < 1:
        raise ValueError(f"nthread must be an integer >= 1, got {nthread!r}")
    opts = resolve_options(options, prototype)
    out: list[PeriodicResult | Exception | None] = [None] * len(cases)
    groups: dict[tuple, list[_Point]] = {}
    for i, (robot, gait) in enumerate(cases):
        t0 = time.perf_counter()
        try:
            runner = Runner(robot, gait, opts)
            state, warm, started = start_state(runner, start)
        except Exception as exc:  # noqa: BLE001 - the caller gets it for this case
            out[i] = exc
            continue
        groups.setdefault(_layout(runner), []).append(
            _Point(i, runner, started, state, warm, time.perf_counter() - t0,
                   PeriodLoop(tol, min_periods, robot.length_scale, gait=runner.gait)))
    for points in groups.values():
        n = points[0].runner.n
        per_point = n * 8 * (points[0].runner.nstate + points[0].runner.model.nsensordata)
        size = max(1, MAX_BATCH_BYTES // per_point)
        for lo in range(0, len(points), size):
            _run_group(points[lo:lo + size], nthread, max_periods, out)
    return out  # type: ignore[return-value]


def _run_group(points: list[_Point], nthread: int, max_periods: int, out: list) -> None:
    """Step ``points`` (one layout, one n) period by period in one Batch until each is done; results into out."""
    first = points[0].runner
    n, nstate, nsens = first.n, first.nstate, first.model.nsensordata
    batch = Batch(first.model, nsim=len(points), nthread=nthread)
    batch.set_models([p.runner.model for p in points])
    rows = np.empty((len(points), batch.nstate))
    for j, p in enumerate(points):  # the start state and warm start (zero: mujoco.rollout's initial_warmstart=None)
        m, d = p.runner.model, p.runner.data
        mujoco.mj_setState(m, d, p.state, RECORDED_STATE)
        d.qacc_warmstart[:] = 0.0 if p.warm is None else p.warm
        mujoco.mj_getState(m, d, rows[j], _INTEGRATION)
    batch.state[:] = rows
    warm = batch.bind("qacc_warmstart")
    active = list(range(len(points)))
    state_buf = np.empty((len(points), n, nstate))
    sens_buf = np.empty((len(points), n, nsens))
    while active:
        ids = np.array(active)
        k0 = points[active[0]].loop.periods * n  # every active point has run the same number of periods
        t0 = time.perf_counter()
        ctrl = np.stack([points[j].runner.controls(k0, n) for j in active])
        before = batch.warning[ids, :, 1].copy()
        rec = {RECORDED_STATE: state_buf[:len(ids)], "sensordata": sens_buf[:len(ids)]}
        failed: dict[int, Exception] = {}
        try:
            batch.rollout(n, ctrl, record=[RECORDED_STATE, "sensordata"], ids=ids, out=rec)
        except SimulationError as exc:  # those simulations stopped; the others ran to completion
            failed = {int(s): RuntimeError(f"MuJoCo: {batch.error(int(s))}") for s in exc.ids}
        share = (time.perf_counter() - t0) / len(ids)
        counts = batch.warning[ids, :, 1] - before
        still = []
        for row, j in enumerate(active):
            p = points[j]
            t1 = time.perf_counter()
            if j in failed:
                out[p.index] = failed[j]
                continue
            try:
                done = _advance(p, ctrl[row], rec[RECORDED_STATE][row], rec["sensordata"][row], warm[j].copy(),
                                counts[row], k0)
            except Exception as exc:  # noqa: BLE001 - the caller gets it for this case
                out[p.index] = exc
                continue
            p.t_own += share + time.perf_counter() - t1
            if done or p.loop.periods >= max_periods:
                out[p.index] = periodic_result(p.runner, p.loop, p.started, p.t_own)
            else:
                still.append(j)
        active = still


def _advance(p: _Point, ctrl: np.ndarray, st: np.ndarray, sd: np.ndarray, ws: np.ndarray, warnings: np.ndarray,
             k0: int) -> bool:
    """One period of sim.periodic's loop for point p from its batched rollout; True once converged."""
    raw, p.state, _ = p.runner.record(p.state, ctrl, st, sd, ws, k0, rollout_warnings=warnings)
    return p.loop.add(p.runner.trajectory(raw))
