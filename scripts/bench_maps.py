"""Benchmark: map throughput on dask.distributed, in one run on one machine.

1. An analytic map of >= 1000 points (shifted circle, omega x mu) on 1 and on 2 local dask workers:
   points/s and the speed-up (the target is >= 1.8x with two workers on two cores). The 1- and 2-worker
   maps alternate ``--repeats`` times and the shortest of each is compared (a shared machine's slow spells
   hit both); the ceiling is printed beside it: two bare processes on half the grid each, no dask.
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


def _map(point: MapPoint, grid: list, workers: int) -> float:
    """Seconds to compute the whole grid into a fresh file (workers started beforehand)."""
    if workers > 1:
        with PointPool(point, workers, quiet=True):
            pass  # start (and keep) the embedded cluster outside the timing
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        out = sweep(point, grid, Path(d) / "map.csv", key=(point.x, point.y), jobs=workers, progress=False)
        dt = time.perf_counter() - t
    bad = sum(str(r["converged"]) != "True" for r in out.rows)
    if bad:
        print(f"  ({bad} points failed or did not converge)")
    return dt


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
    # Alternated, so that a slow spell of the shared machine hits both; the shortest run of each is the
    # least disturbed one.
    times: dict[int, list[float]] = {1: [], 2: []}
    for _ in range(max(1, a.repeats)):
        for w in (1, 2):
            times[w].append(_map(point, grid, w))
    for w, ts in times.items():
        print(f"analytic map, {len(grid)} points, {w} worker(s): {min(ts):.2f} s, {len(grid) / min(ts):.1f} points/s "
              f"(runs: {', '.join(f'{t:.2f}' for t in ts)} s)")
    pairs = [t1 / t2 for t1, t2 in zip(times[1], times[2])]
    print(f"speed-up with 2 workers: {min(times[1]) / min(times[2]):.2f}x (shortest against shortest; "
          f"run by run: {', '.join(f'{r:.2f}' for r in pairs)})")
    # The ceiling: the same grid in two halves by two bare processes at once (no dask, no file).
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(2) as procs:
        procs.map(_bare_half, [(point, grid[:4]), (point, grid[4:8])])  # imports and kernels loaded
        t = time.perf_counter()
        procs.map(_bare_half, [(point, grid[0::2]), (point, grid[1::2])], chunksize=1)
        both = time.perf_counter() - t
    print(f"the machine's own scaling: two bare processes on half the grid each take {both:.2f} s, "
          f"{min(times[1]) / both:.2f}x the 1-worker map")

    # Executor overhead: a one-worker dask cluster (the embedded cluster's settings) against a bare loop on the
    # same points, alternated.
    import dask
    from dask.distributed import Client, LocalCluster

    from snake_mj.studies.executor import EMBEDDED_WORKER_CONFIG

    sub = grid[: min(len(grid), 300)]
    bare_ts, via_ts = [], []
    with dask.config.set(EMBEDDED_WORKER_CONFIG), LocalCluster(n_workers=1, threads_per_worker=1,
                                                               dashboard_address=None, silence_logs=50) as cluster:
        with Client(cluster) as client:
            client.submit(point.warm).result()
            for _ in range(max(1, a.repeats)):
                t = time.perf_counter()
                for p in sub:
                    point(p)
                bare_ts.append(time.perf_counter() - t)
                with PointPool(point, 1, scheduler=cluster.scheduler_address, quiet=True) as pool:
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
