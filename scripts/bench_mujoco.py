"""Steps/s of snake_mj's runner against a bare mujoco.rollout of the same model and controls.

Both are timed in this run on the same compiled model, initial state and control sequence; the
runner's time includes building the controls, the rollout, the end-sample forward pass and the
conversion to a Trajectory (lambda_i, v_i, slip flags). Prints the ratio (target >= 0.9).

    python scripts/bench_mujoco.py [--omega 3.6] [--periods 10] [--repeat 3]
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
    a = ap.parse_args()
    bare, ours = bench(a.omega, a.periods, a.repeat)
    print(f"bare mujoco.rollout: {bare:,.0f} steps/s")
    print(f"snake_mj runner:     {ours:,.0f} steps/s")
    print(f"ratio runner/bare:   {ours / bare:.3f}")


if __name__ == "__main__":
    main()
