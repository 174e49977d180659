"""Study: does MuJoCo's slip below the circle gait's slip onset converge to the rigid answer (no slip)?

Near the singular crossing phi1 = phi2 any constraint violation needs forces growing like 1 / det W_b,
so contact compliance may trigger slip the rigid hybrid model never sees (issue 12, item 3). This runs
the circle gait at omega = 1 and 3 rad/s (below its slip onset, 5.58 rad/s) on the MuJoCo engine while
varying one setting at a time: the contacts' normal/friction stiffness (solref time constant), the
timestep and the servo gains. It prints slip % per wheel and Delta d / l against the hybrid model's
exact no-slip value (Eq. 6).

    python scripts/study_circle_compliance.py
"""

from __future__ import annotations

import math

from analytic import RobotParams, preset_gait
from analytic.kinematics import kinematic_period_motion
from snake_mj.mujoco_engine.model import ModelOptions
from snake_mj.mujoco_engine.sim import SimOptions, periodic


def _contacts(timeconst: float) -> SimOptions:
    """Normal and friction rows of every wheel contact with one solref time constant [s] (critically damped)."""
    return SimOptions(model=ModelOptions(solref=(timeconst, 1.0), solreffriction=(timeconst, 1.0)))


SETTINGS = [
    ("model as shipped", SimOptions()),
    ("solref 0.01 (both rows)", _contacts(0.01)),
    ("solref 0.002 (both rows)", _contacts(0.002)),
    ("solref 0.0005 (both rows)", _contacts(0.0005)),
    ("dt_max 1e-4 (half the step)", SimOptions(dt_max=1e-4)),
    ("dt_max 5e-5", SimOptions(dt_max=5e-5)),
    ("servo gains / 10", SimOptions(model=ModelOptions(kp=4e3, kv=12.0))),
    ("servo gains x 4", SimOptions(model=ModelOptions(kp=1.6e5, kv=480.0))),
]


def main() -> int:
    robot = RobotParams()
    for omega in (1.0, 3.0):
        gait = preset_gait("circle", omega)
        exact = math.hypot(*kinematic_period_motion(robot, gait)[:2]) / robot.l
        print(f"circle gait, omega = {omega:g} rad/s: hybrid model (exact no-slip) Delta d / l = {exact:.5f}, "
              "no slip")
        for label, opts in SETTINGS:
            try:
                res = periodic(robot, gait, options=opts)
            except (ValueError, RuntimeError, ArithmeticError) as exc:
                print(f"  {label:36s} failed: {type(exc).__name__}: {exc}")
                continue
            m = res.metrics
            slip = " / ".join(f"{s:5.1f}" for s in m.slip_percent)
            print(f"  {label:36s} slip % {slip}   Delta d / l {m.delta_d_over_l:.5f} "
                  f"({100 * (m.delta_d_over_l / exact - 1):+.3f}%)   converged {res.converged}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
