"""Parameter sweeps that write each point as it finishes and resume an interrupted run."""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

#: Columns of a sweep CSV (DESIGN.md): omega, the periodic --json keys, converged, error.
METRIC_KEYS = ("delta_d_over_l", "delta_theta", "slip_percent_0", "slip_percent_1", "slip_percent_2",
               "d_p_over_l", "gamma", "kappa", "mean_speed")
COLUMNS = ("omega",) + METRIC_KEYS + ("periods", "converged", "wall_s", "method", "stable", "floquet", "error")


def row_from_json(param: float, result: dict, key: str = "omega") -> dict:
    """A CSV row from a `periodic --json`-style dict."""
    row = {key: param}
    for k in ("delta_d_over_l", "delta_theta", "d_p_over_l", "gamma", "kappa", "mean_speed"):
        row[k] = result[k]
    for i in range(3):
        row[f"slip_percent_{i}"] = result["slip_percent"][i]
    row.update(periods=result["periods"], converged=bool(result["converged"]),
               wall_s=round(result.get("wall_s", 0.0), 4), method=result.get("method", ""),
               stable="" if result.get("stable") is None else bool(result["stable"]),
               floquet="" if result.get("floquet") is None else json.dumps(result["floquet"]), error="")
    return row


def failed_row(param: float, error: str, key: str = "omega") -> dict:
    row = dict.fromkeys(COLUMNS, "")
    row.pop("omega")
    row[key] = param
    row.update(converged=False, error=error)
    return row


def read_rows(path: Path, key: str = "omega") -> dict[float, dict]:
    """Rows already in a sweep file, keyed by their parameter value (rounded to 1e-9)."""
    if not path.exists():
        return {}
    with path.open(newline="") as f:
        return {round(float(r[key]), 9): r for r in csv.DictReader(f)}


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to a temp file beside ``path`` and rename it over: readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _atomic_write(path: Path, rows: Iterable[dict], columns: Sequence[str]) -> None:
    """Write the whole CSV to a temp file and rename it over ``path``: never a half-written file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns))
        w.writeheader()
        for r in rows:
            w.writerow(r)
    os.replace(tmp, path)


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


def _safe_call(fn: Callable[[float], dict], p: float) -> tuple[float, dict | None, str]:
    try:
        return p, fn(p), ""
    except Exception as exc:  # a failed point is recorded with its reason, never dropped
        return p, None, f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]


CACHE_VERSION = 2  # bump when engine results change, so old caches are not reused


def _check_identity(out: Path, fn: Callable) -> None:
    """Refuse to resume a sweep file written for other settings (robot, gait, engine, method, version).

    The identity is ``fn.identity()`` when the callable provides one; it is stored next to the CSV.
    """
    ident_fn = getattr(fn, "identity", None)
    if ident_fn is None:
        return
    ident = {"cache_version": CACHE_VERSION, **ident_fn()}
    meta = out.with_name(out.name + ".meta.json")
    if meta.exists():
        old = json.loads(meta.read_text())
        if old != ident:
            diff = sorted(k for k in set(old) | set(ident) if old.get(k) != ident.get(k))
            raise ValueError(f"{out} holds a sweep for other settings ({', '.join(diff)} differ); "
                             "use another output path or delete it")
    elif out.exists():
        raise ValueError(f"{out} exists but has no {meta.name}: written by an older version; delete it")
    else:
        atomic_write_text(meta, json.dumps(ident, indent=1))


def run_sweep(fn: Callable[[float], dict], params: Sequence[float], out: Path, *, key: str = "omega",
              jobs: int = 1, label: str = "sweep", progress: bool = True) -> list[dict]:
    """Evaluate ``fn(p)`` (a `periodic --json` dict) at each p, writing ``out`` after every point.

    Points already present in ``out`` are reused (resume). Failures and non-converged points are
    written with converged = false and the reason in ``error``. ``fn`` must be picklable for jobs > 1.
    Returns the rows in parameter order.
    """
    out = Path(out)
    _check_identity(out, fn)
    for p in params:
        if not math.isfinite(p):
            raise ValueError(f"sweep parameter {p!r} is not finite")
    columns = (key,) + COLUMNS[1:]
    done = read_rows(out, key)
    todo = [p for p in params if round(p, 9) not in done]
    rows = dict(done)
    t0 = time.perf_counter()
    n_total, n_done = len(params), len(params) - len(todo)

    def record(p: float, res: dict | None, err: str) -> None:
        nonlocal n_done
        if res is None:
            row = failed_row(p, err, key)
        else:
            row = row_from_json(p, res, key)
            if not res["converged"]:
                row["error"] = "not converged: " + str(res.get("reason") or f"residual {res.get('residual')}")
        rows[round(p, 9)] = row
        _atomic_write(out, [rows[k] for k in sorted(rows)], columns)
        n_done += 1
        if progress:
            _progress(n_done, n_total, t0, label)

    if jobs <= 1 or len(todo) <= 1:
        for p in todo:
            record(*_safe_call(fn, p))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            futs = [ex.submit(_safe_call, fn, p) for p in todo]
            for fu in as_completed(futs):
                record(*fu.result())
    if not todo and progress:
        _progress(n_total, n_total, t0, label)
    return [rows[round(p, 9)] for p in params]


def frange(lo: float, hi: float, step: float) -> list[float]:
    """lo, lo + step, ..., hi (inclusive, robust to float steps), rounded to 10 digits."""
    if not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(step)) or step <= 0 or hi < lo:
        raise ValueError(f"bad range: min {lo!r}, max {hi!r}, step {step!r}")
    n = int(math.floor((hi - lo) / step + 1e-9))
    return [round(lo + k * step, 10) for k in range(n + 1)]
