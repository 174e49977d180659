"""Benchmark: map throughput on dask.distributed, in one run on one machine.

1. An analytic map of >= 1000 points (shifted circle, omega x mu) on 1 and on 2 local dask workers, and in
   this process: points/s and the speed-up (the target is >= 1.8x with two workers on two cores). The series
   alternate ``--repeats`` times and the shortest of each is compared (a shared machine's slow spells hit
   all); the machine's own scaling is printed beside it: two bare processes on half the grid each, no dask.
2. The executor's overhead against a bare loop on one core: the same points through a one-worker
   dask cluster and through ``for p in points: fn(p)``.
3. MuJoCo: a small map on 1 and 2 workers (points/s).

Each map runs into a fresh temporary directory (nothing reused). Worker start-up is timed separately.

    python scripts/bench_maps.py [--points 1000] [--mujoco-points 8] [--repeats 3]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from analytic import RobotParams
from snake_mj.studies.executor import PointPool, shutdown
from snake_mj.studies.maps import Axis, MapPoint, map_grid
from snake_mj.studies.params import GaitSpec
from snake_mj.studies.sweep import sweep


def _axes(points: int) -> tuple[Axis, Axis]:
    nx = max(2, math.isqrt(points))
    ny = max(2, math.ceil(points / nx))
    return (Axis("omega", 2.0, 2.0 + 0.05 * (nx - 1), 0.05), Axis("mu", 0.1, 0.1 + 0.002 * (ny - 1), 0.002))


def _map(point: MapPoint, grid: list, workers: int, scheduler: str | None = None) -> float:
    """Seconds to compute the whole grid into a fresh file (workers started beforehand). workers = 1 without a
    scheduler: in this process; ``scheduler``: on that cluster."""
    if workers > 1 and scheduler is None:
        with PointPool(point, workers, quiet=True):
            pass  # start (and keep) the embedded cluster outside the timing
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        out = sweep(point, grid, Path(d) / "map.csv", key=(point.x, point.y), jobs=workers, progress=False,
                    scheduler=scheduler)
        dt = time.perf_counter() - t
    bad = sum(str(r["converged"]) != "True" for r in out.rows)
    if bad:
        print(f"  ({bad} points failed or did not converge)")
    return dt


def _one_worker_cluster():
    """A LocalCluster of one single-threaded worker process with the embedded cluster's settings."""
    import dask
    from dask.distributed import LocalCluster

    from snake_mj.studies.executor import EMBEDDED_CLUSTER_CONFIG

    with dask.config.set(EMBEDDED_CLUSTER_CONFIG):
        return LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                            silence_logs=50, memory_limit=0)


def _bare_half(args: tuple) -> float:
    """Seconds for a bare loop over some points in a fresh process (the machine's own two-core scaling)."""
    point, points = args
    point.warm()
    t = time.perf_counter()
    for p in points:
        point(p)
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--mujoco-points", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3,
                    help="alternate the 1- and 2-worker maps this many times; the shortest of each is compared")
    a = ap.parse_args(argv)

    x, y = _axes(a.points)
    grid = map_grid(x, y)
    point = MapPoint("analytic", RobotParams(), GaitSpec("shifted-circle"), 1.0, "omega", "mu")
    point.warm()
    t = time.perf_counter()
    with PointPool(point, 2, quiet=True):
        pass
    print(f"2 local dask workers started in {time.perf_counter() - t:.2f} s")
    # Alternated, so that a slow spell of the shared machine hits every series; the shortest run of each is the
    # least disturbed one. "1 worker" is one dask worker process (like for like with the two); the loop in this
    # process is shown beside it (this process also holds the client, the file and dask's threads).
    one = _one_worker_cluster()
    series = {"1 worker": (1, one.scheduler_address), "2 workers": (2, None), "this process": (1, None)}
    times: dict[str, list[float]] = {k: [] for k in series}
    for _ in range(max(1, a.repeats)):
        for name, (w, address) in series.items():
            times[name].append(_map(point, grid, w, address))
    for name, ts in times.items():
        print(f"analytic map, {len(grid)} points, {name}: {min(ts):.2f} s, {len(grid) / min(ts):.1f} points/s "
              f"(runs: {', '.join(f'{t:.2f}' for t in ts)} s)")
    for base in ("1 worker", "this process"):
        pairs = [t1 / t2 for t1, t2 in zip(times[base], times["2 workers"])]
        print(f"speed-up of 2 workers over {base}: {min(times[base]) / min(times['2 workers']):.2f}x (shortest "
              f"against shortest; run by run: {', '.join(f'{r:.2f}' for r in pairs)})")
    # The ceiling: the same grid in two halves by two bare processes at once (no dask, no file).
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(2) as procs:
        procs.map(_bare_half, [(point, grid[:4]), (point, grid[4:8])])  # imports and kernels loaded
        t = time.perf_counter()
        procs.map(_bare_half, [(point, grid[0::2]), (point, grid[1::2])], chunksize=1)
        both = time.perf_counter() - t
    print(f"the machine's own scaling: two bare processes on half the grid each take {both:.2f} s, "
          f"{min(times['1 worker']) / both:.2f}x the 1-worker map")

    # Executor overhead: a one-worker dask cluster (the embedded cluster's settings) against a bare loop on the
    # same points, alternated.
    from dask.distributed import Client

    sub = grid[: min(len(grid), 300)]
    bare_ts, via_ts = [], []
    with one, Client(one) as client:
        client.submit(point.warm).result()
        for _ in range(max(1, a.repeats)):
            t = time.perf_counter()
            for p in sub:
                point(p)
            bare_ts.append(time.perf_counter() - t)
            with PointPool(point, 1, scheduler=one.scheduler_address, quiet=True) as pool:
                t = time.perf_counter()
                n = sum(1 for _ in pool.results(sub))
                via_ts.append(time.perf_counter() - t)
    bare, via = min(bare_ts), min(via_ts)
    print(f"executor overhead, {n} points on one core: bare loop {bare:.2f} s, one dask worker {via:.2f} s "
          f"({100 * (via / bare - 1):+.1f}%; runs: bare {', '.join(f'{t:.2f}' for t in bare_ts)}, "
          f"dask {', '.join(f'{t:.2f}' for t in via_ts)})")

    if a.mujoco_points < 2:
        shutdown()
        return 0
    mj = MapPoint("mujoco", RobotParams(), GaitSpec("shifted-circle"), 1.0, "omega", "mu")
    mx, my = Axis("omega", 3.0, 3.0 + 0.5 * (a.mujoco_points // 2 - 1), 0.5), Axis("mu", 0.2, 0.25, 0.05)
    mgrid = map_grid(mx, my)
    for w in (1, 2):
        dt = _map(mj, mgrid, w)
        print(f"mujoco map, {len(mgrid)} points, {w} worker(s): {dt:.1f} s, {len(mgrid) / dt:.2f} points/s")
    shutdown()
    print("MuJoCo points batched in one rollout per period: scripts/bench_mujoco.py (batch section)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
