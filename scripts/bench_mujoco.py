"""Steps/s of snake_mj's runner against a bare mujoco.rollout of the same model and controls.

Both are timed in this run on the same compiled model, initial state and control sequence; the
runner's time includes building the controls, the rollout, the end-sample forward pass and the
conversion to a Trajectory (lambda_i, v_i, slip flags). Prints the ratio (target >= 0.9).

Then points/s of periodic steady states over the shifted circle's sweep (omega 2..10 step 0.5, the report's
grid), one process: started from the paper's initial condition (the `snake periodic` default), and from the
hybrid model's periodic orbit with at least two periods (what compare and the ladder do; issue 10), with
the periods each needed and the largest relative Delta d difference between the two.

    python scripts/bench_mujoco.py [--omega 3.6] [--periods 10] [--repeat 3] [--no-sweep]
"""

from __future__ import annotations

import argparse
import time

from mujoco import rollout

from analytic import RobotParams, preset_gait
from snake_mj.mujoco_engine.sim import Runner


def bench(omega: float, periods: int, repeat: int) -> tuple[float, float]:
    """(bare steps/s, runner steps/s), best of ``repeat``."""
    runner = Runner(RobotParams(), preset_gait("shifted-circle", omega))
    s0 = runner.initial_state()
    nstep = periods * runner.n
    ctrl = runner.controls(0, nstep)
    bare, ours = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        rollout.rollout(runner.model, runner.data, s0[None], ctrl[None])
        bare.append(time.perf_counter() - t)
        t = time.perf_counter()
        raw, _, _ = runner.run(s0, None, 0, nstep)
        runner.trajectory(raw)
        ours.append(time.perf_counter() - t)
    return nstep / min(bare), nstep / min(ours)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--omega", type=float, default=3.6)
    ap.add_argument("--periods", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-sweep", action="store_true", help="skip the paper-start vs hybrid-start sweep")
    a = ap.parse_args()
    bare, ours = bench(a.omega, a.periods, a.repeat)
    print(f"bare mujoco.rollout: {bare:,.0f} steps/s")
    print(f"snake_mj runner:     {ours:,.0f} steps/s")
    print(f"ratio runner/bare:   {ours / bare:.3f}")
    if not a.no_sweep:
        starts()


def starts() -> None:
    """Points/s of the 17-point sweep from the paper's start and from the hybrid orbit, one process."""
    from snake_mj.mujoco_engine.sim import periodic
    from snake_mj.studies.sweep import frange

    robot, omegas = RobotParams(), frange(2.0, 10.0, 0.5)
    runs = {}
    for start, min_periods in (("paper", 3), ("hybrid", 2)):
        t = time.perf_counter()
        runs[start] = [periodic(robot, preset_gait("shifted-circle", w), start=start, min_periods=min_periods)
                       for w in omegas]
        wall = time.perf_counter() - t
        periods = sum(r.periods for r in runs[start])
        print(f"{start:>6} start: {len(omegas) / wall:.2f} points/s ({wall:.1f} s, {periods} periods in all, "
              f"{sum(not r.converged for r in runs[start])} not converged)")
    rel = max(abs(h.metrics.delta_d_over_l / p.metrics.delta_d_over_l - 1) for p, h in zip(runs["paper"],
                                                                                           runs["hybrid"]))
    print(f"largest relative Delta d difference, hybrid start vs paper start: {rel:.2e}")


if __name__ == "__main__":
    main()
