"""The executor's batch plan (snake_mj.studies.executor): how points are grouped into dask tasks.

Not physics: the bookkeeping that keeps dask's per-task cost a small share of the compute while the
workers still finish together, and that never loses or repeats a point.
"""

from __future__ import annotations

import math

import pytest

from snake_mj.studies.executor import (
    MAX_BATCH_S,
    OVERHEAD_SHARE,
    TASK_OVERHEAD_S,
    batch_size,
    batch_sizes,
)


@pytest.mark.parametrize("cost, n, workers", [(0.013, 990, 2), (0.5, 100, 2), (0.013, 20, 2), (2e-4, 5000, 8),
                                              (30.0, 7, 3), (0.013, 1, 2)])
def test_batch_plan_covers_every_point_once_and_keeps_overhead_small(cost, n, workers):
    """Every point is in exactly one task; no task but the last is below the overhead rule's size, none holds
    more than MAX_BATCH_S of compute (unless the overhead rule's size does; the last may also hold a remainder
    below that size), sizes never grow before the last (small tasks last), and the plan's task overhead is at
    most OVERHEAD_SHARE of the compute."""
    sizes = batch_sizes(cost, n, workers)
    assert sum(sizes) == n and all(b >= 1 for b in sizes)
    lo = batch_size(cost, n)
    assert all(b >= lo for b in sizes) or sizes == [n]
    assert all(b * cost <= max(MAX_BATCH_S, 2 * lo * cost) + 1e-12 for b in sizes)
    assert sizes[:-1] == sorted(sizes[:-1], reverse=True)
    if n >= math.ceil(TASK_OVERHEAD_S / (OVERHEAD_SHARE * cost)):  # enough points to fill one such task
        assert len(sizes) * TASK_OVERHEAD_S <= OVERHEAD_SHARE * n * cost * (1 + 1e-9)


def test_batch_plan_without_a_measured_cost_sends_one_point_per_task():
    """A cost that could not be measured (0, NaN, inf) gives single-point tasks, never a division by zero."""
    for cost in (0.0, math.nan, math.inf):
        assert batch_sizes(cost, 5, 2) == [1] * 5
    assert batch_sizes(0.01, 0, 2) == []


def test_the_first_tasks_split_the_work_between_the_workers():
    """Guided self-scheduling: the first task takes 1 / (2 workers) of the points, so with two workers the first
    two tasks hold half the grid and the remaining half is spread over smaller tasks (1 ms points: neither the
    overhead floor of 100 points nor the MAX_BATCH_S cap binds at first); at 13 ms a point the cap does."""
    sizes = batch_sizes(1e-3, 1000, 2)
    assert sizes[0] == 250 and sizes[1] == math.ceil(750 / 4)
    assert len(sizes) >= 5
    assert max(batch_sizes(0.013, 1000, 2)) == math.floor(MAX_BATCH_S / 0.013)


class _Unloadable:
    """A point function that pickles in the caller but cannot be loaded on a worker (a missing package there)."""

    def __call__(self, p):  # pragma: no cover - never runs
        return {}

    def __reduce__(self):
        def cannot_load():
            raise RuntimeError("no module named 'snake_mj' on this worker")
        return cannot_load, ()


def _point_result(p: float) -> dict:
    return {"delta_d_over_l": p, "delta_theta": 0.0, "slip_percent": [0.0, 0.0, 0.0], "d_p_over_l": p, "gamma": 0.0,
            "kappa": 0.0, "mean_speed": p, "periods": 1, "converged": True}


@pytest.mark.slow
def test_a_point_that_kills_its_worker_is_recorded_failed_and_the_sweep_completes(tmp_path):
    """A point whose evaluation kills the worker process (as a segfault in an engine would): dask gives up on its
    task (KilledWorker) after the nanny restarts the worker; its batch is split, the other points are computed,
    and that point is in the file as failed with the reason, not dropped and not a crash of the whole sweep."""
    from snake_mj.studies.executor import shutdown
    from snake_mj.studies.sweep import sweep

    def point(p: float) -> dict:
        if p == 3.0:
            import os

            os._exit(1)
        return _point_result(p)

    try:
        out = sweep(point, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0], tmp_path / "s.csv", jobs=2, progress=False)
    finally:
        shutdown()
    by_p = {float(r["omega"]): r for r in out.rows}
    assert len(by_p) == 6
    assert str(by_p[3.0]["converged"]) == "False" and "KilledWorker" in by_p[3.0]["error"]
    assert all(str(by_p[p]["converged"]) == "True" for p in (1.0, 2.0, 4.0, 5.0, 6.0))


def test_a_task_the_workers_cannot_load_is_a_clear_cluster_error(tmp_path):
    """A point function the workers cannot load (e.g. the package missing on a remote worker) fails the job with
    ClusterError naming the cause and the file kept, and the CLI maps it to exit 4 with one line, no traceback."""
    from snake_mj.cli.main import _failure
    from snake_mj.studies.executor import ClusterError, shutdown
    from snake_mj.studies.sweep import sweep

    try:
        with pytest.raises(ClusterError, match="no module named 'snake_mj' on this worker.*kept in"):
            sweep(_Unloadable(), [1.0, 2.0, 3.0], tmp_path / "s.csv", jobs=2, progress=False)
    finally:
        shutdown()
    assert _failure(ClusterError("x")) == 4


def _simulated_run(costs: list[float], workers: int, planner: bool = True) -> list[list[float]]:
    """The tasks (their points' compute seconds) when ``PointPool.results`` schedules points of these true costs on
    ``workers`` workers (a discrete-event run of its loop: one probe point per worker, then two tasks per worker in
    flight sized by BatchPlanner; ``planner=False``: the whole plan from the first finished point, as before)."""
    import heapq

    from snake_mj.studies.executor import BatchPlanner

    rest = list(costs[workers:])
    waiting = [[c] for c in costs[:workers]]  # submitted, not yet running (FIFO, as the scheduler queues them)
    running: list[tuple[float, int, list[float]]] = []  # (finish time, tie-break, task)
    plan, now, n, tasks = BatchPlanner(workers), 0.0, 0, []
    while waiting or running:
        while waiting and len(running) < workers:
            task = waiting.pop(0)
            heapq.heappush(running, (now + sum(task), n, task))
            n += 1
        now, _, task = heapq.heappop(running)
        tasks.append(task)
        plan.record(task)
        if planner:
            while rest and len(waiting) + len(running) < 2 * workers:
                b = plan.size(len(rest))
                waiting.append(rest[:b])
                rest = rest[b:]
        elif rest:
            for b in batch_sizes(plan.cost, len(rest), workers):
                waiting.append(rest[:b])
                rest = rest[b:]
    return tasks


def test_tasks_stay_near_max_batch_s_when_point_costs_differ_fifteenfold():
    """A frequency sweep's transient points cost 35 ms where the gait sticks and up to 530 ms where it slips. Sized
    from one cheap first point, the old plan put up to 20 of them in a task of 2-3 s (a lost worker cost that much,
    the progress bar stalled). Re-estimated from every result (BatchPlanner), over 100 shuffles of the points: the
    median largest task is within 1.3 MAX_BATCH_S where the old plan's is over 1.8, tasks over 1.5 MAX_BATCH_S
    hold under 10 % of the compute where the old plan's hold over 30 %, every point runs once, and the tasks'
    overhead stays within the overhead rule."""
    import random
    import statistics

    base = [0.035] * 60 + [0.1] * 12 + [0.53] * 9
    largest: dict[bool, list[float]] = {True: [], False: []}
    long_share: dict[bool, list[float]] = {True: [], False: []}
    for seed in range(100):
        costs = list(base)
        random.Random(seed).shuffle(costs)
        for planner in (True, False):
            batches = _simulated_run(costs, 2, planner)
            assert sum(len(b) for b in batches) == len(costs)
            tasks = [sum(b) for b in batches]
            largest[planner].append(max(tasks))
            long_share[planner].append(sum(t for t in tasks if t > 1.5 * MAX_BATCH_S) / sum(tasks))
            if planner:
                assert len(tasks) * TASK_OVERHEAD_S <= OVERHEAD_SHARE * sum(costs)
    assert statistics.median(largest[True]) <= 1.3 * MAX_BATCH_S < 1.8 * MAX_BATCH_S < statistics.median(largest[False])
    assert statistics.mean(long_share[True]) < 0.10 < 0.30 < statistics.mean(long_share[False])


def test_planner_keeps_cheap_points_in_large_tasks():
    """1 ms points: the overhead rule's 100-point floor holds from the first task on (the slow start never sends
    tasks so small that dask's cost dominates)."""
    from snake_mj.studies.executor import BatchPlanner

    plan = BatchPlanner(2)
    plan.record([1e-3])
    assert plan.size(1000) >= batch_size(1e-3, 1000) == 100
    assert plan.size(150) == 150  # a remainder below the floor goes with this task
    assert BatchPlanner(2).size(5) == 1  # nothing measured yet: one point
    assert BatchPlanner(2).size(0) == 0


def test_a_stopped_job_ends_its_thread_tasks_before_their_next_point():
    """Worker threads cannot be killed: once a job stops (executor._STOP, set by PointPool.kill), a task running on
    one returns before its next point, plain or continued, instead of finishing a batch that can hold seconds
    of points (a forced-thread transient sweep took over 10 s to exit after SIGTERM); a new pool clears it."""
    from snake_mj.studies import executor

    calls = []

    class Point:
        continues = True

        def __call__(self, p):
            calls.append(p)
            return {"p": p}

        def continue_from(self, p, start):
            calls.append(p)
            return {"p": p}, None

    executor._STOP.set()
    try:
        assert executor.run_batch(Point(), [1.0, 2.0])[0] == []
        assert executor.run_runs(Point(), [(1.0, 2.0), (3.0,)])[0] == []
        assert calls == []
    finally:
        executor._STOP.clear()
    with executor.PointPool(Point(), 1) as pool:
        executor._STOP.set()
        pool.__enter__()  # what every new pool does first
        assert [p for p, _, _ in pool.results([1.0, 2.0])] == [1.0, 2.0]


def test_calls_from_several_threads_run_on_the_cluster_as_single_tasks():
    """PointPool.call (frequency searches side by side): four threads each call the pool at once; every call comes
    back with its own point's result, a point that raises comes back failed with its reason (as in a sweep), and
    with one job the call runs in the calling thread. Not physics: the executor's bookkeeping."""
    from concurrent.futures import ThreadPoolExecutor

    from snake_mj.studies.executor import PointPool, shutdown

    def point(p: float) -> dict:
        if p == 3.0:
            raise ValueError("no orbit here")
        return {"omega": p, "square": p * p}

    try:
        with PointPool(point, 2, quiet=True) as pool, ThreadPoolExecutor(4) as threads:
            got = list(threads.map(pool.call, [1.0, 2.0, 3.0, 4.0]))
    finally:
        shutdown()
    assert [(p, r and r["square"]) for p, r, _ in got] == [(1.0, 1.0), (2.0, 4.0), (3.0, None), (4.0, 16.0)]
    assert got[2][2] == "ValueError: no orbit here"
    with PointPool(point, 1, quiet=True) as pool:
        assert pool.client is None and pool.call(2.0) == (2.0, {"omega": 2.0, "square": 4.0}, "")


def test_a_task_that_fails_with_a_timeout_is_no_endless_wait(monkeypatch):
    """PointPool.call waits for its task in WORKER_CHECK_S steps, a timeout meaning "not done yet"; a task that is
    done and itself raised TimeoutError (or asyncio's, a separate class on Python 3.10) is a failed task
    (ClusterError), not a wait that never ends."""
    import asyncio

    from snake_mj.studies import executor

    class Done:
        def result(self, timeout=None):
            raise asyncio.TimeoutError("the task's own")

        def done(self):
            return True

    class FakeClient:
        def submit(self, *a, **k):
            return Done()

    pool = executor.PointPool(lambda p: p, jobs=2)
    pool.client, pool._warmed, pool._closed = FakeClient(), True, False
    class Beat:  # a tick is a wait for a task not yet done: this one is done
        def tick(self, tasks):
            pytest.fail("waited again for a task that is done")  # BaseException: not caught as the task's failure

    monkeypatch.setattr(pool, "_heartbeat", Beat)
    with pytest.raises(executor.ClusterError, match="could not run the task"):
        pool.call(1.0)
