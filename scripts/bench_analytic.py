"""Benchmark: the 81-point shifted-circle sweep (omega 2..10 step 0.1) by the transient method and by
the Poincare fixed-point method, in one run, on the same machine, with the same number of processes.

Prints both wall times, their ratio and the largest |Delta d/l| difference between the two sweeps
(the fixed-point sweep must agree to < 1e-6). The compiled kernel is loaded (or compiled, on a
cold cache) before the timed sweeps and its cost printed separately. The dask workers are spawned
processes, so each loads the kernel and imports each method's modules itself (0.5-0.8 s per
process): an untimed warm-up sweep of a few points per method does that first, so that the timed
sweeps measure the points, not the processes' one-off start (it would be most of the fixed-point
sweep's time).

Then the fixed-point sweep once more without the step cap (HybridOptions.max_step = T instead of T/64):
what the cap costs, since the compiled driver ignored max_step before both drivers read one options type.

Then the cost per point of longer chains: a wave-gait sweep (beta 0.5, lag pi/2, omega 3..6) of
N = 4 and N = 5 uniform chains by the fixed-point method, one process; and the cost of one compiled
evaluation of the physics (N = 3: the dynamics with one wheel slipping and all sticking, and the
projection mode selection makes per candidate), the unit everything above is built of.

The transient method runs the reference driver (scipy's solve_ivp) over the same compiled physics
(analytic.physics) as the fixed-point method's compiled driver: the ratio measures the drivers and
the method, not compiled against interpreted physics.

    python scripts/bench_analytic.py [--jobs 2] [--step 0.1]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from analytic import RobotParams, preset_gait
from snake_mj.studies.sweep import frange, run_sweep


@dataclass(frozen=True)
class Point:
    """One sweep point of ``method`` (picklable, with the ``warm`` the executor runs on every worker)."""

    method: str
    max_step: float | None = None  # HybridOptions.max_step (fraction of T); None: the default

    def warm(self) -> None:
        from snake_mj.studies.engines import warm_kernel

        warm_kernel()

    def __call__(self, omega: float) -> dict:
        return point(self.method, omega, self.max_step)


def point(method: str, omega: float, max_step: float | None = None) -> dict:
    """One sweep point, as the `snake sweep` rows want it (a periodic --json dict)."""
    from analytic.options import HybridOptions

    robot, gait = RobotParams(), preset_gait("shifted-circle", omega)
    options = None if max_step is None else HybridOptions(max_step=max_step)
    if method == "transient":
        from analytic.periodic import periodic_solution

        res = periodic_solution(robot, gait, options=options)
    else:
        from analytic.poincare import periodic_fixed_point

        res = periodic_fixed_point(robot, gait, options=options)
    from analytic.poincare import coulomb_violation

    out = res.as_json()
    out["residual"] = res.info.get("residual")
    out["method"] = res.info.get("method")
    out["coulomb"] = coulomb_violation(res.trajectory, robot, omega)
    return out


def uncapped_sweep(omegas: list[float], jobs: int, capped_s: float) -> None:
    """The fixed-point sweep again without the step cap (max_step = T): the compiled driver ran so before it
    honoured HybridOptions.max_step (T/64 by default), so this shows what the cap costs (same results expected)."""
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        rows = run_sweep(Point("fixed-point", 1.0), omegas, Path(d) / "uncapped.csv", jobs=jobs, progress=False)
        dt = time.perf_counter() - t
    bad = [r["omega"] for r in rows if str(r["converged"]) != "True"]
    print(f"fixed-point sweep without the T/64 step cap (max_step = T): {dt:.3f} s, the capped one "
          f"{capped_s / dt:.2f}x that ({len(bad)} not converged)")


def chain_point(n_links: int, omega: float) -> dict:
    """A wave-gait point of a uniform chain of ``n_links`` (fixed point)."""
    from analytic.gaits import wave_gait
    from analytic.poincare import periodic_fixed_point
    from analytic.robot import ChainParams

    res = periodic_fixed_point(ChainParams.uniform(n_links), wave_gait(n_links - 1, 0.5, math.pi / 2, omega))
    return res.as_json()


def chain_costs(step: float) -> None:
    """Seconds per fixed-point point for N = 4 and 5, one process (failed points counted, not timed apart)."""
    from analytic.hybrid import HybridSimulationError

    omegas = frange(3.0, 6.0, step * 5)
    for n in (4, 5):
        chain_point(n, 4.0)  # compile the specialisations for this chain size first
        t = time.perf_counter()
        bad = 0
        for w in omegas:
            try:
                bad += not chain_point(n, w)["converged"]
            except HybridSimulationError:
                bad += 1
        dt = time.perf_counter() - t
        print(f"N = {n} wave gait, {len(omegas)} points, fixed-point, 1 process: {dt / len(omegas) * 1e3:.1f} ms per "
              f"point ({bad} failed or not converged)")


def evaluation_costs(calls: int = 200_000) -> None:
    """Nanoseconds per compiled call of physics.rhs_mode and physics.project_to_sticking (N = 3, shifted circle)."""
    import numpy as np

    from analytic import physics
    from analytic.hybrid import initial_state
    from analytic.jit import HAVE_NUMBA, njit
    from analytic.options import HybridOptions

    if not HAVE_NUMBA:
        print("evaluation cost: numba is not installed (the physics runs as Python)")
        return

    @njit
    def rhs_loop(geo, gp, opt, y, mode, n, work):
        out, f = np.zeros((7, 3)), np.empty(6)
        for k in range(n):
            physics.rhs_mode(geo, gp, opt, 1e-4 * k, y, mode, f, out, work)
        return f[3]

    @njit
    def projection_loop(geo, gp, opt, y, mode, n, work):
        s = 0.0
        for k in range(n):
            s += physics.project_to_sticking(geo, gp, 1e-4 * k, y, mode, work, opt)[3]
        return s

    robot, gait = RobotParams(), preset_gait("shifted-circle", 5.0)
    geo, gp, opt = physics.pack_chain(robot), physics.pack_gait(gait), HybridOptions().as_array()
    y, work = initial_state(robot, gait), physics.make_work(geo)
    for label, loop, mode in (("dynamics, wheel 1 slipping", rhs_loop, (0, 1, 0)),
                              ("dynamics, all sticking (Eq. 6 manifold)", rhs_loop, (0, 0, 0)),
                              ("projection onto wheels 0, 2 sticking", projection_loop, (0, 1, 0))):
        m = np.array(mode, np.int64)
        loop(geo, gp, opt, y, m, 10, work)  # compile
        best = math.inf
        for _ in range(3):
            t = time.perf_counter()
            loop(geo, gp, opt, y, m, calls, work)
            best = min(best, time.perf_counter() - t)
        print(f"one compiled evaluation, N = 3, {label}: {best / calls * 1e9:.0f} ns (shortest of 3 x {calls:,})")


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
        t = time.perf_counter()
        for method in ("transient", "fixed-point"):  # the workers' one-off start (module imports, kernel load)
            run_sweep(Point(method), omegas[:2 * a.jobs], Path(d) / f"warm-{method}.csv", jobs=a.jobs, progress=False)
        t_warm = time.perf_counter() - t
        times, rows = {}, {}
        for method in ("transient", "fixed-point"):
            t = time.perf_counter()
            rows[method] = run_sweep(Point(method), omegas, Path(d) / f"{method}.csv", jobs=a.jobs, progress=False)
            times[method] = time.perf_counter() - t
    bad = {m: [r["omega"] for r in rs if str(r["converged"]) != "True"] for m, rs in rows.items()}
    diffs = {float(p["omega"]): abs(float(p["delta_d_over_l"]) - float(q["delta_d_over_l"]))
             for p, q in zip(rows["transient"], rows["fixed-point"])
             if p["delta_d_over_l"] != "" and q["delta_d_over_l"] != ""}
    w_max = max(diffs, key=diffs.get)
    ratio = times["transient"] / times["fixed-point"]
    print(f"kernel load/compile (before timing): {t_load:.2f} s; workers' start and warm-up sweeps "
          f"(before timing): {t_warm:.2f} s")
    print(f"{len(omegas)}-point sweep, {a.jobs} processes: transient {times['transient']:.2f} s, "
          f"fixed-point {times['fixed-point']:.3f} s, ratio {ratio:.1f}x, "
          f"max |Delta d/l difference| {diffs[w_max]:.2e} (omega {w_max:g})")
    print(f"not converged: transient {bad['transient'] or 'none'}, fixed-point {bad['fixed-point'] or 'none'}")
    # Where they differ, say which run breaks the friction law (Eq. 18-19): that one missed an event.
    big = [w for w, d in diffs.items() if d >= 1e-6]
    for w in big:
        c = {m: point(m, w)["coulomb"] for m in ("transient", "fixed-point")}
        print(f"  omega {w:g}: difference {diffs[w]:.2e}; Coulomb breach transient {c['transient']:.1e}, "
              f"fixed-point {c['fixed-point']:.1e}")
    rest = [d for w, d in diffs.items() if w not in big]
    if big:
        print(f"max difference over the other {len(rest)} points: {max(rest):.2e}")
    uncapped_sweep(omegas, a.jobs, times["fixed-point"])
    chain_costs(a.step)
    evaluation_costs()
    ok = diffs[w_max] < 1e-6 and not bad["fixed-point"] and len(diffs) == len(omegas)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
