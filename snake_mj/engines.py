"""One entry point per engine: (engine name, robot, gait) -> PeriodicResult / periodic --json dict.

MuJoCo is imported only when the mujoco engine is asked for, so the analytic engine works
without it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from analytic.gaits import Gait
from analytic.robot import RobotParams
from analytic.trajectory import PeriodicResult

ENGINES = ("analytic", "mujoco")


def run_periodic(engine: str, robot: RobotParams, gait: Gait, **kw) -> PeriodicResult:
    """The periodic steady state of ``gait`` on ``robot`` from the named engine."""
    if engine == "analytic":
        from analytic.periodic import periodic_solution

        return periodic_solution(robot, gait, **kw)
    if engine == "mujoco":
        from snake_mj.sim import periodic

        return periodic(robot, gait, **kw)
    raise ValueError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")


@dataclass(frozen=True)
class PeriodicPoint:
    """Picklable omega -> periodic --json dict, for sweeps and root-finding (``param`` = omega or beta)."""

    engine: str
    robot: RobotParams
    gait: Gait
    param: str = "omega"
    options: tuple = ()

    def __call__(self, value: float) -> dict:
        if self.param == "omega":
            gait = self.gait.with_omega(value)
        elif self.param == "beta":
            from analytic.gaits import preset_gait

            gait = preset_gait(self.gait.name, self.gait.omega, beta=value)
        else:
            raise ValueError(f"unknown sweep parameter {self.param!r}")
        res = run_periodic(self.engine, self.robot, gait, **dict(self.options))
        out = res.as_json()
        out["residual"] = res.info.get("residual")
        out[self.param] = value
        return out


def with_gait(point: PeriodicPoint, gait: Gait) -> PeriodicPoint:
    return replace(point, gait=gait)
