"""The same gaits through both engines -> an agreement table (Section 5 quantities, both engines).

Each engine's sweep is a resumable CSV (snake_mj.studies.sweep); characteristic frequencies are located on
each engine by root-finding (snake_mj.studies.frequencies), with every refinement evaluation cached on
disk too, so re-running with the same arguments reuses all finished work.

``compare`` runs the paper's three-link gaits (``PLANS``); ``compare_chain`` runs a chain of N links
(ChainParams) on the wave gait phi_j = beta sin(omega t - (j - 1) lag) over an omega grid (``CHAIN_PLANS``:
N = 2, 4, 5). Both return the same point structure (analytic, mujoco, difference per grid value) and
summary; a point that fails in either engine is kept with its reason. Grids: "tiny" (2 points, for
tests), "default", "full".
"""

from __future__ import annotations

import json
import math
import statistics
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from analytic.gaits import AnyGait, FourierGait, preset_gait, wave_gait
from analytic.robot import ChainParams, LinkParams, Robot, RobotParams, robot_identity
from snake_mj.studies.engines import PeriodicPoint
from snake_mj.studies.executor import PointPool, cap_jobs
from snake_mj.studies.frequencies import FREQUENCY_KEYS, characteristic_frequencies, frequency_xtol
from snake_mj.studies.store import (
    LIST_FIELDS,
    PAIR_FIELDS,
    UNRESOLVED_FIELD,
    FileLock,
    Loaded,
    atomic_write_text,
    check_identity,
    check_output_dir,
    check_row,
    is_number,
    report_rejected,
)
from snake_mj.studies.sweep import columns_for, frange, identity_of, result_row, run_sweep, slip_columns

ENGINE_PAIR = ("analytic", "mujoco")
#: MuJoCo starts from the hybrid model's periodic orbit (snake_mj.mujoco_engine.sim.start_state) and may stop
#: after two periods: the same convergence test decides, in fewer transient periods (shifted circle omega =
#: 10: 6 instead of 14, Delta d within 1e-6 relative; issues 10, 21). Written out, so it enters the cache identity.
MUJOCO_START = (("start", "hybrid"), ("min_periods", 2))
COMPARED = ("delta_d_over_l", "delta_theta", "d_p_over_l")
#: |Delta d| / l of the hybrid model below which MuJoCo's relative difference from it is undefined (null).
DELTA_D_REL_FLOOR = 1e-6
#: The slip keys a comparison's sweeps keep beside slip_percent (docs/design.md, "Slip %: one meaning"): every
#: engine's count at the common floor, MuJoCo's friction-at-the-cone count (its onsets are read from it) and why a
#: soft engine's wheel is unresolved (its slip % null).
SLIP_COLUMNS = ("slip_percent_common", "slip_percent_force", UNRESOLVED_FIELD)
#: Grid names: "tiny" (two points a sweep: tests of the whole pipeline), "default", "full" (--full).
GRIDS = ("tiny", "default", "full")


def _grid_of(plan, grid: str) -> list[float]:
    if grid not in GRIDS:
        raise ValueError(f"unknown grid {grid!r}; choose one of {', '.join(GRIDS)}")
    return list(getattr(plan, grid))


@dataclass(frozen=True)
class SweepPlan:
    """What `snake compare` sweeps for a gait: the parameter, its grids (tiny / default / --full), and
    omega for beta sweeps."""

    param: str
    default: tuple[float, ...]
    full: tuple[float, ...]
    omega: float | None = None
    tiny: tuple[float, ...] = ()

    def grid(self, name: str = "default") -> list[float]:
        return _grid_of(self, name)


_BETAS_FULL = tuple(round(0.003 * (0.5 * math.pi / 0.003) ** (k / 13), 6) for k in range(14))
PLANS = {
    "shifted-circle": SweepPlan("omega", tuple(frange(2.0, 10.0, 0.5)), tuple(frange(2.0, 10.0, 0.1)),
                                tiny=(3.6, 10.0)),
    "ellipse": SweepPlan("omega", tuple(frange(3.0, 5.2, 0.2)), tuple(frange(3.0, 5.2, 0.05)), tiny=(4.0, 4.8)),
    "circle": SweepPlan("omega", tuple(frange(1.0, 5.0, 0.5)), tuple(frange(1.0, 5.0, 0.1)), tiny=(2.0, 4.0)),
    "amplitude-shifted-circle": SweepPlan("beta", _BETAS_FULL[1::3], _BETAS_FULL, omega=0.3,
                                          tiny=(_BETAS_FULL[7], _BETAS_FULL[13])),
    "amplitude-ellipse": SweepPlan("beta", _BETAS_FULL[1::3], _BETAS_FULL, omega=0.3,
                                   tiny=(_BETAS_FULL[7], _BETAS_FULL[13])),
}


@dataclass(frozen=True)
class ChainPlan:
    """A chain of N links on the wave gait phi_j = beta sin(omega t - (j - 1) lag), j = 1 .. N-1, over omega.

    robot: the chain; method: the analytic engine's method (snake_mj.studies.engines.METHODS);
    why: the reason for these settings, for the report (no measured numbers).
    """

    name: str
    robot: ChainParams
    beta: float
    lag: float
    default: tuple[float, ...]
    full: tuple[float, ...]
    tiny: tuple[float, ...]
    method: str = "transient"
    why: str = ""

    @property
    def n_links(self) -> int:
        return self.robot.n_links

    def gait(self, omega: float) -> FourierGait:
        return wave_gait(self.robot.n_links - 1, self.beta, self.lag, omega)

    def grid(self, name: str = "default") -> list[float]:
        return _grid_of(self, name)


_CHAIN_OMEGAS = dict(default=tuple(frange(3.0, 6.0, 0.75)), full=tuple(frange(3.0, 6.0, 0.25)), tiny=(4.5, 6.0))
#: The uneven two-link chain of tests/test_mujoco_chain.py: a uniform 2-chain with a one-joint reciprocal
#: gait does not move in the hybrid model (its one free body velocity is not driven), so N = 2 needs
#: unequal links and an offset wheel axle.
TWO_LINK_CHAIN = ChainParams((LinkParams(0.1, 0.2, 0.2, axle=0.03), LinkParams(0.12, 0.15, 0.3)))
CHAIN_PLANS = {
    2: ChainPlan("N2", TWO_LINK_CHAIN, 0.8, 0.5 * math.pi, **_CHAIN_OMEGAS,
                 why="unequal links (link 1 longer, lighter, mu 0.3) and link 0's wheel axle 0.03 m ahead of its "
                     "centre: with equal links and centred axles a two-link chain does not move"),
    4: ChainPlan("N4", ChainParams.uniform(4), 0.8, 0.5 * math.pi, **_CHAIN_OMEGAS,
                 why="uniform chain, the paper's side link for every link"),
    5: ChainPlan("N5", ChainParams.uniform(5), 0.5, 0.5 * math.pi, **_CHAIN_OMEGAS,
                 why="uniform chain, the paper's side link for every link; a smaller amplitude, as in the MuJoCo "
                     "engine's own checks of N = 5 (models/README.md)"),
}


def row_to_result(row: dict, key: str) -> dict:
    """A sweep CSV row back to the `periodic --json` form (plus ``error``)."""

    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return None

    out = {key: num(row[key])}
    for k in ("delta_d_over_l", "delta_theta", "d_p_over_l", "gamma", "kappa", "mean_speed", "wall_s"):
        out[k] = num(row.get(k))
    cols = slip_columns(row) or [f"slip_percent_{i}" for i in range(3)]
    out["slip_percent"] = [num(row.get(c)) for c in cols]
    for k in SLIP_COLUMNS:  # JSON lists (sweep extra columns); absent or empty where the engine has none
        v = row.get(k)
        out[k] = (json.loads(v) if isinstance(v, str) else v) if v else None
    p = num(row.get("periods"))
    out["periods"] = int(p) if p is not None else None
    out["converged"] = str(row.get("converged")).lower() == "true"
    out["error"] = row.get("error") or ""
    return out


def difference(a: dict, m: dict) -> dict:
    """mujoco - analytic for the compared metrics: absolute, and relative to |analytic| (Delta d, d_p)."""
    d: dict = {}
    if a.get("error") or m.get("error") or None in (a.get("delta_d_over_l"), m.get("delta_d_over_l")):
        return {"error": a.get("error") or m.get("error") or "missing"}
    for k in COMPARED:
        d[k] = m[k] - a[k]
    # relative to the hybrid model's Delta d: undefined (null) where that is zero (a uniform two-link chain does not
    # move: the ratio was 1.8e10); the absolute difference is the measure there
    ref = abs(a["delta_d_over_l"])
    d["delta_d_rel"] = (m["delta_d_over_l"] - a["delta_d_over_l"]) / ref if ref >= DELTA_D_REL_FLOOR else None
    d["slip_percent"] = slip_difference(m, a)
    return d


def slip_difference(m: dict, a: dict) -> list[float | None]:
    """Per wheel, m's slip % - a's: each engine's own (docs/design.md, "Slip %: one meaning"), None where either
    is null (a wheel a soft engine cannot resolve, slip_unresolved says why): skipped, never compared as 0."""
    return [None if x is None or y is None else x - y for x, y in zip(compared_slip(m), compared_slip(a))]


def compared_slip(r: dict) -> list[float | None]:
    """The slip % a comparison holds against another engine's: the row's own slip_percent (each engine's estimate of
    the paper's slip share, docs/design.md "Slip %: one meaning"), None for a wheel it could not resolve."""
    return list(r["slip_percent"])


def json_safe(o):
    """``o`` with every non-finite float replaced by None (JSON null), recursively: what json.dumps(allow_nan=False)
    can write."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    return o


def check_result(x: float, res: dict, n_links: int | None = None) -> str:
    """Why ``res`` is not a `periodic --json` result an engine could have returned at ``x``, or "" if it could be.

    The same checks as a sweep row's (store.check_row, on the row the result would be written as): finite numbers,
    slip % in [0, 100], periods an integer >= 1, nulls only where undefined; and types the row's text would hide:
    converged and stable true/false (stable also null), slip_percent one entry per wheel (``n_links``)."""
    if not isinstance(res.get("converged"), bool):
        return f"converged is {res.get('converged')!r}, not true/false"
    if res.get("stable") is not None and not isinstance(res["stable"], bool):
        return f"stable is {res['stable']!r}, not true/false/null"
    slip = res.get("slip_percent")
    if not isinstance(slip, list) or not slip or (n_links is not None and len(slip) != n_links):
        return f"slip_percent is {slip!r}, not a list of {n_links or 'the'} wheels' slip %"
    # a number's text would pass the row check: the result's numbers must be JSON numbers (periods an integer)
    for k in ("delta_d_over_l", "delta_theta", "d_p_over_l", "gamma", "kappa", "mean_speed", "wall_s"):
        if res.get(k) is not None and (isinstance(res[k], bool) or not isinstance(res[k], (int, float))):
            return f"{k} is {res[k]!r}, not a number"
    if any(isinstance(s, (bool, str)) for s in slip) or type(res.get("periods")) is not int:
        return f"slip_percent {slip!r} or periods {res.get('periods')!r} is not a number"
    extra = tuple(k for k in PAIR_FIELDS + LIST_FIELDS + (UNRESOLVED_FIELD,) if k in res)
    try:
        row = result_row(x, res, "", "omega", len(slip), extra)
    except (KeyError, TypeError, ValueError) as exc:  # a key missing, a number that is not one
        return f"not a result ({type(exc).__name__}: {exc})"
    # as the csv module writes the row: None empty, everything else its str()
    return check_row({k: "" if v is None else str(v) for k, v in row.items()}, "omega")


def _check_record(line: str, n_links: int | None = None) -> tuple[float, dict] | str:
    """(x, result) of one JSON-lines cache record, or why it is not a valid one (:func:`check_result`)."""
    try:
        rec = json.loads(line)
    except json.JSONDecodeError as exc:
        return f"not JSON ({exc.msg})"
    if not isinstance(rec, dict) or not isinstance(rec.get("result"), dict):
        return "not a {x, result} record"
    x, res = rec.get("x"), rec["result"]
    if not is_number(x):
        return f"x {x!r} is not a finite number"
    why = check_result(float(x), res, n_links)
    return why or (float(x), res)


def load_records(path: Path, n_links: int | None = None) -> tuple[dict[float, dict], list[tuple[int, str, str]]]:
    """Valid records of a JSON-lines cache by x (rounded to 1e-12), and the rejected (line, reason, text).

    n_links: the wheels every result must have a slip % for (None: any number)."""
    cache: dict[float, dict] = {}
    bad: list[tuple[int, str, str]] = []
    if not path.is_file():
        return cache, bad
    raw = path.read_bytes()
    lines = raw.split(b"\n")
    for no, b in enumerate(lines, start=1):
        if not b.strip():
            continue
        if no == len(lines):  # the last line has no newline: cut short by a killed writer
            bad.append((no, "cut short (no line end)", b.decode(errors="replace")))
            continue
        got = _check_record(b.decode(errors="replace"), n_links)
        if isinstance(got, str):
            bad.append((no, got, b.decode(errors="replace")))
        else:
            cache[round(got[0], 12)] = got[1]
    return cache, bad


class CachedEvaluate:
    """An engine's omega -> result, memoised in a JSON-lines file (root-finding reuses old runs).

    Records are checked on read, values included (:func:`check_result`: a record that does not parse, or holds a
    value no engine returns, is set aside and redone); each new record is merged into the file under its lock and
    the file rewritten atomically, so concurrent runs lose nothing.
    """

    def __init__(self, fn: PeriodicPoint, path: Path, pool=None) -> None:
        """``pool``: an entered executor.PointPool of ``fn`` to evaluate on (its cluster's workers; several threads
        may call at once, e.g. characteristic_frequencies' searches side by side); None: in this thread."""
        self.fn, self.path, self.pool = fn, path, pool
        self._lock = threading.Lock()  # one thread updates the memo and the file at a time
        self.n_links = getattr(getattr(fn, "robot", None), "n_links", None)
        with FileLock(path):
            ident = identity_of(fn)
            if ident is not None:
                check_identity(path, ident)
            self.cache, bad = load_records(path, self.n_links)
            if bad:
                report_rejected(path, Loaded(rejected=bad), what="records")
                self._write()

    def _write(self) -> None:
        atomic_write_text(self.path, "".join(json.dumps({"x": x, "result": r}) + "\n" for x, r in self.cache.items()))

    def __call__(self, x: float) -> dict:
        k = round(x, 12)
        if k not in self.cache:
            if self.pool is None:
                res = self.fn(x)
            else:
                _, res, err = self.pool.call(x)
                if res is None:  # a failed point: its reason, not memoised (as an exception from fn is not)
                    return {"converged": False, "error": err}
            with self._lock, FileLock(self.path, quiet=True):
                self.cache = {**load_records(self.path, self.n_links)[0], **self.cache, k: res}
                self._write()
        return self.cache[k]


def refined_frequencies(fn: PeriodicPoint, points: Sequence[dict], cache: Path, jobs: int, scheduler: str | None,
                        xtol: float, failures: dict[str, str], progress: bool = True) -> dict[str, float | None]:
    """characteristic_frequencies of a sweep's ``points``, refined on ``fn``'s engine with its evaluations memoised
    in ``cache`` (CachedEvaluate), the independent searches side by side on the sweep's workers: at most one per
    search, so on the sweep's own embedded cluster (kept per worker count) or on ``scheduler``."""
    workers = jobs if scheduler else cap_jobs(jobs, len(FREQUENCY_KEYS), quiet=True)
    with PointPool(fn, workers, scheduler, quiet=not progress) as pool:
        ev = CachedEvaluate(fn, cache, pool=pool)
        return characteristic_frequencies(ev, points, xtol=xtol, failures=failures, parallel=pool.workers())


def _atomic_json(path: Path, obj: dict) -> None:
    atomic_write_text(path, json.dumps(obj, indent=1, allow_nan=False))


def summarize(points: Sequence[dict], frequencies: dict | None) -> dict:
    """Headline agreement numbers: max / median |Delta d| difference, max slip % difference, frequency gaps."""
    good = [p["difference"] for p in points if "error" not in p["difference"]]
    out: dict = {"points": len(points), "compared": len(good), "failed": len(points) - len(good)}
    if good:
        rel = [abs(d["delta_d_rel"]) for d in good if d["delta_d_rel"] is not None]
        if rel:  # none where the hybrid model does not move at any point
            out["delta_d_rel_max"] = max(rel)
            out["delta_d_rel_median"] = statistics.median(rel)
        out["delta_d_abs_max"] = max(abs(d["delta_d_over_l"]) for d in good)
        out["delta_theta_abs_max"] = max(abs(d["delta_theta"]) for d in good)
        slips = [abs(s) for d in good for s in d["slip_percent"] if s is not None]
        if slips:
            out["slip_percent_abs_max"] = max(slips)
        # wheels left out of the slip comparison: a soft engine could not resolve their slip (slip_unresolved)
        out["slip_unresolved"] = sum(s is None for d in good for s in d["slip_percent"])
    if frequencies:
        a, m = frequencies.get("analytic", {}), frequencies.get("mujoco", {})
        out["frequency_difference"] = {k: (m[k] - a[k]) if a.get(k) is not None and m.get(k) is not None else None
                                       for k in FREQUENCY_KEYS}
    return out


def compare_points(fns: dict[str, PeriodicPoint], grid: Sequence[float], out: Path, *, key: str = "omega",
                   label: str = "", jobs: int = 2, progress: bool = True, scheduler: str | None = None
                   ) -> tuple[list[dict], dict[str, list[dict]]]:
    """Both engines' resumable sweeps (OUT/<engine>.csv) -> one point per grid value, failures kept.

    ``fns``: {"analytic": fn, "mujoco": fn} in that order (any picklable x -> periodic --json callables;
    the file name is the engine's name). Each point is {key: x, "analytic": .., "mujoco": .., "difference":
    difference(a, m)}; a point that failed in either engine has difference {"error": reason}. ``scheduler``: a
    dask scheduler address the sweeps run on (default: this machine, ``jobs`` workers).
    """
    rows: dict[str, list[dict]] = {}
    for eng, fn in fns.items():
        n_links = getattr(getattr(fn, "robot", None), "n_links", 3)
        raw = run_sweep(fn, list(grid), out / f"{getattr(fn, 'engine', eng)}.csv", key=key, jobs=jobs,
                        label=f"compare {label}: sweep {getattr(fn, 'engine', eng)}", progress=progress,
                        scheduler=scheduler,
                        columns=columns_for(n_links, key) + SLIP_COLUMNS)
        rows[eng] = [row_to_result(r, key) for r in raw]
    a_eng, m_eng = fns
    points = [{key: x, "analytic": a, "mujoco": m, "difference": difference(a, m)}
              for x, a, m in zip(grid, rows[a_eng], rows[m_eng])]
    return points, rows


def engine_options(engine: str) -> tuple:
    """The PeriodicPoint options a comparison gives an engine: MuJoCo's hybrid start; the smooth engine's law and
    slip velocity written out (so they enter the cache identity); none for the hybrid model."""
    if engine == "mujoco":
        return MUJOCO_START
    if engine == "smooth":
        from analytic.smooth import SmoothOptions

        d = SmoothOptions()
        return (("law", d.law), ("slip_velocity", d.slip_velocity))
    if engine == "timestep":  # studies converge by default (analytic.timestep: Richardson on the ladder)
        from analytic.timestep import TimestepOptions

        d = TimestepOptions()
        return (("steps_per_period", d.steps_per_period), ("converge", True), ("converge_rtol", d.converge_rtol))
    return ()


#: The omega grids [rad/s] of a comparison of a gait given as an object (a gait file, overrides of a preset): the
#: shifted circle's for the three-link robot, the chain plans' for longer and shorter chains.
CUSTOM_PLANS = {3: PLANS["shifted-circle"], "chain": SweepPlan("omega", _CHAIN_OMEGAS["default"], _CHAIN_OMEGAS["full"],
                                                                 tiny=_CHAIN_OMEGAS["tiny"])}


def compare(gait: str | AnyGait, out: Path, *, robot: Robot | None = None, values: Sequence[float] | None = None,
            full: bool = False, jobs: int = 2, xtol: float | None = None, engines: tuple[str, str] = ENGINE_PAIR,
            progress: bool = True, grid: str | None = None, scheduler: str | None = None) -> dict:
    """Run ``gait`` through both engines over its sweep plan; write and return OUT/agreement.json.

    ``gait``: a preset's name (``PLANS``: its own grid, omega or the amplitude beta) or a gait object (Gait,
    FourierGait: a gait file, a preset with overrides, any chain's gait), swept over omega on ``CUSTOM_PLANS``'
    grid (its own omega is ignored). ``engines``: the hybrid model and the engine held against it ("mujoco", or
    "smooth" for the smooth-friction engine at its default slip velocity); agreement.json keeps the keys
    "analytic" and "mujoco" for the two sides and names the engines in "engines". A chain (N != 3) is run as
    :func:`compare_chain` runs one (the hybrid model's transient method, MuJoCo from the paper's start) and has
    no characteristic frequencies (three-link notions).

    ``grid``: "tiny" / "default" / "full" (None: "full" if ``full`` else "default"); ``values`` overrides it.
    """
    robot = robot or RobotParams()
    custom = not isinstance(gait, str)
    if custom:
        chain = robot.n_links != 3
        plan = CUSTOM_PLANS["chain" if chain else 3]
    elif gait not in PLANS:
        raise ValueError(f"no comparison plan for gait {gait!r}; choose one of {', '.join(PLANS)}")
    else:
        chain, plan = False, PLANS[gait]
    xs = list(values) if values is not None else plan.grid(grid or ("full" if full else "default"))
    if not xs:
        raise ValueError("empty grid: no values to compare at")
    if custom:
        base, name = gait.with_omega(xs[0]), gait.name
    elif plan.param == "omega":
        base, name = preset_gait(gait, xs[0]), gait
    else:
        base, name = preset_gait(gait, plan.omega, beta=xs[0]), gait
    out = check_output_dir(out)
    fns = {label: PeriodicPoint(eng, robot, base, param=plan.param,
                                method="transient" if chain and eng == "analytic" else "fixed-point",
                                options=() if chain and eng == "mujoco" else engine_options(eng))
           for label, eng in zip(("analytic", "mujoco"), engines)}
    points, rows = compare_points(fns, xs, out, key=plan.param, label=name, jobs=jobs, progress=progress,
                                  scheduler=scheduler)
    frequencies = None
    frequency_failures: dict[str, dict[str, str]] = {}
    if plan.param == "omega" and not chain:
        frequencies = {}
        for label, fn in fns.items():
            pts = [dict(r, omega=r["omega"]) for r in rows[label]]
            # each engine on its own lattice (frequencies.FREQUENCY_XTOL), the one every study of it uses; the
            # independent searches side by side on the sweep's workers
            frequency_failures[label] = {}
            frequencies[label] = refined_frequencies(fn, pts, out / f"{fn.engine}_refine.jsonl", jobs, scheduler,
                                                     xtol or frequency_xtol(fn.engine), frequency_failures[label],
                                                     progress)
    result = {"gait": gait.identity() if custom else gait, "param": plan.param, "omega": plan.omega,
              "robot": robot_identity(robot),
              "engines": list(engines), "points": points, "frequencies": frequencies,
              "frequency_failures": frequency_failures,
              "summary": summarize(points, frequencies)}
    if chain:
        result["summary"]["n_links"] = robot.n_links
    _atomic_json(out / "agreement.json", result)
    return result


def parse_engines(text: str) -> tuple[str, ...]:
    """`snake compare --engines A,B[,C]`: two or three distinct engines (snake_mj.studies.engines.ENGINES)."""
    from snake_mj.studies.engines import ENGINES

    names = tuple(e.strip() for e in text.split(",") if e.strip())
    bad = [e for e in names if e not in ENGINES]
    if bad or not 2 <= len(names) <= 3 or len(set(names)) != len(names):
        raise ValueError(f"--engines takes two or three distinct engines of {', '.join(ENGINES)}, comma-separated; "
                         f"got {text!r}")
    return names


def engine_pairs(engines: tuple[str, ...]) -> list[tuple[str, str]]:
    """The comparisons of ``engines``: every pair, the earlier engine as the reference side."""
    return [(a, b) for i, a in enumerate(engines) for b in engines[i + 1:]]


def compare_chain(plan: ChainPlan, out: Path, *, values: Sequence[float] | None = None, grid: str = "default",
                  jobs: int = 2, progress: bool = True, scheduler: str | None = None,
                  engines: tuple[str, str] = ENGINE_PAIR) -> dict:
    """A chain's wave gait through both engines over an omega grid; write and return OUT/agreement.json.

    ``engines``: the two sides, as in :func:`compare` (MuJoCo here from the paper's start, as before).
    Same point structure and summary as :func:`compare` (slip % per wheel, N of them); no characteristic
    frequencies (those of the paper are three-link notions). The sweeps are resumable and keyed by their
    identity (robot, gait, engine, method), so a changed plan refuses to reuse another plan's files.
    """
    xs = list(values) if values is not None else plan.grid(grid)
    if not xs:
        raise ValueError(f"chain plan {plan.name}: empty omega grid")
    out = check_output_dir(out)
    base = plan.gait(xs[0])
    fns = {label: PeriodicPoint(eng, plan.robot, base, method=plan.method if eng == "analytic" else "fixed-point",
                                options=engine_options(eng) if eng != "mujoco" else ())
           for label, eng in zip(("analytic", "mujoco"), engines)}
    points, _ = compare_points(fns, xs, out, key="omega", label=f"wave {plan.name}", jobs=jobs, progress=progress,
                               scheduler=scheduler)
    summary = summarize(points, None)
    summary["n_links"] = plan.n_links
    result = {"chain": plan.name, "n_links": plan.n_links, "param": "omega", "robot": robot_identity(plan.robot),
              "gait": {"kind": "wave", "beta": plan.beta, "lag": plan.lag}, "analytic_method": plan.method,
              "why": plan.why, "engines": list(engines), "points": points, "frequencies": None,
              "summary": summary}
    _atomic_json(out / "agreement.json", result)
    return result
