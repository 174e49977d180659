"""Resume after a SIGKILL: a `snake sweep` (2 workers) and a `snake compare` killed mid-way leave a valid file
(every row complete and parseable, nothing torn), and a rerun computes only the missing points, keeps the
finished rows as they were, and ends with the values of an uninterrupted run (both engines are deterministic).

The sweep uses the transient method on omega 7 .. 9.9 (30 points, ~5 s on 2 cores) so that the kill lands
between the store's once-a-second rewrites; compare runs a 5-point grid."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from polling import wait_for

from snake_mj.cli.main import main
from snake_mj.studies.compare import SLIP_COLUMNS
from snake_mj.studies.store import load_csv_rows
from snake_mj.studies.sweep import COLUMNS

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
SWEEP = ["sweep", "--engine", "analytic", "--method", "transient", "--omega-min", "7", "--omega-max", "9.9",
         "--omega-step", "0.1", "--jobs", "2"]
N_SWEEP = 30
# No-slip grid: no characteristic frequency inside it, so compare does no root-finding (MuJoCo ~0.6 s a point).
COMPARE = ["compare", "--gait", "shifted-circle", "--omega-min", "2", "--omega-max", "2.4", "--omega-step", "0.1",
           "--jobs", "1"]
N_COMPARE = 5
TIMING = {"wall_s"}  # the only column that may differ between two runs of one point


def start(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "snake_mj.cli.main", *args], cwd=cwd, env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def descendants(pid: int) -> list[int]:
    """Every live process below ``pid`` (the dask nannies and their worker processes)."""
    kids = []
    for task in Path(f"/proc/{pid}/task").glob("*"):  # every thread: dask starts its workers from a thread
        try:
            kids += [int(c) for c in (task / "children").read_text().split()]
        except FileNotFoundError:
            pass
    return kids + [d for k in kids for d in descendants(k)]


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def kill_all(p: subprocess.Popen, pids: set[int]) -> None:
    """Cleanup whatever a failed test left running: the process, then every worker it had (by pid)."""
    pids = set(pids) | set(descendants(p.pid))
    for pid in [p.pid, *sorted(pids)]:
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    p.communicate()


def columns_of(path: Path) -> tuple[str, ...]:
    """A sweep file's columns: a sweep's, or a comparison's (snake_mj.studies.compare.SLIP_COLUMNS beside them)."""
    return COLUMNS + SLIP_COLUMNS if path.parent.name == "cmp" else COLUMNS


def n_rows(path: Path) -> int:
    try:
        return len(load_csv_rows(path, columns_of(path), "omega").rows) if path.exists() else 0
    except (OSError, ValueError):  # e.g. the file replaced between two reads; the next poll sees the new one
        return 0


def check_valid(path: Path) -> list[str]:
    """Assert ``path`` is a complete sweep CSV (header, every line newline-terminated, one field per column,
    each number parses, converged True/False, the store rejects nothing); its data lines."""
    text = path.read_text()
    assert text.endswith("\n"), "last row torn"
    rows = list(csv.reader(io.StringIO(text, newline="")))
    columns = columns_of(path)
    assert tuple(rows[0]) == columns
    for r in rows[1:]:
        assert len(r) == len(columns), r
        rec = dict(zip(columns, r))
        assert rec["converged"] in ("True", "False"), rec
        for k in COLUMNS:
            if k not in ("converged", "method", "stable", "floquet", "error") and rec[k] != "":
                float(rec[k])
    loaded = load_csv_rows(path, columns, "omega")
    assert loaded.rejected == [] and loaded.duplicates == 0
    assert len(loaded.rows) == len(rows) - 1
    return text.splitlines()[1:]


def same_values(a: dict, b: dict, where: str) -> None:
    """Rows (or JSON objects) equal in every non-timing field, floats to 1e-12 relative."""
    assert set(a) == set(b), where
    for k in a:
        if k in TIMING:
            continue
        x, y = a[k], b[k]
        if isinstance(x, dict) and isinstance(y, dict):
            same_values(x, y, f"{where}.{k}")
            continue
        if isinstance(x, list) and isinstance(y, list):
            assert len(x) == len(y), (where, k)
            for i, (u, v) in enumerate(zip(x, y)):
                same_values({"v": u}, {"v": v}, f"{where}.{k}[{i}]")
            continue
        try:
            fx, fy = float(x), float(y)
        except (TypeError, ValueError):
            assert x == y, (where, k, x, y)
            continue
        if isinstance(x, bool) or isinstance(y, bool) or not (math.isfinite(fx) and math.isfinite(fy)):
            assert x == y, (where, k, x, y)
        else:
            assert abs(fx - fy) <= 1e-12 * max(1.0, abs(fx)), (where, k, x, y)


def rows_by_omega(path: Path) -> dict[float, dict]:
    with path.open(newline="") as f:
        return {round(float(r["omega"]), 9): r for r in csv.DictReader(f)}


def kill_when(p: subprocess.Popen, path: Path, total: int, seen: set[int]) -> int:
    """SIGKILL ``p`` as soon as ``path`` holds at least one row; the rows then. ``seen`` collects its workers
    (for the check that they die, and for the cleanup)."""

    def ready() -> bool:
        seen.update(descendants(p.pid))
        return n_rows(path) > 0 or p.poll() is not None

    assert wait_for(ready, 90), "no row was written"
    assert p.poll() is None, f"the run ended (rc {p.returncode}) before it could be killed: {p.stderr.read()}"
    seen.update(descendants(p.pid))
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=10)
    assert wait_for(lambda: not any(alive(w) for w in seen), 10), "a worker outlived the SIGKILLed main process"
    n = n_rows(path)
    assert 0 < n < total, f"the kill did not land mid-run ({n} of {total} rows)"
    return n


@pytest.mark.slow
def test_sweep_resumes_after_sigkill(tmp_path):
    """SIGKILL a 2-worker `snake sweep` (30 transient points) after its first rows are written: the file is
    valid and the workers die; the rerun exits 0, says it computed exactly the missing points and reused the
    rest, keeps the finished rows byte for byte, holds every point once, and equals an uninterrupted run."""
    out = tmp_path / "k.csv"
    p = start([*SWEEP, "--out", str(out)], tmp_path)
    workers: set[int] = set()
    try:
        n = kill_when(p, out, N_SWEEP, workers)
        before = check_valid(out)
        assert len(before) == n

        again = subprocess.run([sys.executable, "-m", "snake_mj.cli.main", *SWEEP, "--out", str(out)], cwd=tmp_path,
                               env=ENV, text=True, capture_output=True, timeout=120)
        assert again.returncode == 0, again.stderr
        assert "Traceback" not in again.stderr and "corrupt" not in again.stderr
        m = re.search(r"(\d+) points asked, (\d+) computed by this run, (\d+) reused; the file holds (\d+) points; "
                      r"0 failed", again.stderr)
        assert m, again.stderr
        assert tuple(map(int, m.groups())) == (N_SWEEP, N_SWEEP - n, n, N_SWEEP)
        after = check_valid(out)
        assert len(after) == N_SWEEP and len(set(after)) == N_SWEEP
        assert set(before) <= set(after), "a finished row was recomputed or changed"
        got = rows_by_omega(out)
        assert sorted(got) == [round(7 + 0.1 * k, 9) for k in range(N_SWEEP)]
        assert not list(tmp_path.glob("*.tmp")) and not (tmp_path / "k.csv.lock").exists()

        ref = tmp_path / "ref.csv"  # in this process (two worker threads, no worker process): the same numbers
        assert main([*SWEEP, "--out", str(ref)]) == 0
        want = rows_by_omega(ref)
        assert sorted(want) == sorted(got)
        for w in want:
            same_values(got[w], want[w], f"omega {w}")
    finally:
        kill_all(p, workers)


@pytest.mark.slow
def test_compare_resumes_after_sigkill(tmp_path):
    """SIGKILL `snake compare` while its MuJoCo sweep is part-written: analytic.csv is complete, mujoco.csv
    valid, no agreement.json; the rerun exits 0, leaves analytic.csv untouched, keeps the finished MuJoCo rows
    byte for byte (their wall_s too: not recomputed), and its agreement.json equals an uninterrupted run's."""
    out = tmp_path / "cmp"
    p = start([*COMPARE, "--out", str(out)], tmp_path)
    workers: set[int] = set()
    try:
        n = kill_when(p, out / "mujoco.csv", N_COMPARE, workers)
        analytic = check_valid(out / "analytic.csv")
        assert len(analytic) == N_COMPARE
        analytic_text = (out / "analytic.csv").read_text()
        before = check_valid(out / "mujoco.csv")
        assert len(before) == n
        assert not (out / "agreement.json").exists()

        again = subprocess.run([sys.executable, "-m", "snake_mj.cli.main", *COMPARE, "--out", str(out)],
                               cwd=tmp_path, env=ENV, text=True, capture_output=True, timeout=120)
        assert again.returncode == 0, again.stderr
        assert "Traceback" not in again.stderr and "corrupt" not in again.stderr
        assert (out / "analytic.csv").read_text() == analytic_text
        after = check_valid(out / "mujoco.csv")
        assert len(after) == N_COMPARE and len(set(after)) == N_COMPARE
        assert set(before) <= set(after), "a finished MuJoCo row was recomputed or changed"
        assert not list(out.glob("*.tmp")) and not list(out.glob("*.lock"))
        got = json.loads((out / "agreement.json").read_text())
        assert got["summary"]["points"] == N_COMPARE and got["summary"]["failed"] == 0

        ref = tmp_path / "ref"
        assert main([*COMPARE, "--out", str(ref)]) == 0
        want = json.loads((ref / "agreement.json").read_text())
        same_values(got, want, "agreement")
        for eng in ("analytic", "mujoco"):
            a, b = rows_by_omega(out / f"{eng}.csv"), rows_by_omega(ref / f"{eng}.csv")
            assert sorted(a) == sorted(b)
            for w in a:
                same_values(a[w], b[w], f"{eng} omega {w}")
    finally:
        kill_all(p, workers)
