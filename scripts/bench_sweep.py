"""Benchmark (issue 21): a sweep as a user runs it, whole process, and what continuation saves.

1. `snake sweep --engine analytic --gait shifted-circle --omega-min 2 --omega-max 10 --omega-step 0.025
   --jobs 2` (321 points) as a subprocess, timed from exec to exit, into a fresh file each time: the default
   (worker threads, continuation along the sweep), the same on worker processes (SNAKE_DASK_WORKERS=processes:
   how every sweep ran before), one job, and the transient method (the paper's way: period after period) on
   the same grid - all in this one run, so the ratios compare like with like.
2. In this process, one job: Poincare maps per fixed point and seconds for the same 321 points with every
   point started cold (from the paper's initial condition) and continued (runs of neighbours, each fixed point
   started from the polynomial through its neighbours'), and the largest differences between the two sweeps
   (Delta d / l, Delta theta, slip %; section modes compared).

The kernels are loaded (compiled on a cold cache) by an untimed warm-up first. MuJoCo's points: see
scripts/bench_mujoco.py.

    python scripts/bench_sweep.py [--step 0.025] [--repeat 1]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from analytic import RobotParams, preset_gait
from snake_mj.studies.engines import PeriodicPoint
from snake_mj.studies.executor import PointPool
from snake_mj.studies.sweep import frange


def whole_process(step: float, jobs: int, method: str, env: dict, tmp: Path, tag: str) -> float:
    out = tmp / f"{tag}.csv"
    cmd = [sys.executable, "-m", "snake_mj.cli.main", "sweep", "--engine", "analytic", "--gait", "shifted-circle",
           "--omega-min", "2", "--omega-max", "10", "--omega-step", str(step), "--jobs", str(jobs),
           "--method", method, "--out", str(out)]
    t = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if done.returncode != 0:
        raise SystemExit(f"{tag}: exit {done.returncode}\n{done.stderr[-2000:]}")
    return wall


def in_process(step: float) -> None:
    robot, omegas = RobotParams(), frange(2.0, 10.0, step)
    runs = {}
    for cont in (False, True):
        fn = PeriodicPoint("analytic", robot, preset_gait("shifted-circle", omegas[0]), continuation=cont)
        t = time.perf_counter()
        with PointPool(fn, 1, quiet=True) as pool:
            runs[cont] = {p: res for p, res, _ in pool.results(omegas)}
        wall = time.perf_counter() - t
        maps = sum(r["periods"] for r in runs[cont].values() if r)
        label = "continued" if cont else "cold     "
        print(f"  {label}: {maps / len(omegas):5.2f} maps per fixed point ({maps} in all), {wall:5.2f} s, one job")
    dd = dth = ds = 0.0
    modes = 0
    for w in omegas:
        a, b = runs[False][w], runs[True][w]
        dd = max(dd, abs(a["delta_d_over_l"] - b["delta_d_over_l"]))
        dth = max(dth, abs(a["delta_theta"] - b["delta_theta"]))
        ds = max(ds, max(abs(x - y) for x, y in zip(a["slip_percent"], b["slip_percent"])))
        modes += a.get("section_mode") != b.get("section_mode")
    print(f"  cold vs continued: max |d Delta d/l| {dd:.1e}, max |d Delta theta| {dth:.1e}, max |d slip %| "
          f"{ds:.1e}, section modes differing: {modes}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=0.025)
    ap.add_argument("--repeat", type=int, default=1, help="timed runs of each variant (the best is printed)")
    a = ap.parse_args(argv)
    n = len(frange(2.0, 10.0, a.step))
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} before the run")
    base = {k: v for k, v in os.environ.items() if k != "SNAKE_DASK_WORKERS"}
    variants = [("default (threads, continuation), --jobs 2", 2, "fixed-point", base),
                ("worker processes, --jobs 2", 2, "fixed-point", dict(base, SNAKE_DASK_WORKERS="processes")),
                ("one job, --jobs 1", 1, "fixed-point", base),
                ("transient method, --jobs 2", 2, "transient", base)]
    with tempfile.TemporaryDirectory() as tmp:
        whole_process(1.0, 1, "fixed-point", base, Path(tmp), "warm")  # loads / compiles the kernels, untimed
        print(f"1. snake sweep, shifted circle, {n} points, whole process (best of {a.repeat}):")
        times = {}
        for k, (label, jobs, method, env) in enumerate(variants):
            times[label] = min(whole_process(a.step, jobs, method, env, Path(tmp), f"v{k}r{r}")
                               for r in range(a.repeat))
            print(f"  {label:<44} {times[label]:6.2f} s")
        first = variants[0][0]
        for label, *_ in variants[1:]:
            print(f"  {label:<44} / default: {times[label] / times[first]:.2f}x")
    print(f"2. the same {n} fixed points in this process:")
    in_process(a.step)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
