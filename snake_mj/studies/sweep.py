"""Parameter sweeps that write each point as it finishes and resume an interrupted run."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from snake_mj.studies.executor import ClusterError, Interrupted, PointPool, cap_jobs
from snake_mj.studies.store import (
    KEY_RESOLUTION,
    SOFT_ENGINES,
    UNRESOLVED_FIELD,
    FileLock,
    ResultsWriteError,
    TimedWriter,
    atomic_write_text,
    check_identity,
    check_output_file,
    check_side_files,
    csv_text,
    grid_key,
    key_columns,
    load_csv_rows,
    report_rejected,
)

__all__ = ["COLUMNS", "METRIC_KEYS", "atomic_write_text", "failed_row", "frange", "read_rows", "row_from_json",
           "run_sweep", "sweep", "columns_for", "metric_keys", "slip_columns"]

#: Columns of a sweep CSV (docs/design.md): omega, the periodic --json keys, converged, error. The slip
#: percentages take one column per wheel, slip_percent_0 .. slip_percent_{N-1} (``columns_for``).
_FRONT = ("delta_d_over_l", "delta_theta")
_BACK = ("d_p_over_l", "gamma", "kappa", "mean_speed")
_TAIL = ("periods", "converged", "wall_s", "method", "stable", "floquet", "error")


def metric_keys(n_links: int = 3) -> tuple[str, ...]:
    """The metric columns of a sweep of a chain of ``n_links`` (three for the paper's robot)."""
    return _FRONT + tuple(f"slip_percent_{i}" for i in range(n_links)) + _BACK


def columns_for(n_links: int = 3, key="omega") -> tuple[str, ...]:
    """The header of a sweep CSV over ``key`` for a chain of ``n_links``; a map (``key`` = (x, y)) has both
    parameter columns first, then every column of a sweep CSV (omega too, where it is not x or y)."""
    keys = key_columns(key)
    return keys + (() if "omega" in keys else ("omega",) if len(keys) > 1 else ()) + metric_keys(n_links) + _TAIL


METRIC_KEYS = metric_keys(3)
COLUMNS = columns_for(3)


def _key_fields(key, param) -> dict:
    keys = key_columns(key)
    values = (param,) if isinstance(key, str) else tuple(param)
    if len(values) != len(keys):
        raise ValueError(f"point {param!r} does not match the parameters {keys}")
    return dict(zip(keys, values))


def row_from_json(param, result: dict, key="omega") -> dict:
    """A CSV row from a `periodic --json`-style dict (one slip column per wheel)."""
    row = _key_fields(key, param)
    if "omega" not in row and not isinstance(key, str):
        row["omega"] = result.get("omega", "")
    for k in _FRONT + _BACK:
        row[k] = result[k]
    for i, s in enumerate(result["slip_percent"]):
        row[f"slip_percent_{i}"] = s
    row.update(periods=result["periods"], converged=bool(result["converged"]),
               wall_s=round(result.get("wall_s", 0.0), 4), method=result.get("method", ""),
               stable="" if result.get("stable") is None else bool(result["stable"]),
               floquet="" if result.get("floquet") is None else json.dumps(result["floquet"]), error="")
    return row


def one_line(text: str, limit: int = 500) -> str:
    """An error text as one CSV-safe line: a row whose error held a line break was read back as corrupt and
    recomputed on every rerun (issue 19)."""
    return " ".join(str(text).split())[:limit]


def failed_row(param, error: str, key="omega", n_links: int = 3) -> dict:
    row = dict.fromkeys(columns_for(n_links, key), "")
    row.update(_key_fields(key, param))
    row.update(converged=False, error=one_line(error))
    return row


def slip_columns(row: dict) -> list[str]:
    """The slip_percent_i columns a row carries, in wheel order."""
    n = 0
    while f"slip_percent_{n}" in row:
        n += 1
    return [f"slip_percent_{i}" for i in range(n)]


def read_rows(path: Path, key: str = "omega", columns: Sequence[str] | None = None) -> dict[float, dict]:
    """The valid rows of a sweep file, keyed by their parameter value (rounded to 1e-9); see snake_mj.studies.store."""
    return load_csv_rows(Path(path), columns or (key,) + COLUMNS[1:], key).rows


def progress_bar(total: int, done: int, label: str, quiet: bool = False):
    """One progress bar per job (tqdm on stderr); silent when stderr is not a terminal or ``quiet``."""
    from tqdm import tqdm

    return tqdm(total=total, initial=done, desc=label, unit="pt", disable=quiet or not sys.stderr.isatty(),
                dynamic_ncols=True, leave=True)


CACHE_VERSION = 4  # bump when results or columns change (4: the slip_unresolved column, issue 32): old files set aside
#: Seconds from a finished point to the rewrite of the sweep file that holds it (store.TimedWriter, whether or not
#: another point finishes; and always at the end or on a signal): one rewrite per point would make a long sweep
#: quadratic in its size.
FLUSH_EVERY_S = 1.0


def identity_of(fn: Callable) -> dict | None:
    """What a cached result of ``fn`` depends on (``fn.identity()``), or None if it does not say."""
    ident_fn = getattr(fn, "identity", None)
    return None if ident_fn is None else {"cache_version": CACHE_VERSION, **ident_fn()}


def _check_identity(out: Path, fn: Callable, meta: Path | None = None) -> None:
    """Refuse to resume a sweep file written for other settings (robot, gait, engine, method, version)."""
    ident = identity_of(fn)
    if ident is not None:
        check_identity(Path(out), ident, meta)


def check_resolution(params: Sequence) -> None:
    """ValueError unless distinct points of ``params`` have distinct keys in the results file (:func:`grid_key`):
    points closer than its resolution would be merged into one row, silently (issue 30)."""
    seen: dict = {}
    for p in params:
        q = seen.setdefault(grid_key(p), p)
        if q != p:
            raise ValueError(f"the points {q!r} and {p!r} are closer than the results file's resolution, "
                             f"{KEY_RESOLUTION:g}: they would be one row; space the points wider")


@dataclass
class SweepOutcome:
    """A finished sweep: its rows in the order asked, how many points its file holds, how many were computed."""

    rows: list[dict]
    held: int
    computed: int
    reused: int
    path: Path


def result_row(p, res: dict | None, err: str, key="omega", n_links: int = 3, extra: Sequence[str] = ()) -> dict:
    """The CSV row of one evaluated point (failures and non-converged points carry their reason).

    extra: further columns, each the JSON of the result's key of that name (empty where it has none)."""
    if res is None:
        return dict(failed_row(p, err, key, n_links), **dict.fromkeys(extra, ""))
    row = row_from_json(p, res, key)
    for k in extra:
        row[k] = "" if res.get(k) is None else json.dumps(res[k])
    if not res["converged"]:
        row["error"] = one_line("not converged: " + str(res.get("reason") or f"residual {res.get('residual')}"))
    return row


def sweep(fn: Callable, params: Sequence, out: Path, *, key="omega", jobs: int = 1, label: str = "sweep",
          progress: bool = True, columns: Sequence[str] | None = None, scheduler: str | None = None,
          meta: Path | None = None) -> SweepOutcome:
    """:func:`run_sweep` with the bookkeeping: see there. ``columns``: the file's header (default
    ``columns_for(N, key)``, N = fn.robot.n_links or 3); every row read back must have exactly these fields;
    columns beyond the default hold the JSON of the result's key of that name (e.g. normal_force_ratio).
    ``key`` may be a pair of names (a map): then each point is an (x, y) pair. ``scheduler``: a dask
    scheduler address to run on (default: this machine, ``jobs`` workers). ``meta``: the identity file
    (default FILE.meta.json)."""
    out = check_output_file(out)
    for p in params:
        if not all(math.isfinite(v) for v in (p if isinstance(p, tuple) else (p,))):
            raise ValueError(f"sweep parameter {p!r} is not finite")
    check_resolution(params)
    n_links = getattr(getattr(fn, "robot", None), "n_links", 3)
    columns = tuple(columns or columns_for(n_links, key))
    if getattr(fn, "engine", None) in SOFT_ENGINES and UNRESOLVED_FIELD not in columns:
        columns += (UNRESOLVED_FIELD,)  # a soft engine's null slip % carries its reason (analytic.slip_estimate)
    extra = tuple(c for c in columns if c not in columns_for(n_links, key))
    check_side_files(out, meta)
    with FileLock(out, quiet=not progress):
        _check_identity(out, fn, meta)
        loaded = load_csv_rows(out, columns, key)
        rows = loaded.rows
        if loaded.rejected or loaded.duplicates or loaded.unsigned:  # unsigned: rows of an older file, signed now
            report_rejected(out, loaded)
            atomic_write_text(out, csv_text([rows[k] for k in sorted(rows)], columns))
        todo = list(dict.fromkeys(p for p in params if grid_key(p) not in rows))
        computed, held = 0, len(rows)
        writer = TimedWriter(out, lambda: csv_text([rows[k] for k in sorted(rows)], columns), FLUSH_EVERY_S)

        def flush() -> None:
            try:
                writer.flush()
            except ResultsWriteError as exc:  # the file keeps what it held before: say what, and how to go on
                kept = held if writer.written is None else len(writer.written.shas)
                raise ResultsWriteError(f"{exc}: {out} holds {kept} valid points, and {len(rows) - kept} finished "
                                        "in memory are lost; make room and rerun to resume", exc.errno) from exc

        workers = jobs if scheduler else cap_jobs(jobs, len(todo), quiet=not progress)
        bar = progress_bar(len(params), len(params) - len(todo), label, quiet=not progress)
        try:
            with writer, bar, PointPool(fn, workers, scheduler, quiet=not progress) as pool:
                for p, res, err in pool.results(todo):
                    row = result_row(p, res, err, key, n_links, extra)
                    with writer.lock:
                        rows[grid_key(p)] = row
                        writer.changed()
                    computed += 1
                    bar.update(1)
                    if writer.failed:  # the disk failed a write: stop computing what cannot be kept
                        flush()
            flush()
        except (Interrupted, KeyboardInterrupt) as exc:  # KeyboardInterrupt: a caller without stop_on_signals
            flush()
            if isinstance(exc, Interrupted):
                exc.kept = f"{computed} points finished by this run are kept in {out} ({len(rows)} in all)"
            raise
        except ClusterError as exc:
            flush()
            raise ClusterError(f"{exc}; {computed} points finished by this run are kept in {out} "
                               f"({len(rows)} in all): rerun to resume") from exc
    return SweepOutcome(rows=[rows[grid_key(p)] for p in params], held=len(rows), computed=computed,
                        reused=len(params) - len(todo), path=out)


def run_sweep(fn: Callable, params: Sequence, out: Path, *, key="omega", jobs: int = 1, label: str = "sweep",
              progress: bool = True, columns: Sequence[str] | None = None, scheduler: str | None = None) -> list[dict]:
    """Evaluate ``fn(p)`` (a `periodic --json` dict) at each p, keeping ``out`` up to date as points finish.

    Valid rows already in ``out`` are reused (resume); rows that are not (cut short, junk, changed
    duplicates) are set aside and recomputed; rows of other grids stay (the file is the union).
    Failures and non-converged points are written with converged = false and the reason in
    ``error``. One job writes ``out`` at a time (a second one waits). ``fn`` must be picklable for
    jobs > 1. Returns the rows in parameter order (reused ones as read from the file: strings).
    """
    return sweep(fn, params, out, key=key, jobs=jobs, label=label, progress=progress, columns=columns,
                 scheduler=scheduler).rows


#: Most points one sweep may have (checked before the grid is built).
MAX_POINTS = 100_000


def frange(lo: float, hi: float, step: float, step_flag: str = "--omega-step",
           max_points: int = MAX_POINTS) -> list[float]:
    """lo, lo + step, ..., hi (inclusive, robust to float steps), rounded to 10 digits; at most max_points."""
    if not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(step)):
        raise ValueError(f"{step_flag}: the range needs finite numbers, got min {lo!r}, max {hi!r}, step {step!r}")
    if step <= 0:
        raise ValueError(f"{step_flag} must be > 0, got {step!r}")
    if hi < lo:
        base = step_flag.removesuffix("-step")
        raise ValueError(f"{base}-min {lo!r} > {base}-max {hi!r}: the range is empty" if base != step_flag else
                         f"{step_flag}: min {lo!r} > max {hi!r}, the range is empty")
    count = math.floor((hi - lo) / step + 1e-9) + 1 if (hi - lo) / step < 1e18 else math.inf  # no int(inf)
    if count > max_points:
        raise ValueError(f"{step_flag} {step:g} from {lo:g} to {hi:g} gives {count:,} points; the limit is "
                         f"{max_points:,} points per sweep: use a larger {step_flag} or a narrower range")
    if step < KEY_RESOLUTION:  # checked before the grid is built
        raise ValueError(f"{step_flag} {step:g} is finer than the results file's resolution, {KEY_RESOLUTION:g} "
                         f"(points closer than that are one row): use a {step_flag} of at least {KEY_RESOLUTION:g}")
    grid = [round(lo + k * step, 10) for k in range(count)]
    keys = [grid_key(v) for v in grid]
    if len(set(keys)) < len(keys):  # float resolution at large values, or a step just above the key's
        i = next(i for i in range(1, len(keys)) if keys[i] == keys[i - 1])
        raise ValueError(f"{step_flag} {step:g} from {lo!r} to {hi!r} gives points closer than the results file's "
                         f"resolution, {KEY_RESOLUTION:g} ({grid[i - 1]!r} and {grid[i]!r} would be one row): use a "
                         "larger step")
    return grid
