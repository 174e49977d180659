"""Benchmark: the 81-point shifted-circle sweep (omega 2..10 step 0.1) by the transient method and by
the Poincare fixed-point method, in one run, on the same machine, with the same number of processes.

Prints both wall times, their ratio and the largest |Delta d/l| difference between the two sweeps
(the fixed-point sweep must agree to < 1e-6). The compiled kernel is loaded (or compiled, on a
cold cache) before the timed sweeps and its cost printed separately: the worker processes are
forked after that, as a sweep started from the `snake` command would be.

    python scripts/bench_analytic.py [--jobs 2] [--step 0.1]
"""

from __future__ import annotations

import argparse
import functools
import math
import tempfile
import time
from pathlib import Path

from analytic import RobotParams, preset_gait
from analytic.sweep import frange, run_sweep


def point(method: str, omega: float) -> dict:
    """One sweep point, as the `snake sweep` rows want it (a periodic --json dict)."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", omega)
    if method == "transient":
        from analytic.periodic import periodic_solution

        res = periodic_solution(robot, gait)
    else:
        from analytic.poincare import periodic_fixed_point

        res = periodic_fixed_point(robot, gait)
    out = res.as_json()
    out["residual"] = res.info.get("residual")
    out["method"] = res.info.get("method")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--step", type=float, default=0.1)
    a = ap.parse_args(argv)
    omegas = frange(2.0, 10.0, a.step)

    t = time.perf_counter()
    point("fixed-point", 5.0)  # loads the compiled kernel (compiles it on a cold cache)
    t_load = time.perf_counter() - t

    with tempfile.TemporaryDirectory() as d:
        times, rows = {}, {}
        for method in ("transient", "fixed-point"):
            t = time.perf_counter()
            rows[method] = run_sweep(functools.partial(point, method), omegas, Path(d) / f"{method}.csv",
                                     jobs=a.jobs, progress=False)
            times[method] = time.perf_counter() - t
    bad = {m: [r["omega"] for r in rs if str(r["converged"]) != "True"] for m, rs in rows.items()}
    diffs = [abs(float(p["delta_d_over_l"]) - float(q["delta_d_over_l"]))
             for p, q in zip(rows["transient"], rows["fixed-point"]) if p["delta_d_over_l"] != "" != q["delta_d_over_l"]]
    max_diff = max(diffs) if diffs else math.nan
    ratio = times["transient"] / times["fixed-point"]
    print(f"kernel load/compile (before timing): {t_load:.2f} s")
    print(f"{len(omegas)}-point sweep, {a.jobs} processes: transient {times['transient']:.2f} s, "
          f"fixed-point {times['fixed-point']:.3f} s, ratio {ratio:.1f}x, "
          f"max |Delta d/l difference| {max_diff:.2e}")
    print(f"not converged: transient {bad['transient'] or 'none'}, fixed-point {bad['fixed-point'] or 'none'}")
    ok = max_diff < 1e-6 and not bad["fixed-point"] and len(diffs) == len(omegas)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
