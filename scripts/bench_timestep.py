"""Speed of the time-stepping engine (analytic.timestep): steps/s, one period, one converged point.

Prints, measured in this run (best of --repeat, one process, the kernel compiled first):
  - steps/s of the Moreau-Jean kernel on one period, the paper's robot (N = 3, shifted circle at 3.6 and 10 rad/s:
    sticking and slipping) and a five-link chain (wave gait), and the time of one three-link period at 10^4
    steps (goal: < 30 ms);
  - one fixed point at 4096 steps per period (the CLI default) and one converged point (--converge: Richardson
    on the jittered ladder, to its default tolerance), with the levels it needed and its error estimate
    (goal: Delta d to 1e-5 relative in < 2 s; the shifted circle's phase scatter makes 1e-5 need ~2.5e5 steps
    a period, docs/design.md).

    python scripts/bench_timestep.py [--repeat 3] [--no-converge]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from analytic.gaits import preset_gait, wave_gait
from analytic.robot import ChainParams, RobotParams
from analytic.timestep import TimestepOptions, TimeStepper, timestep_periodic, warm


def period_time(robot, gait, n: int, repeat: int) -> float:
    """Best wall time of one unrecorded period of n steps from a fixed section state."""
    st = TimeStepper(robot, gait, TimestepOptions(steps_per_period=n))
    xi = np.array([0.1, 0.0, 0.0])
    st.period_map(xi, 64)
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        st.period_map(xi, n)
        best = min(best, time.perf_counter() - t)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-converge", action="store_true")
    a = ap.parse_args()
    t = time.perf_counter()
    warm()
    print(f"kernel loaded / compiled in {time.perf_counter() - t:.1f} s")
    n = 10_000
    cases = [("N = 3, shifted circle 3.6", RobotParams(), preset_gait("shifted-circle", 3.6)),
             ("N = 3, shifted circle 10", RobotParams(), preset_gait("shifted-circle", 10.0)),
             ("N = 5, wave 0.5, pi/2, 4", ChainParams.uniform(5), wave_gait(4, 0.5, 0.5 * math.pi, 4.0))]
    for label, robot, gait in cases:
        s = period_time(robot, gait, n, a.repeat)
        print(f"{label:28s} one period of {n} steps: {1e3 * s:6.1f} ms  ({n / s / 1e6:.2f} M steps/s)")
    for label, kw in (("fixed point, n = 4096", {}), ("converged (--converge)", {"converge": True})):
        if a.no_converge and kw:
            continue
        for gname, w in (("shifted-circle", 3.6), ("ellipse", 4.8)):
            t = time.perf_counter()
            res = timestep_periodic(RobotParams(), preset_gait(gname, w), **kw)
            s = time.perf_counter() - t
            extra = ""
            if kw:
                lv = res.info["levels"]
                err = res.info.get("delta_d_error")
                extra = (f", {len(lv)} levels to n = {lv[-1]['steps_per_period']}, error estimate "
                         f"{err / res.metrics.delta_d_over_l:.1e} relative" if err else "")
            print(f"{label:24s} {gname} {w:g}: {s:6.2f} s, {res.periods} periods, Delta d / l "
                  f"{res.metrics.delta_d_over_l:.7f}, converged {res.converged}{extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
