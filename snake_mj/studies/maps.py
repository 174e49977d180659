"""Two-parameter maps: every (x, y) of a grid through one engine, written as it goes, on dask.

A map is a sweep whose points are (x, y) pairs (snake_mj.studies.sweep with a two-name key): the same
results store (validated rows, one writer, atomic writes, identity in map.meta.json - resuming with
other settings is refused) and the same executor (this machine's dask workers, or a scheduler).
``MapPoint`` evaluates one point exactly as `snake periodic` would with the same options.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from analytic.robot import Robot, robot_identity
from snake_mj.studies.engines import PeriodicPoint, continue_point, continues, engine_identity, releases_gil
from snake_mj.studies.params import MAP_PARAMS, GaitSpec, apply_params
from snake_mj.studies.sweep import MAX_POINTS, SweepOutcome, frange, sweep


@dataclass(frozen=True)
class Axis:
    """One map axis: a parameter name and its grid start:stop:step (stop included)."""

    name: str
    start: float
    stop: float
    step: float

    @classmethod
    def parse(cls, text: str, flag: str) -> Axis:
        """``name=start:stop:step`` (the --x / --y syntax); ValueError naming the flag."""
        try:
            name, rng = text.split("=", 1)
            start, stop, step = (float(v) for v in rng.split(":"))
        except ValueError:
            raise ValueError(f"{flag} {text!r}: expected NAME=START:STOP:STEP, e.g. omega=2:10:0.1") from None
        name = name.strip()
        if name not in MAP_PARAMS and not (name.startswith("alpha") and name[5:].isdigit()):
            raise ValueError(f"{flag} {text!r}: unknown parameter {name!r}; choose from {', '.join(MAP_PARAMS)}")
        return cls(name, start, stop, step)

    def values(self, flag: str) -> list[float]:
        return frange(self.start, self.stop, self.step, f"{flag} {self.name}=...:STEP")


def map_grid(x: Axis, y: Axis) -> list[tuple[float, float]]:
    """Every (x, y) of the two axes, x fastest; refuses more than MAX_POINTS points before building it."""
    if x.name == y.name:
        raise ValueError(f"--x and --y are both {x.name!r}: a map needs two different parameters")
    xs, ys = x.values("--x"), y.values("--y")
    if len(xs) * len(ys) > MAX_POINTS:
        raise ValueError(f"--x and --y give {len(xs)} x {len(ys)} = {len(xs) * len(ys):,} points; the limit is "
                         f"{MAX_POINTS:,}: use larger steps or narrower ranges")
    return [(a, b) for b in ys for a in xs]


@dataclass(frozen=True)
class MapPoint:
    """Picklable (x, y) -> the `periodic --json` dict of that point (a map's task)."""

    engine: str
    robot: Robot
    spec: GaitSpec
    omega: float
    x: str
    y: str
    method: str = "fixed-point"
    options: tuple = field(default=())
    #: Runs of neighbours along y, each fixed point started from its neighbours' (engines.continue_point).
    continuation: bool = True

    def identity(self) -> dict:
        ident = {"engine": self.engine, "robot": robot_identity(self.robot), "gait": self.spec.identity(),
                 "omega": None if "omega" in (self.x, self.y) else self.omega, "map": [self.x, self.y],
                 "method": self.method if self.engine == "analytic" else None,
                 "options": [list(o) for o in self.options]}
        ident.update(engine_identity(self.engine))
        return ident

    @property
    def releases_gil(self) -> bool:
        return releases_gil(self.engine, self.method)

    def warm(self) -> None:
        """Compile (or load) the engine's kernels in this process before workers start."""
        PeriodicPoint(self.engine, self.robot, None).warm()  # what the engine's points load (none for MuJoCo)

    def setting(self, xy: tuple[float, float]):
        """(robot, gait) at the point (x, y)."""
        return apply_params(self.robot, self.spec, self.omega, {self.x: xy[0], self.y: xy[1]})

    @property
    def continues(self) -> bool:
        """Whether the map hands this function runs of neighbours along y (:meth:`continue_from`)."""
        return self.continuation and continues(self.engine, self.method)

    def __call__(self, xy: tuple[float, float]) -> dict:
        return self.continue_from(xy, None)[0]

    def continue_from(self, xy: tuple[float, float], history):
        """(the periodic --json dict at (x, y), the history for its neighbour): engines.continue_point."""
        robot, gait = self.setting(xy)
        return continue_point(self.engine, robot, gait, self.method, self.options, xy, history)


def run_map(point: MapPoint, x: Axis, y: Axis, out_dir: Path, *, jobs: int = 1, scheduler: str | None = None,
            progress: bool = True) -> SweepOutcome:
    """Every grid point into OUT/map.csv (OUT/map.meta.json beside it); resumes, reusing finished points."""
    grid = map_grid(x, y)
    try:
        point.setting(grid[0])  # a bad combination fails here, once, not at every point
    except ValueError as exc:  # named by the axes that set it (a gait flag's name alone misleads for a map axis)
        raise ValueError(f"--x {x.name} / --y {y.name}: {exc}") from None
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return sweep(point, grid, out_dir / "map.csv", key=(x.name, y.name), jobs=jobs, scheduler=scheduler,
                 label=f"map {point.engine} {x.name} x {y.name}", progress=progress, meta=out_dir / "map.meta.json")
