"""Convergence of the smooth-friction engine to the hybrid model as the regularisation vanishes.

For each case (the paper's three-link robot: the shifted circle at omega = 3.6 and 10 rad/s, the ellipse at
4.8) the periodic orbit of the smooth engine (analytic.smooth, regularised Coulomb law) is found at slip
velocities v_s over several decades and held against the hybrid model's (analytic engine, fixed point):
the relative error of Delta d / l, the slip % error (largest over the wheels, in percentage points), the
fitted convergence rate (least-squares slope of log |error| against log v_s) and the v_s at which Delta d
disagrees by 1 % (log-log interpolation between the bracketing points, or the fitted power law outside the
range, flagged). ``smooth_convergence`` returns a dataclass; ``as_dict`` its JSON form.

The default grid (v_s = 1e-3 .. 1e-6 m/s, one point a decade) costs about 20 s of CPU on one core and
runs inside ``snake report``; ``full=True`` takes half-decade steps from 1e-2 m/s. ``circle_limit`` is the
circle gait at omega = 6 (item 4 of the study): the smooth engine's Delta d / l and slip % as v_s -> 0
against the hybrid model's value there.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from analytic.gaits import preset_gait
from analytic.robot import Robot, RobotParams
from snake_mj.studies.engines import run_periodic

#: (gait, omega) of the study.
CASES = (("shifted-circle", 3.6), ("shifted-circle", 10.0), ("ellipse", 4.8))
DEFAULT_SLIP_VELOCITIES = (1e-3, 1e-4, 1e-5, 1e-6)
FULL_SLIP_VELOCITIES = tuple(10.0 ** (-k / 2) for k in range(4, 13))  # 1e-2 .. 1e-6 m/s, half decades
#: The disagreement in Delta d / l at which ``vs_at_1pct`` is read off.
TARGET = 0.01


@dataclass
class SmoothPoint:
    """One smooth-engine orbit at slip velocity v_s [m/s] and its errors against the hybrid model."""

    slip_velocity: float
    delta_d_over_l: float
    rel_error: float            # (Delta d_smooth - Delta d_hybrid) / Delta d_hybrid
    slip_percent: list[float]
    slip_error: float           # max_i |slip_i smooth - slip_i hybrid| [percentage points]
    converged: bool
    periods: int
    wall_s: float
    floquet: list | None = None


@dataclass
class CaseResult:
    """One gait and frequency: the hybrid reference, the smooth points, and the fitted convergence."""

    gait: str
    omega: float
    hybrid_delta_d_over_l: float
    hybrid_slip_percent: list[float]
    hybrid_floquet: list | None
    points: list[SmoothPoint]
    rate: float                 # d log|rel_error| / d log v_s (least squares)
    slip_rate: float            # the same for slip_error
    vs_at_1pct: float | None    # v_s [m/s] where |rel_error| = 1 %
    vs_at_1pct_extrapolated: bool


@dataclass
class ConvergenceStudy:
    law: str
    full: bool
    cases: list[CaseResult]
    wall_s: float
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        """JSON-able dict (NaN as None)."""
        return _json_safe(asdict(self))


def _json_safe(x):
    if isinstance(x, float):
        return None if not math.isfinite(x) else x
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


def loglog_slope(xs, ys) -> float:
    """Least-squares slope of log y against log x over the pairs with x, y > 0 (NaN if fewer than two)."""
    pts = [(math.log(x), math.log(y)) for x, y in zip(xs, ys) if x > 0 and y > 0 and math.isfinite(y)]
    if len(pts) < 2:
        return math.nan
    a = np.array(pts)
    return float(np.polyfit(a[:, 0], a[:, 1], 1)[0])


def crossing_velocity(xs, ys, target: float = TARGET) -> tuple[float | None, bool]:
    """(x where y = target, extrapolated?) for y(x) sampled at xs: log-log interpolation between the first
    bracketing pair from small x up; outside the sampled range the power law fitted to all points."""
    pts = sorted((x, y) for x, y in zip(xs, ys) if x > 0 and y > 0 and math.isfinite(y))
    for (x0, y0), (x1, y1) in zip(pts, pts[1:]):
        if (y0 - target) * (y1 - target) <= 0 and y0 != y1:
            f = (math.log(target) - math.log(y0)) / (math.log(y1) - math.log(y0))
            return math.exp(math.log(x0) + f * (math.log(x1) - math.log(x0))), False
    if len(pts) < 2:
        return None, False
    a = np.log(np.array(pts))
    slope, icpt = np.polyfit(a[:, 0], a[:, 1], 1)
    if slope <= 0:
        return None, False
    return float(math.exp((math.log(target) - icpt) / slope)), True


@dataclass(frozen=True)
class SmoothRun:
    """Picklable (gait, omega, v_s) -> the smooth engine's orbit as a plain dict (for the study's executor)."""

    robot: Robot
    law: str = "coulomb"
    smooth_kw: tuple = ()

    def __call__(self, point: tuple) -> dict:
        gait_name, omega, vs = point
        res = run_periodic("smooth", self.robot, preset_gait(gait_name, omega), law=self.law, slip_velocity=vs,
                           **dict(self.smooth_kw))
        return {"delta_d_over_l": res.metrics.delta_d_over_l, "slip_percent": list(res.metrics.slip_percent),
                "converged": bool(res.converged), "periods": res.periods, "wall_s": res.wall_s,
                "floquet": res.info.get("floquet")}


def convergence_case(robot: Robot, gait_name: str, omega: float, slip_velocities, law: str = "coulomb",
                     ref=None, runs: dict | None = None, **smooth_kw) -> CaseResult:
    """The hybrid reference (``ref``, or computed: analytic engine, fixed point) and the smooth engine at each
    v_s for one preset gait (``smooth_kw``: further SmoothOptions fields, e.g. cornering_stiffness); ``runs``:
    the smooth orbits already computed ({v_s: SmoothRun's dict, or an error string}), else run here."""
    gait = preset_gait(gait_name, omega)
    ref = ref or run_periodic("analytic", robot, gait)
    if not ref.converged:
        raise RuntimeError(f"the hybrid reference did not converge ({gait_name}, omega = {omega}): "
                           f"{ref.info.get('reason')}")
    d0, s0 = ref.metrics.delta_d_over_l, np.array(ref.metrics.slip_percent)
    if not d0 > 0:
        raise ValueError(f"{gait_name} at omega = {omega} does not move in the hybrid model (Delta d = {d0!r}): "
                         "no relative error to measure")
    run = SmoothRun(robot, law, tuple(sorted(smooth_kw.items())))
    points = []
    for vs in slip_velocities:
        r = runs[vs] if runs is not None else run((gait_name, omega, vs))
        if isinstance(r, str):  # the run failed: kept as a non-converged point with no numbers
            r = {"delta_d_over_l": math.nan, "slip_percent": [math.nan] * len(s0), "converged": False, "periods": 0,
                 "wall_s": 0.0, "floquet": None, "error": r}
        points.append(SmoothPoint(
            slip_velocity=float(vs), delta_d_over_l=r["delta_d_over_l"], rel_error=(r["delta_d_over_l"] - d0) / d0,
            slip_percent=list(r["slip_percent"]),
            slip_error=float(np.max(np.abs(np.array(r["slip_percent"]) - s0))),
            converged=r["converged"], periods=r["periods"], wall_s=r["wall_s"], floquet=r["floquet"]))
    good = [p for p in points if p.converged]  # a non-converged point is listed, never fitted
    xs = [p.slip_velocity for p in good]
    vs1, extrap = crossing_velocity(xs, [abs(p.rel_error) for p in good])
    return CaseResult(gait=gait_name, omega=omega, hybrid_delta_d_over_l=d0, hybrid_slip_percent=list(s0),
                      hybrid_floquet=ref.info.get("floquet"), points=points,
                      rate=loglog_slope(xs, [abs(p.rel_error) for p in good]),
                      slip_rate=loglog_slope(xs, [p.slip_error for p in good]),
                      vs_at_1pct=vs1, vs_at_1pct_extrapolated=extrap)


def smooth_convergence(full: bool = False, robot: Robot | None = None, law: str = "coulomb",
                       slip_velocities=None, cases=CASES, jobs: int = 1) -> ConvergenceStudy:
    """The convergence study over ``cases`` (module docstring); ``slip_velocities`` overrides the grid; ``jobs``
    > 1 runs the smooth orbits on the study executor (snake_mj.studies.executor: dask workers)."""
    start = time.perf_counter()
    robot = robot or RobotParams()
    vs = tuple(slip_velocities or (FULL_SLIP_VELOCITIES if full else DEFAULT_SLIP_VELOCITIES))
    if not vs or any(not (math.isfinite(v) and v > 0) for v in vs):
        raise ValueError(f"slip_velocities must be finite and > 0, got {vs!r}")
    runs: dict = {}
    if jobs > 1:
        from snake_mj.studies.executor import PointPool

        with PointPool(SmoothRun(robot, law), jobs, quiet=True) as pool:
            for p, res, err in pool.results([(g, w, v) for g, w in cases for v in vs]):
                runs.setdefault((p[0], p[1]), {})[p[2]] = res if res is not None else err
    out = [convergence_case(robot, g, w, vs, law=law, runs=runs.get((g, w))) for g, w in cases]
    notes = [f"{c.gait} omega = {c.omega}: v_s = {p.slip_velocity:g} did not converge"
             for c in out for p in c.points if not p.converged]
    return ConvergenceStudy(law=law, full=full, cases=out, wall_s=time.perf_counter() - start, notes=notes)


@dataclass
class CircleLimit:
    """The circle gait (alpha = 0, beta1 = beta2 = 0.3 pi) at one frequency: the hybrid model and the smooth
    engine as v_s -> 0."""

    omega: float
    hybrid: dict                # the hybrid model's periodic --json dict
    points: list[SmoothPoint]
    rate: float

    def as_dict(self) -> dict:
        return _json_safe(asdict(self))


def circle_limit(omega: float = 6.0, slip_velocities=(1e-3, 1e-4, 1e-5, 1e-6), robot: Robot | None = None
                 ) -> CircleLimit:
    """The circle gait at ``omega``, where the rigid Coulomb model had a Painleve-type difficulty (docs/design.md,
    "The circle gait"): what the smooth engine gives as v_s -> 0, against the hybrid model's orbit."""
    robot = robot or RobotParams()
    ref = run_periodic("analytic", robot, preset_gait("circle", omega))
    case = convergence_case(robot, "circle", omega, slip_velocities, ref=ref)
    return CircleLimit(omega=omega, hybrid=ref.as_json(), points=case.points, rate=case.rate)
