"""Attacks on the results store (issue 30): a signal that lands inside a point's compiled code, a lock file planted
as a symlink, results that stall, a grid finer than the store's key, a disk that fills up mid-run, a side file that
is a directory. Each must end as the CLI's contract says (130 / 143 interrupted with nothing recorded for the
point it stopped, 2 bad input, 4 a run failed), naming the file, with the results file valid and resumable."""

from __future__ import annotations

import csv
import errno
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from snake_mj.cli.main import main
from snake_mj.studies.executor import Interrupted, continued_calls, safe_call
from snake_mj.studies.store import FileLock, ResultsFileError, ResultsWriteError, TimedWriter, grid_key
from snake_mj.studies.sweep import FLUSH_EVERY_S, frange, read_rows, sweep

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
GRID = [1.0, 2.0, 3.0, 4.0, 5.0]


class Line:
    """A deterministic fake engine with an identity; ``stop_at``: the point whose compiled call a signal cuts short,
    raised as numba's dispatcher returns it (a SystemError caused by the signal's exception)."""

    def __init__(self, stop_at: float | None = None, signal_error: type = Interrupted) -> None:
        self.stop_at, self.signal_error, self.calls = stop_at, signal_error, []

    def identity(self) -> dict:
        return {"engine": "fake"}

    def __call__(self, w: float) -> dict:
        self.calls.append(w)
        if w == self.stop_at:
            numba_call_cut_short(self.signal_error)
        return {"delta_d_over_l": w / 10, "delta_theta": 0.5, "slip_percent": [10.0, 20.0, 30.0], "d_p_over_l": w,
                "gamma": 0.1, "kappa": 0.2, "mean_speed": 1.0, "periods": 2, "converged": True, "wall_s": 0.0,
                "method": "fake", "stable": True, "floquet": [0.25, 0.5, 0.75]}


class Continuing(Line):
    """:class:`Line` as a point function that continues from its neighbour (executor.continued_calls)."""

    continues = True

    def continue_from(self, w: float, start):
        return self(w), w


def numba_call_cut_short(kind: type) -> None:
    """What a signal inside numba's compiled driver comes back as: the handler's exception (Interrupted, or
    KeyboardInterrupt under Python's default handler) set while the dispatcher returned a result."""
    try:
        raise kind(signal.SIGINT) if kind is Interrupted else kind()
    except BaseException as exc:
        raise SystemError("CPUDispatcher(<function simulate_kernel at 0x7f>) returned a result with an exception "
                          "set") from exc


def values(out: Path) -> dict[float, tuple]:
    """Each point's row of a sweep file without its timing."""
    return {k: tuple(v for c, v in r.items() if c != "wall_s") for k, r in read_rows(out).items()}


# -- 1. a failure caused by a signal is a stop, never a failed point ---------------------------------------------------

@pytest.mark.parametrize("kind", [Interrupted, KeyboardInterrupt])
def test_a_signal_inside_a_point_is_no_failed_point(kind):
    """safe_call and continued_calls raise the stop that a point's SystemError was caused by, instead of recording
    'SystemError: CPUDispatcher(...) returned a result with an exception set' as the point's error; an ordinary
    error stays a failed point."""
    with pytest.raises(kind):
        safe_call(Line(stop_at=2.0, signal_error=kind), 2.0)
    with pytest.raises(kind):
        continued_calls(Continuing(stop_at=2.0, signal_error=kind), (1.0, 2.0, 3.0))

    def broken(w):
        raise SystemError("a real failure")

    assert safe_call(broken, 1.0) == (1.0, None, "SystemError: a real failure")


@pytest.mark.parametrize("engine", [Line, Continuing])
@pytest.mark.parametrize("kind", [Interrupted, KeyboardInterrupt])
def test_an_interrupted_sweep_records_no_failure_and_a_rerun_completes_it(tmp_path, engine, kind):
    """A sweep whose point is cut short by a signal stops (the signal's exception); its file holds no row for that
    point and no failed row; a rerun computes it and ends with a clean run's values."""
    out, clean = tmp_path / "s.csv", tmp_path / "clean.csv"
    with pytest.raises(kind):
        sweep(engine(stop_at=3.0, signal_error=kind), GRID, out, progress=False)
    rows = read_rows(out)
    assert 3.0 not in rows and all(r["converged"] == "True" for r in rows.values()), rows
    again = engine()
    sweep(again, GRID, out, progress=False)
    assert 3.0 in again.calls
    sweep(engine(), GRID, clean, progress=False)
    assert values(out) == values(clean)


SLOW_SWEEP = ["sweep", "--gait", "shifted-circle", "--omega-min", "2", "--omega-max", "5", "--omega-step", "0.01"]


def snake(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "snake_mj.cli.main", *args], cwd=cwd, env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


@pytest.mark.slow
def test_signals_at_a_spread_of_moments_never_leave_a_failed_row(tmp_path):
    """`snake sweep` (301 fixed points, one job: each point's compiled driver runs in the main process), with
    continuation (x.csv) and --cold-starts (y.csv: one call per point, where a signal's SystemError became the
    point's failed row 4 times in 5), signalled with SIGINT or SIGTERM at 8 moments spread over its computing
    (0 .. 1.05 s after its first write): each run exits 130 / 143 and its file never holds a failed row; reruns then
    exit 0 with the values of a clean run (Delta d / l and Delta theta to 1e-9, slip % to 1e-7: continuation's
    accuracy, tests/test_continuation.py)."""
    files = {False: tmp_path / "x.csv", True: tmp_path / "y.csv"}
    for i in range(8):
        cold, sig = i % 2 == 1, (signal.SIGINT, signal.SIGTERM, signal.SIGTERM, signal.SIGINT)[i % 4]
        out = files[cold]
        before = out.stat().st_mtime_ns if out.exists() else 0
        p = snake([*SLOW_SWEEP, "--out", str(out), *(["--cold-starts"] if cold else [])], tmp_path)
        end = time.monotonic() + 120
        while (not out.exists() or out.stat().st_mtime_ns == before) and p.poll() is None and time.monotonic() < end:
            time.sleep(0.005)
        time.sleep(0.15 * i)
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
        assert p.returncode in (0, 128 + sig), (i, p.returncode, err)
        failed = [r for r in csv.DictReader(out.open()) if r["converged"] != "True"]
        assert not failed, (i, sig, cold, failed[:1], err)
    runs = [snake([*SLOW_SWEEP, "--out", str(files[False])], tmp_path),
            snake([*SLOW_SWEEP, "--out", str(files[True]), "--cold-starts"], tmp_path),
            snake([*SLOW_SWEEP, "--out", str(tmp_path / "clean.csv")], tmp_path)]
    for p in runs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    ref = read_rows(tmp_path / "clean.csv")
    assert len(ref) == 301
    for out in files.values():
        got = read_rows(out)
        assert got.keys() == ref.keys()
        for k, b in ref.items():
            a = got[k]
            assert a["converged"] == b["converged"] == "True", (out.name, k, a["error"])
            assert abs(float(a["delta_d_over_l"]) - float(b["delta_d_over_l"])) <= 1e-9, (out.name, k)
            assert abs(float(a["delta_theta"]) - float(b["delta_theta"])) <= 1e-9, (out.name, k)
            for c in ("slip_percent_0", "slip_percent_1", "slip_percent_2"):
                assert abs(float(a[c]) - float(b[c])) <= 1e-7, (out.name, k, c)


# -- 2. lock files: never followed, never another file ----------------------------------------------------------------

@pytest.mark.parametrize("link", ["symlink", "hard link", "dangling symlink"])
def test_a_planted_lock_file_is_refused_and_its_target_kept(tmp_path, link):
    """A symlink (or a hard link) at FILE.lock is refused naming it, before any point is computed; the file it
    points to is neither truncated nor written (it held 'keep', and was overwritten with the pid)."""
    target, out = tmp_path / "p", tmp_path / "x.csv"
    target.write_text("keep\n")
    lock = tmp_path / "x.csv.lock"
    if link == "hard link":
        os.link(target, lock)
    else:
        os.symlink(target if link == "symlink" else tmp_path / "nowhere", lock)
    eng = Line()
    with pytest.raises(ResultsFileError, match="x.csv.lock"):
        sweep(eng, GRID, out, progress=False)
    assert target.read_text() == "keep\n" and eng.calls == [] and not (tmp_path / "nowhere").exists()
    assert os.path.lexists(lock)  # not ours to remove


def test_a_symlinked_map_lock_exits_2_naming_it(tmp_path, capsys):
    """`snake map` with a symlink at OUT/map.csv.lock: exit 2, one line naming it; the target untouched."""
    (tmp_path / "m").mkdir()
    (tmp_path / "p").write_text("keep\n")
    os.symlink(tmp_path / "p", tmp_path / "m" / "map.csv.lock")
    code = main(["map", "--x", "beta1=0.5:0.6:0.1", "--y", "mu=0.2:0.2:0.1", "--omega", "3", "--jobs", "1",
                 "--out", str(tmp_path / "m")])
    err = capsys.readouterr().err
    assert code == 2 and "map.csv.lock" in err and "symbolic link" in err and len(err.strip().splitlines()) == 1
    assert (tmp_path / "p").read_text() == "keep\n" and not (tmp_path / "m" / "map.csv").exists()


def test_the_lock_still_serialises_writers(tmp_path):
    """The lock made with O_EXCL / O_NOFOLLOW still excludes: a second holder waits until the first releases, and
    the lock file is gone after both."""
    out = tmp_path / "x.csv"
    first, order = FileLock(out), []
    first.acquire()

    def second():
        with FileLock(out, quiet=True):
            order.append("second")

    th = threading.Thread(target=second)
    th.start()
    time.sleep(0.3)
    order.append("first")
    first.release()
    th.join(5)
    assert order == ["first", "second"] and not (tmp_path / "x.csv.lock").exists()


# -- 3. finished points reach the disk within about a second, even when no further result comes ----------------------

class Stalls(Line):
    """Returns its first ``fast`` points at once, then blocks until ``go`` is set (workers that stopped)."""

    def __init__(self, fast: int) -> None:
        super().__init__()
        self.fast, self.go = fast, threading.Event()

    def __call__(self, w: float) -> dict:
        if len(self.calls) >= self.fast:
            self.go.wait(30)
        return super().__call__(w)


def test_finished_points_are_written_while_no_further_result_comes(tmp_path):
    """3 points finish at once, then the engine stalls: within FLUSH_EVERY_S + 0.5 s the file on disk holds those
    3 (it was written only when the next result came, so they stayed in memory for as long as the stall lasted)."""
    out, eng = tmp_path / "s.csv", Stalls(fast=3)
    th = threading.Thread(target=sweep, args=(eng, GRID, out), kwargs={"progress": False})
    th.start()
    try:
        end = time.monotonic() + 30
        while len(eng.calls) < 3 and time.monotonic() < end:
            time.sleep(0.01)
        ready = time.monotonic()
        while not (out.exists() and len(read_rows(out)) == 3) and time.monotonic() < ready + FLUSH_EVERY_S + 0.5:
            time.sleep(0.02)
        assert out.exists() and sorted(read_rows(out)) == [1.0, 2.0, 3.0]
    finally:
        eng.go.set()
        th.join(30)
    assert sorted(read_rows(out)) == GRID


def test_the_timed_writer_writes_each_change_once_and_the_latest(tmp_path, monkeypatch):
    """TimedWriter: no write without a change, one write per burst of changes, the latest state written."""
    import snake_mj.studies.store as store

    state, writes, real = {"n": 0}, [], store.atomic_write_text
    monkeypatch.setattr(store, "atomic_write_text", lambda p, text: (writes.append(text), real(p, text)))
    path = tmp_path / "t.txt"
    w = TimedWriter(path, lambda: f"{state['n']}\n", every=0.2)
    with w:
        time.sleep(0.4)
        assert writes == []
        for n in range(1, 6):
            with w.lock:
                state["n"] = n
                w.changed()
        time.sleep(0.6)
    assert writes == ["5\n"] and path.read_text() == "5\n" and not w.flush()


# -- 6. a grid finer than the store's key is refused, not merged ------------------------------------------------------

def test_a_grid_finer_than_the_key_exits_2_naming_step_and_resolution(tmp_path, capsys):
    """A sweep from 3 to 3.000000001 in steps of 1e-10 (11 points, one row in the file) exits 2 naming the step and
    the resolution, before anything is written; so do a map axis and close points given to sweep() directly."""
    out = tmp_path / "x.csv"
    code = main(["sweep", "--gait", "shifted-circle", "--omega-min", "3", "--omega-max", "3.000000001",
                 "--omega-step", "1e-10", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "--omega-step 1e-10" in err and "1e-09" in err and not out.exists()
    with pytest.raises(ValueError, match=r"--x beta1=\.\.\.:STEP 5e-10 .*1e-09"):
        from snake_mj.studies.maps import Axis
        Axis("beta1", 0.5, 0.5000000005, 5e-10).values("--x")
    with pytest.raises(ValueError, match="closer than the results file's resolution"):
        sweep(Line(), [3.0, 3.0000000001], out, progress=False)
    at = frange(3.0, 3.00000001, 1e-9)  # at the resolution: one row per point
    assert len({grid_key(v) for v in at}) == len(at) >= 10


# -- 14. a disk that fills up mid-run is a run failure, and the file stays valid -------------------------------------

def fill_disk_after(monkeypatch, out: Path, writes_ok: int, code: int) -> None:
    """The writes of ``out``'s temp file fail with ``code`` (ENOSPC, EFBIG) after ``writes_ok`` of them."""
    real, seen = Path.write_text, []

    def write_text(self, *args, **kwargs):
        if self.name.startswith(out.name + ".") and self.name[len(out.name) + 1:][:1].isdigit():
            seen.append(self)
            if len(seen) > writes_ok:
                raise OSError(code, os.strerror(code))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", write_text)


class Paced(Line):
    """:class:`Line` at 0.4 s a point: the timed writer writes between points."""

    def __call__(self, w: float) -> dict:
        time.sleep(0.4)
        return super().__call__(w)


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EFBIG])
def test_a_full_disk_mid_run_is_a_run_failure_and_the_file_resumes(tmp_path, monkeypatch, code):
    """The disk fails the sweep file's second write: ResultsWriteError naming the file and what it holds; the file
    is the first write's (valid), and a rerun resumes from it to every point."""
    out = tmp_path / "s.csv"
    fill_disk_after(monkeypatch, out, 1, code)
    with pytest.raises(ResultsWriteError) as info:
        sweep(Paced(), GRID, out, progress=False)
    msg, kept = str(info.value), read_rows(out)
    assert str(out) in msg and os.strerror(code) in msg and f"holds {len(kept)} valid points" in msg, msg
    assert 1 <= len(kept) < len(GRID) and all(r["converged"] == "True" for r in kept.values())
    assert not list(tmp_path.glob("*.tmp"))
    monkeypatch.undo()
    again = Line()
    sweep(again, GRID, out, progress=False)
    assert sorted(read_rows(out)) == GRID and not set(again.calls) & set(kept)


def test_a_full_disk_exits_4_naming_the_file(tmp_path, monkeypatch, capsys):
    """`snake sweep` whose file the disk cannot take: exit 4 ('run failed', not bad input), one line naming the
    file and what it holds."""
    out = tmp_path / "x.csv"
    fill_disk_after(monkeypatch, out, 0, errno.ENOSPC)
    code = main(["sweep", "--gait", "shifted-circle", "--omega-min", "2", "--omega-max", "2.3", "--omega-step", "0.1",
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 4 and "run failed" in err and str(out) in err and "No space left on device" in err, err
    assert "holds 0 valid points" in err and len(err.strip().splitlines()) == 1


# -- 15. side files that cannot be written are refused before any point is computed ---------------------------------

@pytest.mark.parametrize("side", ["x.csv.rows.sha256", "x.csv.rejected", "x.csv.lock"])
def test_a_side_file_that_is_a_directory_is_refused_before_computing(tmp_path, side):
    """A directory where the store writes a side file of x.csv: refused naming it, no point computed (the points
    were computed, then dropped at the first write, naming a temp file)."""
    (tmp_path / side).mkdir()
    eng = Line()
    with pytest.raises(ResultsFileError, match=side.replace(".", r"\.") + " is a directory"):
        sweep(eng, GRID, tmp_path / "x.csv", progress=False)
    assert eng.calls == [] and not (tmp_path / "x.csv").exists()


def test_a_checksum_directory_exits_2_naming_it(tmp_path, capsys):
    """The CLI: exit 2, one line naming FILE.rows.sha256."""
    (tmp_path / "x.csv.rows.sha256").mkdir()
    code = main(["sweep", "--gait", "shifted-circle", "--omega-min", "2", "--omega-max", "2.3", "--omega-step", "0.1",
                 "--out", str(tmp_path / "x.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "x.csv.rows.sha256 is a directory" in err and not (tmp_path / "x.csv").exists()


def test_a_signal_inside_numbas_compiled_driver_is_a_stop_not_a_failed_point():
    """The real thing, in this process: SIGINT (raised from a SIGALRM timer, so that it lands at 20 moments spread
    over 0.5 .. 4.3 ms inside repeated calls of the compiled driver, simulate_kernel) during a point run by safe_call
    under the CLI's handlers (stop_on_signals). Each time the point stops with Interrupted and safe_call records no
    failed point; numba returned most of them as 'SystemError: CPUDispatcher(...) returned a result with an
    exception set' (counted: at least one, else this test would not test the wrapping)."""
    from analytic.fast_kernel import simulate_fast
    from analytic.gaits import preset_gait
    from analytic.hybrid import initial_state
    from analytic.robot import RobotParams
    from snake_mj.studies.executor import stop_on_signals

    robot, gait = RobotParams(), preset_gait("shifted-circle", 8.0)
    y0 = initial_state(robot, gait)

    def point(w: float) -> dict:
        end = time.monotonic() + 5
        while time.monotonic() < end:
            simulate_fast(robot, gait, 0.0, gait.period, y0, None, None, record=False)
        return {}

    simulate_fast(robot, gait, 0.0, gait.period, y0, None, None, record=False)  # loaded before the timer starts
    recorded, wrapped = [], 0
    old = signal.signal(signal.SIGALRM, lambda signum, frame: signal.raise_signal(signal.SIGINT))
    try:
        for k in range(20):
            with pytest.raises(Interrupted) as info:
                with stop_on_signals():
                    signal.setitimer(signal.ITIMER_REAL, 0.0005 + 0.0002 * k)
                    recorded.append(safe_call(point, 1.0))
            wrapped += isinstance(info.value.__cause__, SystemError)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert recorded == [] and wrapped >= 1, (recorded[:2], wrapped)
