"""The assumption ladder: from the paper's idealised robot to a prototype, one relaxation at a time.

Each rung is a MuJoCo model (snake_mj.mujoco_engine.prototype.PrototypeOptions) run over the same gaits
as the ideal model: the shifted circle's frequency sweep and the ellipse's. The rungs (issue 9):

  ideal    today's validation model: a slide per link (N_i = m_i g), point wheels, stiff servos;
  a        a free chain standing on a wheel pair per link, centres of mass at the axles (Delta z = 0);
  b        rung a with the centres of mass Delta z above the axles, Delta z / l in DZ_OVER_L;
  c        rung a with the prototype's wheel mass and spin inertia;
  d        rung a with the prototype's servo torque limit and bandwidth;
  e        the whole prototype (every relaxation at once).

Every rung after a adds one relaxation to rung a (a free chain is what a raised centre of mass needs),
so each shift from the ideal rung is that relaxation's (plus rung a's own). For every rung and gait:
Delta d / l, slip %, the characteristic frequencies (slip onset, reversal of d_p, largest Delta d), each
with its shift from the ideal rung, and the range of N_i(t) / (m_i g). The hybrid model runs alongside:
as the paper has it (N_i = m_i g), and for rung b with its normal forces coupled to the accelerations
(analytic.robot.LoadGeometry), which says how much of MuJoCo's shift that coupling explains.

Sweeps are resumable CSVs (snake_mj.studies.sweep), one per rung and gait; the N_i(t) trajectories are
cached as JSON. Nothing is dropped: a point that failed or did not converge is kept with its reason, and
a characteristic frequency that cannot be located is None with the reason.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from analytic.gaits import preset_gait
from analytic.robot import Robot, RobotParams, robot_identity
from snake_mj.studies.compare import (
    MUJOCO_START,
    SLIP_COLUMNS,
    json_safe,
    refined_frequencies,
    row_to_result,
    slip_difference,
)
from snake_mj.studies.engines import PeriodicPoint, engine_identity
from snake_mj.studies.executor import point_error
from snake_mj.studies.frequencies import frequency_xtol, onset_slip
from snake_mj.studies.store import atomic_write_text, check_output_dir, is_number, number_list
from snake_mj.studies.sweep import columns_for, frange, read_rows, run_sweep, slip_columns

if TYPE_CHECKING:  # MuJoCo is imported only when a ladder runs (the CLI's parser stays light)
    from snake_mj.prototype_options import PrototypeOptions

#: Centre-of-mass heights of rung b, as Delta z / l.
DZ_OVER_L = (0.05, 0.1, 0.2, 0.4)
#: Frequencies whose N_i(t) over one period the ladder records (the paper's 3.6 and the sweep's end).
NORMAL_FORCE_OMEGAS = (3.6, 10.0)
#: Periods a MuJoCo ladder point may take to settle: the ideal model needs at most ~20 on these grids; a
#: rung still changing by more than the tolerance after this many is reported as not converged.
LADDER_MAX_PERIODS = 60
#: The frequencies a ladder reports (snake_mj.studies.frequencies keys).
LADDER_FREQUENCIES = ("slip_onset", "reversal", "max_delta_d")
GRIDS = ("tiny", "default", "full")
#: The columns a ladder sweep CSV has beyond a sweep's: the JSON of the result's keys of these names.
EXTRA_COLUMNS = ("normal_force_ratio", "friction_usage") + SLIP_COLUMNS


@dataclass(frozen=True)
class Rung:
    """One model on the ladder: name (a file-safe key), what it relaxes, and its PrototypeOptions."""

    name: str
    relaxation: str
    prototype: PrototypeOptions


@dataclass(frozen=True)
class LadderGait:
    """A gait of the ladder and its omega grids (tiny: a test of the pipeline, not a result)."""

    gait: str
    default: tuple[float, ...]
    full: tuple[float, ...]
    tiny: tuple[float, ...]

    def grid(self, name: str) -> list[float]:
        if name not in GRIDS:
            raise ValueError(f"unknown grid {name!r}; choose one of {', '.join(GRIDS)}")
        return list(getattr(self, name))


#: The default grids bracket the shifted circle's features of the ideal model (slip onset near 3.5,
#: Delta d largest near 3.6, the reversal near 6.6 rad/s) and the ellipse's range of Fig. 11.
LADDER_GAITS = (
    # 6.0 and 6.5: the Delta d dip and the reversal between 5.5 and 7, which the curves would otherwise miss
    LadderGait("shifted-circle", (2.0, 3.0, 3.5, 4.0, 5.5, 6.0, 6.5, 7.0, 10.0), tuple(frange(2.0, 10.0, 0.25)),
               (3.0, 4.0)),
    LadderGait("ellipse", (3.4, 4.2, 4.8), tuple(frange(3.0, 5.2, 0.2)), (4.8,)),
)


def ladder_rungs(prototype: PrototypeOptions | None = None, dz_over_l: Sequence[float] = DZ_OVER_L,
                 l: float = 0.1) -> list[Rung]:  # noqa: E741 - the paper's symbol
    """The rungs of the module docstring, with the prototype's values (default: PrototypeOptions.prototype())."""
    from snake_mj.prototype_options import PrototypeOptions

    p = prototype or PrototypeOptions.prototype()
    if p.track is None:
        raise ValueError("the ladder's prototype needs wheel pairs (a track width): a free chain stands on them")
    missing = [f for f in ("wheel_mass", "servo_torque_limit", "servo_bandwidth") if getattr(p, f) is None]
    if missing:
        raise ValueError(f"the ladder's prototype needs {', '.join(missing)} (rungs c and d relax them)")
    ideal = PrototypeOptions.ideal()
    a = replace(ideal, free_chain=True, track=p.track, wheel_radius=p.wheel_radius)
    rungs = [Rung("ideal", "the paper's idealisations (slides: N_i = m_i g; point wheels; stiff servos)", ideal),
             Rung("a", f"free chain on wheel pairs (track {p.track:g} m), Delta z = 0", a)]
    for r in dz_over_l:
        rungs.append(Rung(f"b{r:g}", f"rung a, centre of mass Delta z = {r:g} l above the axle",
                          replace(a, com_height=r * l)))
    rungs.append(Rung("c", f"rung a, wheel mass {p.wheel_mass:g} kg and spin inertia", replace(
        a, wheel_mass=p.wheel_mass, wheel_spin_inertia=p.wheel_spin_inertia)))
    rungs.append(Rung("d", f"rung a, servo torque limit {p.servo_torque_limit} N m and bandwidth "
                           f"{p.servo_bandwidth} rad/s", replace(
                               a, servo_torque_limit=p.servo_torque_limit, servo_bandwidth=p.servo_bandwidth)))
    rungs.append(Rung("e", "the whole prototype (every relaxation)", p))
    return rungs


def grid_frequencies(points: Sequence[dict], resolution: dict[str, float | None] | None = None
                     ) -> dict[str, float | None]:
    """Characteristic frequencies read off a grid alone (no refinement): the default ladder's estimate.

    slip_onset: from the last point without slip, omega_0 / sqrt(max_i u_i) with u_i its friction usage
    max |lambda_i| / (mu_i N_i) (constraint forces of a no-slip motion scale as omega^2, Appendix A: exact
    for the hybrid model with N_i = m_i g; up to the load transfer with coupled normal forces, and up to servo
    lag and compliance for MuJoCo), where that lands in the bracket of the
    first slip; else the bracket's middle; reversal: linear
    interpolation of d_p = 0; max_delta_d: the vertex of the parabola through the grid maximum and its
    neighbours. Each is good to about half the local grid step, which ``resolution`` (if given) receives per key
    (the bracket's half-width; for the maximum, half the mean step around it); None where the grid shows none.
    """
    res = resolution if resolution is not None else {}
    res.update(dict.fromkeys(LADDER_FREQUENCIES))
    pts = sorted((p for p in points if p.get("converged") and not p.get("error")), key=lambda p: p["omega"])
    out: dict[str, float | None] = dict.fromkeys(LADDER_FREQUENCIES)
    if len(pts) < 2:
        return out
    w = [float(p["omega"]) for p in pts]
    slips = [max(onset_slip(p)) > 1e-6 for p in pts]
    for k, (a, b, fa, fb) in enumerate(zip(w, w[1:], slips, slips[1:])):
        if not fa and fb:
            out["slip_onset"], res["slip_onset"] = 0.5 * (a + b), 0.5 * (b - a)
            usage = pts[k].get("friction_usage")
            if usage:  # no slip at a: the forces grow as omega^2 (Appendix A) until the first reaches mu N
                est = a / math.sqrt(max(usage))
                if a < est <= b:
                    out["slip_onset"] = est
            break
    dp = [float(p["d_p_over_l"]) for p in pts]
    for a, b, fa, fb in zip(w, w[1:], dp, dp[1:]):
        if fa * fb < 0:
            out["reversal"], res["reversal"] = a + (b - a) * fa / (fa - fb), 0.5 * (b - a)
            break
    dd = [float(p["delta_d_over_l"]) for p in pts]
    i = int(np.argmax(dd))
    if 0 < i < len(pts) - 1:
        x, y = np.array(w[i - 1:i + 2]), np.array(dd[i - 1:i + 2])
        c2, c1, _ = np.polyfit(x, y, 2)
        out["max_delta_d"] = float(-c1 / (2 * c2)) if c2 < 0 else w[i]
        res["max_delta_d"] = 0.25 * (w[i + 1] - w[i - 1])
    return out


def _point(engine: str, robot: Robot, gait: str, omega: float, rung: Rung | None) -> PeriodicPoint:
    opts = ((("prototype", rung.prototype), ("max_periods", LADDER_MAX_PERIODS)) + MUJOCO_START
            if engine == "mujoco" else ())
    return PeriodicPoint(engine, robot, preset_gait(gait, omega), options=opts)


def _sweep(fn: PeriodicPoint, grid: list[float], path: Path, label: str, jobs: int, progress: bool,
           refine: bool, scheduler: str | None) -> dict:
    rows = run_sweep(fn, grid, path, key="omega", jobs=jobs, label=label, progress=progress, scheduler=scheduler,
                     columns=columns_for(fn.robot.n_links) + EXTRA_COLUMNS)
    pts = [row_to_result(r, "omega") for r in rows]
    for p, r in zip(pts, rows):
        p["friction_usage"] = json.loads(r["friction_usage"]) if r.get("friction_usage") else None
    failures: dict[str, str] = {}
    resolution: dict[str, float | None] = {}
    if refine:
        xtol = frequency_xtol(fn.engine)
        freq = refined_frequencies(fn, pts, path.with_name(path.stem + "_refine.jsonl"), jobs, scheduler, xtol,
                                   failures, progress)
        freq = {k: freq[k] for k in LADDER_FREQUENCIES}
        resolution = {k: None if v is None else 0.5 * xtol for k, v in freq.items()}
    else:
        freq = grid_frequencies(pts, resolution)
    return {"points": pts, "frequencies": freq, "frequency_resolution": resolution, "frequency_failures": failures,
            "failed": [{"omega": p["omega"], "reason": p["error"] or "not converged"}
                       for p in pts if p["error"] or not p["converged"]]}


def _shift(value: float | None, ref: float | None) -> float | None:
    return None if value is None or ref is None else value - ref




def _shifts(entry: dict, ideal: dict) -> dict:
    """Each quantity minus the ideal rung's at the same omega (Delta d relative), and frequency shifts, each with
    its resolution (the two frequencies' resolutions added: a shift below it is not resolved by the grid)."""
    ref = {p["omega"]: p for p in ideal["points"]}
    out = []
    for p in entry["points"]:
        r = ref.get(p["omega"])
        ok = r is not None and not (p["error"] or r["error"]) and None not in (p["delta_d_over_l"],
                                                                             r["delta_d_over_l"])
        out.append({"omega": p["omega"],
                    "delta_d_rel": (p["delta_d_over_l"] - r["delta_d_over_l"]) / abs(r["delta_d_over_l"])
                    if ok and r["delta_d_over_l"] else None,
                    "slip_percent": slip_difference(p, r) if ok else None})
    ra, rb = entry.get("frequency_resolution") or {}, ideal.get("frequency_resolution") or {}
    return {"points": out, "frequencies": {k: _shift(entry["frequencies"].get(k), ideal["frequencies"].get(k))
                                           for k in LADDER_FREQUENCIES},
            "frequency_resolution": {k: None if ra.get(k) is None or rb.get(k) is None else ra[k] + rb[k]
                                     for k in LADDER_FREQUENCIES}}


def _trace_identity(rung: Rung, robot: Robot) -> dict:
    """What a trace depends on: the robot, the rung's build, MuJoCo's version and the model file, the start."""
    return {"robot": robot_identity(robot), "prototype": rung.prototype.identity(), **engine_identity("mujoco"),
            "start": dict(MUJOCO_START), "max_periods": LADDER_MAX_PERIODS}


@dataclass(frozen=True)
class NormalForceTrace:
    """Picklable (rung, omega) -> N_i(t) / (m_i g) over one measured period of MuJoCo and, with a raised centre
    of mass, of the coupled hybrid model (a failure is kept with its reason)."""

    robot: Robot

    def __call__(self, point: tuple) -> dict:
        from analytic.poincare import periodic_fixed_point
        from snake_mj.mujoco_engine.sim import SimOptions, periodic

        rung, omega = point
        robot = self.robot
        gait = preset_gait("shifted-circle", omega)
        weight = robot.masses * robot.g
        rec: dict = {"rung": rung.name, "omega": omega, "identity": _trace_identity(rung, robot)}
        try:
            res = periodic(robot, gait, max_periods=LADDER_MAX_PERIODS,
                           options=SimOptions(prototype=rung.prototype), **dict(MUJOCO_START))
            tr = res.trajectory
            if tr.normal is None:
                raise RuntimeError("the MuJoCo run recorded no normal forces")
            step = max(1, len(tr.t) // 400)
            rec["mujoco"] = {"t_over_T": ((tr.t[::step] - tr.t[0]) / tr.period).tolist(),
                             "ratio": (tr.normal[::step] / weight).tolist(), "converged": res.converged}
        except Exception as exc:  # a rung that tips over or fails: kept with its reason (a signal's: a stop)
            rec["mujoco"] = {"error": point_error(exc)}
        load = rung.prototype.load_geometry()
        if load is not None and rung.prototype.com_height > 0:
            try:
                res = periodic_fixed_point(replace(robot, load=load), gait)
                tr = res.trajectory
                rec["hybrid_coupled"] = {"t_over_T": ((tr.t - tr.t[0]) / tr.period).tolist(),
                                         "ratio": (tr.normal / weight).tolist(), "converged": res.converged}
            except Exception as exc:
                rec["hybrid_coupled"] = {"error": point_error(exc)}
        return json_safe(rec)


def _series_problem(tr, n_links: int) -> str:
    """Why one engine's part of a trace record (``{"t_over_T", "ratio", "converged"}`` or ``{"error"}``) is not
    what NormalForceTrace writes, or ""."""
    if not isinstance(tr, dict):
        return "missing"
    if "error" in tr:
        return "" if isinstance(tr["error"], str) and tr["error"] else "an empty or non-text error"
    t, ratio = tr.get("t_over_T"), tr.get("ratio")
    if not number_list(t) or len(t) < 2 or any(b < a for a, b in zip(t, t[1:])):
        return "t_over_T is not a non-decreasing list of finite numbers"
    if not isinstance(ratio, list) or len(ratio) != len(t) or not all(number_list(r, n_links) for r in ratio):
        return f"ratio is not {len(t)} rows of {n_links} finite numbers"
    if not isinstance(tr.get("converged"), bool):
        return f"converged is {tr.get('converged')!r}, not true/false"
    return ""


def _trace_problem(rec: dict, point: tuple, robot: Robot) -> str:
    """Why a cached trace record (with the identity of ``point``) is not one NormalForceTrace could have written for
    it, or "": the rung and omega its key says, and every part the rung has (MuJoCo's; the coupled hybrid model's
    with a raised centre of mass) with finite N_i / (m_i g) for each wheel at each time."""
    rung, omega = point
    if rec.get("rung") != rung.name or not is_number(rec.get("omega")) or abs(rec["omega"] - omega) > 1e-9:
        return f"it is a record of rung {rec.get('rung')!r} at omega {rec.get('omega')!r}"
    parts = ["mujoco"]
    if rung.prototype.load_geometry() is not None and rung.prototype.com_height > 0:
        parts.append("hybrid_coupled")
    for part in parts:
        why = _series_problem(rec.get(part), robot.n_links)
        if why:
            return f"{part}: {why}"
    return ""


def _normal_force_traces(points: list[tuple], robot: Robot, cache: Path, jobs: int,
                         scheduler: str | None) -> list[dict]:
    """The traces of (rung, omega) ``points``, cached in ``cache`` with their identities; the missing ones run
    on the study executor. A cached record is reused only if its values are a trace's (:func:`_trace_problem`);
    one that is not (edited, or junk) is recomputed, said in one line on stderr, never used or raised from."""
    store = {}
    if cache.is_file():  # a cache that does not parse (cut, edited) is recomputed, never raised from
        try:
            store = json.loads(cache.read_text())
        except (ValueError, UnicodeDecodeError, RecursionError):
            store = {}
        if not isinstance(store, dict):
            store = {}

    def key(p) -> str:
        return f"{p[0].name}@{p[1]:g}"

    def held(p) -> dict:
        rec = store.get(key(p))
        return rec if isinstance(rec, dict) else {}

    todo, bad = [], []
    for p in points:
        rec = held(p)
        if rec.get("identity") != _trace_identity(p[0], robot):  # not there, or made with other settings
            todo.append(p)
        elif why := _trace_problem(rec, p, robot):
            todo.append(p)
            bad.append(f"{key(p)}: {why}")
    if bad:
        print(f"snake: {len(bad)} records in {cache} are not valid traces and are recomputed: "
              f"{'; '.join(bad[:3])}{'; ...' if len(bad) > 3 else ''}", file=sys.stderr)
    if todo:
        from snake_mj.studies.executor import PointPool

        with PointPool(NormalForceTrace(robot), jobs, scheduler, quiet=True) as pool:
            for p, rec, err in pool.results(todo):
                store[key(p)] = rec if rec is not None else {"rung": p[0].name, "omega": p[1], "mujoco": {
                    "error": err}}
        # json_safe: a non-finite number left in another point's record would make allow_nan=False raise
        atomic_write_text(cache, json.dumps(json_safe(store), allow_nan=False))
    return [store[key(p)] for p in points]


def run_ladder(out: Path, *, robot: RobotParams | None = None, prototype: PrototypeOptions | None = None,
               grid: str = "default", gaits: Sequence[str] | None = None, jobs: int = 2, progress: bool = True,
               scheduler: str | None = None, traces: bool = True) -> dict:
    """Every rung over every ladder gait (MuJoCo), the hybrid model alongside; writes OUT/ladder.json.

    grid: "tiny" (a test of the pipeline: one raised height, N_i(t) at one frequency) / "default"
    (frequencies read off the grid, +- half a step) / "full" (dense, with every frequency refined on the
    engine, on its lattice: FREQUENCY_XTOL). Resumable: rerun with the same arguments and every
    finished point is reused (a rerun with other settings is refused by the sweep files' identity).
    """
    robot = robot or RobotParams()
    out = check_output_dir(out)
    tiny = grid == "tiny"  # a test of the pipeline: one raised height, one trace frequency
    rungs = ladder_rungs(prototype, dz_over_l=(0.2,) if tiny else DZ_OVER_L, l=robot.length_scale)
    plans = [g for g in LADDER_GAITS if gaits is None or g.gait in gaits]
    if not plans:
        raise ValueError(f"no ladder gait among {list(gaits or [])}; choose from "
                         f"{', '.join(g.gait for g in LADDER_GAITS)}")
    # Each rung's sweep files carry its identity (a changed prototype is refused there, by name).
    ident = {"robot": robot_identity(robot), "grid": grid, "rungs": [[r.name, r.prototype.identity()] for r in rungs]}
    refine = grid == "full"
    result: dict = {"robot": robot_identity(robot), "grid": grid,
                    "frequency_method": ("refined on the engine (lattice 2e-3 rad/s, 1e-4 for the hybrid model)"
                                         if refine else "read off the grid (about half a grid step)"), "gaits": {}}
    for plan in plans:
        g = plan.gait
        xs = plan.grid(grid)
        per: dict = {"rungs": {}, "hybrid": {}}
        fn = _point("analytic", robot, g, xs[0], None)
        per["hybrid"]["paper"] = _sweep(fn, xs, out / g / "hybrid.csv", f"ladder {g}: sweep analytic", jobs, progress,
                                        refine, scheduler)
        for rung in rungs:
            fn = _point("mujoco", robot, g, xs[0], rung)
            entry = _sweep(fn, xs, out / g / f"{rung.name}.csv", f"ladder {g}: sweep mujoco, rung {rung.name}", jobs,
                           progress, refine, scheduler)
            entry.update(name=rung.name, relaxation=rung.relaxation, prototype=rung.prototype.identity())
            entry["normal_force_ratio"] = _ratio_range(out / g / f"{rung.name}.csv",
                                                       columns_for(robot.n_links) + EXTRA_COLUMNS)
            per["rungs"][rung.name] = entry
            load = rung.prototype.load_geometry()
            if rung.prototype.com_height > 0 and load is not None:
                fn = _point("analytic", replace(robot, load=load), g, xs[0], None)
                per["hybrid"][rung.name] = _sweep(fn, xs, out / g / f"hybrid_{rung.name}.csv",
                                                  f"ladder {g}: sweep analytic, rung {rung.name}'s normal forces",
                                                  jobs, progress, refine, scheduler)
        ideal = per["rungs"]["ideal"]
        per["ideal_vs_hybrid"] = _shifts(ideal, per["hybrid"]["paper"])
        for entry in per["rungs"].values():
            entry["shift"] = _shifts(entry, ideal)
        for entry in per["hybrid"].values():
            entry["shift"] = _shifts(entry, per["hybrid"]["paper"])
        result["gaits"][g] = per
    if traces:
        cache = out / "normal_forces.json"
        pts = [(r, w) for r in rungs if r.name == "ideal" or r.name.startswith("b")
               for w in (NORMAL_FORCE_OMEGAS[:1] if tiny else NORMAL_FORCE_OMEGAS)]
        result["normal_forces"] = _normal_force_traces(pts, robot, cache, jobs, scheduler)
    result["failed_points"] = sum(len(e["failed"]) for per in result["gaits"].values()
                                  for group in (per["rungs"], per["hybrid"]) for e in group.values())
    result["identity"] = ident
    result = json_safe(result)
    atomic_write_text(out / "ladder.json", json.dumps(result, indent=1, allow_nan=False))
    return result


def _ratio_range(csv_path: Path, columns: Sequence[str]) -> list[list[float]] | None:
    """[[min, max], ...] of N_i / (m_i g) over every converged point of a sweep (its normal_force_ratio
    column), or None where the sweep recorded none.

    The rows are read through the results store (sweep.read_rows, with the sweep's ``columns``): a row that is cut
    short, edited after it was written or holds a value no engine writes does not enter the range (issue 19: this
    read went past the store)."""
    lo: list[float] | None = None
    hi: list[float] | None = None
    for row in read_rows(csv_path, "omega", columns).values():
        raw = row.get("normal_force_ratio")
        if not raw or row.get("error"):
            continue
        pairs = json.loads(raw)  # the store checked it: a JSON list of [min, max] pairs of finite numbers
        if len(pairs) != len(slip_columns(row)):  # one pair per wheel; a row of an unsigned older file may not be
            continue
        lo = [p[0] for p in pairs] if lo is None else [min(a, p[0]) for a, p in zip(lo, pairs)]
        hi = [p[1] for p in pairs] if hi is None else [max(a, p[1]) for a, p in zip(hi, pairs)]
    return None if lo is None else [[a, b] for a, b in zip(lo, hi)]
