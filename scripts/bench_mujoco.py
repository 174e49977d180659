"""Steps/s of snake_mj's runner against a bare mujoco.rollout of the same model and controls.

Both are timed in this run on the same compiled model, initial state and control sequence; the
runner's time includes building the controls, the rollout, the end-sample forward pass and the
conversion to a Trajectory (lambda_i, v_i, slip flags). Prints the ratio (target >= 0.9).

Then seconds per periodic point (mean, max) and periods to settle over the report's omega grids of the paper's
three gaits (shifted circle, ellipse, circle; snake_mj.studies.compare.PLANS), one process, from the paper's
initial condition, from the hybrid orbit's body velocity only (issue 10) and from the default start (the hybrid
orbit as a whole state, issue 21), with the largest relative Delta d difference from the paper-start runs, and the
default start's floor: its mean if every point settled in the fewest periods the convergence test allows.

Then the same 8 periodic points (amplitude-ellipse, mu 0.2, 0.3 x beta 0.4, 0.6, at omega 4 and at omega 8)
one at a time (sim.periodic), and in one batch (snake_mj.mujoco_engine.batch.periodic_batch: one batched
rollout per period for each omega's 4 points) on 1 and on 2 threads: steps/s, points/s and whether the
batch's Delta d equals the single runs' to the bit. One process; the batch's threads share its cores.

    python scripts/bench_mujoco.py [--omega 3.6] [--periods 10] [--repeat 3] [--no-sweep] [--no-batch]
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
    ap.add_argument("--no-batch", action="store_true", help="skip the one-at-a-time vs batched points")
    a = ap.parse_args()
    bare, ours = bench(a.omega, a.periods, a.repeat)
    print(f"bare mujoco.rollout: {bare:,.0f} steps/s")
    print(f"snake_mj runner:     {ours:,.0f} steps/s")
    print(f"ratio runner/bare:   {ours / bare:.3f}")
    if not a.no_sweep:
        starts()
    if not a.no_batch:
        batches()


def starts() -> None:
    """Seconds per point and periods to settle of the paper's three gaits over the report's omega grids, from (a) the
    paper's start, (b) the hybrid orbit's body velocity only (the hybrid start before issue 21), (c) the default
    (the hybrid orbit as a whole state after a lead-in), one process; the largest relative Delta d difference."""
    from snake_mj.mujoco_engine.sim import MIN_PERIODS, periodic
    from snake_mj.studies.compare import PLANS

    robot = RobotParams()
    cases = [(name, w) for name in ("shifted-circle", "ellipse", "circle") for w in PLANS[name].default]
    periodic(robot, preset_gait("ellipse", 4.0), max_periods=2)  # warm-up: imports, the hybrid kernel
    runs, walls = {}, {}
    for start in ("paper", "hybrid-velocity", "hybrid"):
        runs[start], walls[start] = [], []
        for name, w in cases:
            t = time.perf_counter()
            runs[start].append(periodic(robot, preset_gait(name, w), start=start))
            walls[start].append(time.perf_counter() - t)
    for name in ("shifted-circle", "ellipse", "circle", "all"):
        idx = [i for i, (g, _) in enumerate(cases) if name in (g, "all")]
        print(f"{name} ({len(idx)} points):")
        for start in runs:
            s = [walls[start][i] for i in idx]
            per = [runs[start][i].periods for i in idx]
            bad = sum(not runs[start][i].converged for i in idx)
            print(f"  {start:>15}: {sum(s) / len(s):.3f} s/point mean, {max(s):.3f} max; {sum(per)} periods "
                  f"({' '.join(map(str, per))}){f'; {bad} not converged' if bad else ''}")
    # The floor of the default start: every point settled in its first MIN_PERIODS periods, each point's whole wall
    # time (model build, hybrid orbit, lead-in and all) scaled down with its periods - a lower bound of the mean.
    low = MIN_PERIODS["hybrid"]
    floor = [w * low / max(r.periods, low) for w, r in zip(walls["hybrid"], runs["hybrid"])]
    print(f"floor of the default start (every point in {low} periods, at this run's step rate): "
          f"{sum(floor) / len(floor):.3f} s/point mean (a lower bound)")
    ref = runs["paper"]
    for start in ("hybrid-velocity", "hybrid"):
        rel = max(abs(h.metrics.delta_d_over_l / p.metrics.delta_d_over_l - 1) for p, h in zip(ref, runs[start]))
        print(f"largest relative Delta d difference, {start} start vs paper start: {rel:.2e}")


def batches() -> None:
    """8 points one at a time vs one periodic_batch on 1 and 2 threads: steps/s, points/s, same Delta d."""
    from snake_mj.mujoco_engine.batch import periodic_batch
    from snake_mj.mujoco_engine.sim import periodic

    cases = [(RobotParams(mu0=mu, mu1=mu, mu2=mu), preset_gait("amplitude-ellipse", w, beta))
             for w in (4.0, 8.0) for mu in (0.2, 0.3) for beta in (0.4, 0.6)]
    runs = {}
    periodic(*cases[0], max_periods=2, min_periods=2)  # warm-up: the first model build in this process
    t = time.perf_counter()
    runs["one at a time"] = [periodic(robot, gait) for robot, gait in cases]  # the default start, as the batch
    walls = {"one at a time": time.perf_counter() - t}
    for nthread in (1, 2):
        name = f"batch, nthread={nthread}"
        t = time.perf_counter()
        runs[name] = periodic_batch(cases, nthread=nthread)
        walls[name] = time.perf_counter() - t
    ref = runs["one at a time"]
    steps = sum(r.periods * r.info["steps_per_period"] for r in ref)
    print(f"{len(cases)} points ({steps:,} steps, {sum(r.periods for r in ref)} periods):")
    for name, res in runs.items():
        same = all(not isinstance(b, Exception) and b.metrics.delta_d_over_l == a.metrics.delta_d_over_l
                   and b.periods == a.periods for a, b in zip(ref, res))
        print(f"  {name:>15}: {steps / walls[name]:,.0f} steps/s, {len(cases) / walls[name]:.2f} points/s "
              f"({walls[name]:.2f} s; Delta d and periods {'bitwise equal' if same else 'DIFFER'})")


if __name__ == "__main__":
    main()
