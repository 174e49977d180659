"""One entry point per engine: (engine name, robot, gait) -> PeriodicResult / periodic --json dict.

MuJoCo is imported only when the mujoco engine is asked for, so the analytic engine works
without it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, is_dataclass

from analytic.gaits import AnyGait
from analytic.robot import Robot, robot_identity
from analytic.trajectory import PeriodicResult

ENGINES = ("analytic", "mujoco", "smooth", "timestep")


METHODS = ("fixed-point", "transient")


def run_periodic(engine: str, robot: Robot, gait: AnyGait, method: str = "fixed-point", **kw) -> PeriodicResult:
    """The periodic steady state of ``gait`` on ``robot`` from the named engine.

    method (analytic engine only): "fixed-point" - Newton on the hybrid Poincare map, with Floquet
    multipliers (analytic.poincare, the default); "transient" - period after period until the
    section state repeats (analytic.periodic, the paper's way; the checked reference).
    The smooth-friction engine (analytic.smooth; ``kw``: SmoothOptions fields) takes the same two:
    Newton on its Poincare map, or period after period. The time-stepping engine (analytic.timestep;
    ``kw``: TimestepOptions fields) finds the fixed point of its period map; it has no transient method.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    res = _run(engine, robot, gait, method, kw)
    from analytic.metrics import friction_usage, normal_force_ratio

    res.info.setdefault("normal_force_ratio", normal_force_ratio(res.trajectory, robot))
    res.info.setdefault("friction_usage", friction_usage(res.trajectory, robot))
    return res


def _run(engine: str, robot: Robot, gait: AnyGait, method: str, kw: dict) -> PeriodicResult:
    if engine == "analytic":
        if method == "transient":
            from analytic.periodic import periodic_solution

            return periodic_solution(robot, gait, **kw)
        from analytic.poincare import periodic_fixed_point

        return periodic_fixed_point(robot, gait, **kw)
    if engine == "smooth":
        from analytic.smooth import smooth_periodic

        return smooth_periodic(robot, gait, method="transient" if method == "transient" else "newton", **kw)
    if engine == "timestep":
        if method == "transient":
            raise ValueError("--engine timestep finds the fixed point of its period map: --method transient "
                             "is the hybrid and smooth engines' option")
        from analytic.timestep import timestep_periodic

        return timestep_periodic(robot, gait, **kw)
    if engine == "mujoco":
        from snake_mj.mujoco_engine.sim import periodic

        return periodic(robot, gait, **kw)
    raise ValueError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")


@dataclass(frozen=True)
class PeriodicPoint:
    """Picklable omega -> periodic --json dict, for sweeps and root-finding (``param`` = omega or beta)."""

    engine: str
    robot: Robot
    gait: AnyGait
    param: str = "omega"
    options: tuple = ()
    method: str = "fixed-point"

    def identity(self) -> dict:
        """What a cached result depends on (snake_mj.studies.sweep refuses to mix settings in one file)."""
        gait = dict(self.gait.identity())
        if self.param == "omega":
            gait["omega"] = None
        ident = {"engine": self.engine, "robot": robot_identity(self.robot), "param": self.param, "gait": gait,
                 "method": self.method if self.engine in ("analytic", "smooth") else None,
                 "options": [[k, _option_identity(v)] for k, v in self.options]}
        ident.update(engine_identity(self.engine))
        if self.param == "beta":  # amplitude presets: the betas are the sweep, not the identity
            ident["gait"].update(beta1=None, beta2=None)
        return ident

    def warm(self) -> None:
        """Compile (or load) the analytic engine's kernels in this process before workers start."""
        if self.engine == "analytic":
            warm_kernel()
        elif self.engine == "smooth":
            from analytic.smooth import warm

            warm()
        elif self.engine == "timestep":
            from analytic.timestep import warm as warm_timestep

            warm_timestep()

    def __call__(self, value: float) -> dict:
        if self.param == "omega":
            gait = self.gait.with_omega(value)
        elif self.param == "beta":
            from analytic.gaits import preset_gait

            gait = preset_gait(self.gait.name, self.gait.omega, beta=value)
        else:
            raise ValueError(f"unknown sweep parameter {self.param!r}")
        out = periodic_json(self.engine, self.robot, gait, self.method, self.options)
        out[self.param] = value
        return out


def _option_identity(v):
    """An engine option as plain JSON: its own identity() where it has one (e.g. PrototypeOptions), a
    dataclass's fields, or the value."""
    if hasattr(v, "identity"):
        return v.identity()
    return asdict(v) if is_dataclass(v) else v


def periodic_json(engine: str, robot: Robot, gait: AnyGait, method: str = "fixed-point", options: tuple = ()) -> dict:
    """The `snake periodic --json` dict of one point, with the residual and, if it did not converge, the reason."""
    res = run_periodic(engine, robot, gait, method=method, **dict(options))
    out = res.as_json()
    out["residual"] = res.info.get("residual")
    if res.info.get("reason"):
        out["reason"] = res.info["reason"]
    return out


def engine_identity(engine: str) -> dict:
    """What an engine's results depend on beyond the parameters: MuJoCo's version and the model file's hash."""
    if engine != "mujoco":
        return {}
    import hashlib

    import mujoco

    from snake_mj.mujoco_engine.model import MODEL_PATH

    return {"mujoco": mujoco.__version__, "model_sha256": hashlib.sha256(MODEL_PATH.read_bytes()).hexdigest()[:16]}


def warm_kernel() -> None:
    """Load the compiled analytic kernel in this process (before forking sweep workers); no-op without numba."""
    try:
        from analytic.fast_kernel import warm
    except ImportError:
        return
    warm()
