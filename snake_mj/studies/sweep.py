"""Parameter sweeps that write each point as it finishes and resume an interrupted run."""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from snake_mj.studies.executor import Interrupted, PointPool, cap_jobs, safe_call
from snake_mj.studies.store import (
    FileLock,
    atomic_write_text,
    check_identity,
    check_output_file,
    csv_text,
    grid_key,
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


def columns_for(n_links: int = 3, key: str = "omega") -> tuple[str, ...]:
    """The header of a sweep CSV over ``key`` for a chain of ``n_links``."""
    return (key,) + metric_keys(n_links) + _TAIL


METRIC_KEYS = metric_keys(3)
COLUMNS = columns_for(3)


def row_from_json(param: float, result: dict, key: str = "omega") -> dict:
    """A CSV row from a `periodic --json`-style dict (one slip column per wheel)."""
    row = {key: param}
    for k in _FRONT + _BACK:
        row[k] = result[k]
    for i, s in enumerate(result["slip_percent"]):
        row[f"slip_percent_{i}"] = s
    row.update(periods=result["periods"], converged=bool(result["converged"]),
               wall_s=round(result.get("wall_s", 0.0), 4), method=result.get("method", ""),
               stable="" if result.get("stable") is None else bool(result["stable"]),
               floquet="" if result.get("floquet") is None else json.dumps(result["floquet"]), error="")
    return row


def failed_row(param: float, error: str, key: str = "omega", n_links: int = 3) -> dict:
    row = dict.fromkeys(columns_for(n_links, key), "")
    row[key] = param
    row.update(converged=False, error=error)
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


def _progress(done: int, total: int, t0: float, label: str) -> None:
    if not sys.stderr.isatty() and done not in (total,) and done % max(1, total // 10):
        return
    frac = done / total if total else 1.0
    bar = "#" * int(30 * frac)
    el = time.perf_counter() - t0
    eta = el / done * (total - done) if done else float("nan")
    end = "\n" if done == total or not sys.stderr.isatty() else "\r"
    sys.stderr.write(f"{label} [{bar:<30}] {done}/{total}  {el:6.1f}s elapsed, ~{eta:5.1f}s left{end}")
    sys.stderr.flush()


_safe_call = safe_call  # the old private name

CACHE_VERSION = 2  # bump when engine results change, so old caches are not reused
#: Seconds between rewrites of a sweep file while points finish (and always at the end or on a signal):
#: one rewrite per point would make a long sweep quadratic in its size.
FLUSH_EVERY_S = 1.0


def identity_of(fn: Callable) -> dict | None:
    """What a cached result of ``fn`` depends on (``fn.identity()``), or None if it does not say."""
    ident_fn = getattr(fn, "identity", None)
    return None if ident_fn is None else {"cache_version": CACHE_VERSION, **ident_fn()}


def _check_identity(out: Path, fn: Callable) -> None:
    """Refuse to resume a sweep file written for other settings (robot, gait, engine, method, version)."""
    ident = identity_of(fn)
    if ident is not None:
        check_identity(Path(out), ident)


@dataclass
class SweepOutcome:
    """A finished sweep: its rows in the order asked, how many points its file holds, how many were computed."""

    rows: list[dict]
    held: int
    computed: int
    reused: int
    path: Path


def result_row(p: float, res: dict | None, err: str, key: str = "omega", n_links: int = 3) -> dict:
    """The CSV row of one evaluated point (failures and non-converged points carry their reason)."""
    if res is None:
        return failed_row(p, err, key, n_links)
    row = row_from_json(p, res, key)
    if not res["converged"]:
        row["error"] = "not converged: " + str(res.get("reason") or f"residual {res.get('residual')}")
    return row


def sweep(fn: Callable[[float], dict], params: Sequence[float], out: Path, *, key: str = "omega",
          jobs: int = 1, label: str = "sweep", progress: bool = True,
          columns: Sequence[str] | None = None) -> SweepOutcome:
    """:func:`run_sweep` with the bookkeeping: see there. ``columns``: the file's header (default
    ``columns_for(N, key)``, N = fn.robot.n_links or 3); every row read back must have exactly these fields."""
    out = check_output_file(out)
    for p in params:
        if not math.isfinite(p):
            raise ValueError(f"sweep parameter {p!r} is not finite")
    n_links = getattr(getattr(fn, "robot", None), "n_links", 3)
    columns = tuple(columns or columns_for(n_links, key))
    with FileLock(out, quiet=not progress):
        _check_identity(out, fn)
        loaded = load_csv_rows(out, columns, key)
        rows = loaded.rows
        if loaded.rejected or loaded.duplicates:
            report_rejected(out, loaded)
            atomic_write_text(out, csv_text([rows[k] for k in sorted(rows)], columns))
        todo = list(dict.fromkeys(p for p in params if grid_key(p) not in rows))
        n_total, n_done, t0 = len(params), len(params) - len(todo), time.perf_counter()
        last_flush, dirty, computed = t0, False, 0

        def flush() -> None:
            nonlocal last_flush, dirty
            if dirty:
                atomic_write_text(out, csv_text([rows[k] for k in sorted(rows)], columns))
                last_flush, dirty = time.perf_counter(), False

        try:
            with PointPool(fn, cap_jobs(jobs, len(todo), quiet=not progress)) as pool:
                for p, res, err in pool.results(todo):
                    rows[grid_key(p)] = result_row(p, res, err, key)
                    dirty, computed, n_done = True, computed + 1, n_done + 1
                    if time.perf_counter() - last_flush >= FLUSH_EVERY_S:
                        flush()
                    if progress:
                        _progress(n_done, n_total, t0, label)
        except Interrupted as exc:
            flush()
            exc.kept = f"{computed} points finished by this run are kept in {out} ({len(rows)} in all)"
            raise
        flush()
    if not todo and progress:
        _progress(n_total, n_total, t0, label)
    return SweepOutcome(rows=[rows[grid_key(p)] for p in params], held=len(rows), computed=computed,
                        reused=len(params) - len(todo), path=out)


def run_sweep(fn: Callable[[float], dict], params: Sequence[float], out: Path, *, key: str = "omega",
              jobs: int = 1, label: str = "sweep", progress: bool = True,
              columns: Sequence[str] | None = None) -> list[dict]:
    """Evaluate ``fn(p)`` (a `periodic --json` dict) at each p, keeping ``out`` up to date as points finish.

    Valid rows already in ``out`` are reused (resume); rows that are not (cut short, junk, changed
    duplicates) are set aside and recomputed; rows of other grids stay (the file is the union).
    Failures and non-converged points are written with converged = false and the reason in
    ``error``. One job writes ``out`` at a time (a second one waits). ``fn`` must be picklable for
    jobs > 1. Returns the rows in parameter order (reused ones as read from the file: strings).
    """
    return sweep(fn, params, out, key=key, jobs=jobs, label=label, progress=progress, columns=columns).rows


#: Most points one sweep may have (checked before the grid is built).
MAX_POINTS = 100_000


def frange(lo: float, hi: float, step: float, step_flag: str = "--omega-step",
           max_points: int = MAX_POINTS) -> list[float]:
    """lo, lo + step, ..., hi (inclusive, robust to float steps), rounded to 10 digits; at most max_points."""
    if not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(step)) or step <= 0 or hi < lo:
        raise ValueError(f"bad range: min {lo!r}, max {hi!r}, step {step!r}")
    count = math.floor((hi - lo) / step + 1e-9) + 1 if (hi - lo) / step < 1e18 else math.inf  # no int(inf)
    if count > max_points:
        raise ValueError(f"{step_flag} {step:g} from {lo:g} to {hi:g} gives {count:,} points; the limit is "
                         f"{max_points:,} points per sweep: use a larger {step_flag} or a narrower range")
    return [round(lo + k * step, 10) for k in range(count)]
