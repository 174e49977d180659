"""A job stops when told and leaves nothing behind: SIGINT (Ctrl-C to the process group) and SIGTERM stop
a 2-worker `snake sweep` within 3 s with every finished point kept, exit 130 / 143 with one line and no
traceback; a SIGKILLed main process leaves no worker alive; two writers on one --out lose nothing."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from polling import wait_for

from snake_mj.studies.store import FileLock, load_csv_rows
from snake_mj.studies.sweep import COLUMNS

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
# The analytic engine's points run on worker threads by default (their kernels release the GIL); these tests
# are about worker processes, so they ask for them (the threaded case: test_signal_stops_a_threaded_sweep).
PROCESSES = dict(ENV, SNAKE_DASK_WORKERS="processes")
THREADS = dict(ENV, SNAKE_DASK_WORKERS="threads")
# 81 transient points: ~10 s of work on 2 cores, so the signal always lands mid-sweep.
LONG = ["--omega-min", "2", "--omega-max", "10", "--omega-step", "0.1", "--method", "transient", "--jobs", "2"]


def start(args: list[str], cwd: Path, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "snake_mj.cli.main", *args], cwd=cwd, env=env or ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def children(pid: int) -> list[int]:
    """Every process below ``pid``, started by any of its threads (dask's event-loop thread starts the workers,
    forked from multiprocessing's fork server: grandchildren, beside the fork server and the resource tracker)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            kids = [int(c) for c in (task / "children").read_text().split()]
        except FileNotFoundError:
            continue
        for c in kids:
            out += [c, *children(c)] if Path(f"/proc/{c}").exists() else [c]
    return out


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def lock_waiters(lock_file: Path) -> int:
    """Processes blocked in flock on ``lock_file`` (the '->' entries of /proc/locks for its inode)."""
    ino = str(lock_file.stat().st_ino)
    return sum(1 for line in Path("/proc/locks").read_text().splitlines()
               if "->" in line and line.split()[-3].split(":")[-1] == ino)


def kill_all(p: subprocess.Popen, pids: list[int]) -> None:
    """Cleanup whatever a failed test left running (the group, then any listed worker)."""
    for pid in [p.pid, *pids]:
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    p.communicate()


def stop(p: subprocess.Popen, how: str) -> tuple[str, float]:
    """Ctrl-C (SIGINT to the whole process group) or SIGTERM to the main process; (stderr, seconds to exit)."""
    t = time.perf_counter()
    if how == "SIGINT":
        os.killpg(p.pid, signal.SIGINT)
    else:
        p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=10)
    return err, time.perf_counter() - t


def running_sweep(tmp_path: Path) -> tuple[subprocess.Popen, list[int], int]:
    """A long 2-worker sweep that has written its first rows: (process, worker pids, rows written so far)."""
    out = tmp_path / "k.csv"
    p = start(["sweep", *LONG, "--out", str(out)], tmp_path, PROCESSES)
    assert wait_for(out.exists, 60), "the sweep never wrote its file"
    assert wait_for(lambda: len(children(p.pid)) >= 4, 10)  # 2 workers, the fork server, the resource tracker
    n = len(load_csv_rows(out, COLUMNS, "omega").rows)
    return p, children(p.pid), n


@pytest.mark.parametrize("how, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_signal_stops_a_parallel_sweep_and_keeps_finished_points(tmp_path, how, code):
    """Ctrl-C (SIGINT to the whole process group) or SIGTERM to the main process: exit 130 / 143 within 3 s,
    one 'stopped by' line and no traceback, the workers gone, and the file valid with every point that had
    been written (and those finished since) still there."""
    p, workers, before = running_sweep(tmp_path)
    try:
        err, latency = stop(p, how)
        assert p.returncode == code and latency < 3.0, (p.returncode, latency)
        assert "Traceback" not in err
        assert err.strip().splitlines()[-1].startswith(f"snake: stopped by {how};")
        assert err.count("snake: stopped") == 1
        assert wait_for(lambda: not any(alive(w) for w in workers), 3)
        loaded = load_csv_rows(tmp_path / "k.csv", COLUMNS, "omega")
        assert loaded.rejected == [] and len(loaded.rows) >= max(before, 1)
        assert not list(tmp_path.glob("*.tmp")) and not (tmp_path / "k.csv.lock").exists()
    finally:
        kill_all(p, workers)


@pytest.mark.parametrize("how, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_signal_stops_a_threaded_sweep(tmp_path, how, code):
    """The same stop for a sweep whose points run on two worker threads of the main process (the default for
    the compiled engines): exit 130 / 143 within 3 s, one 'stopped by' line, no traceback, no worker process
    started at all, and a valid file with the points written before the signal."""
    out = tmp_path / "k.csv"
    # 4001 fixed points (~20 s on 2 threads, ms each): the default threaded case, so the signal lands mid-sweep
    dense = ["--omega-min", "2", "--omega-max", "10", "--omega-step", "0.002", "--jobs", "2"]
    p = start(["sweep", *dense, "--out", str(out)], tmp_path, THREADS)
    try:
        assert wait_for(out.exists, 60), "the sweep never wrote its file"
        assert children(p.pid) == []
        before = len(load_csv_rows(out, COLUMNS, "omega").rows)
        err, latency = stop(p, how)
        assert p.returncode == code and latency < 3.0, (p.returncode, latency, err[-2000:])
        assert "Traceback" not in err and err.count("snake: stopped") == 1
        assert err.strip().splitlines()[-1].startswith(f"snake: stopped by {how};")
        loaded = load_csv_rows(out, COLUMNS, "omega")
        assert loaded.rejected == [] and len(loaded.rows) >= max(before, 1)
        assert not list(tmp_path.glob("*.tmp")) and not (tmp_path / "k.csv.lock").exists()
    finally:
        kill_all(p, [])


@pytest.mark.parametrize("delay", [0.7, 1.2, 1.8])
def test_ctrl_c_during_start_up_stops_a_threaded_map(tmp_path, delay):
    """Ctrl-C while `snake map` imports, loads the kernels or starts its (threaded) cluster is not lost (issue 19:
    it was ignored while the worker processes started, and the map ran on to exit 0): exit 130 within 3 s, one
    line, no traceback."""
    p = start(["map", "--x", "omega=2:10:0.1", "--y", "mu=0.1:0.3:0.05", "--gait", "shifted-circle", "--jobs", "2",
               "--out", str(tmp_path / "m")], tmp_path)
    try:
        time.sleep(delay)
        err, latency = stop(p, "SIGINT")
        assert p.returncode == 130 and latency < 3.0, (p.returncode, err[-2000:])
        assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("snake: stopped by SIGINT")
    finally:
        kill_all(p, [])


@pytest.mark.parametrize("delay", [1.2, 1.6, 2.0])
def test_ctrl_c_during_start_up_stops_a_process_sweep(tmp_path, delay):
    """Ctrl-C while a sweep on worker processes imports, loads or starts its cluster (~1.3-2.3 s here) is not lost:
    the parent keeps its SIGINT, only the fork server the workers come from blocks it (issue 19: the whole start
    ignored it, and the sweep ran on to exit 0). Exit 130 within 3 s, one line, no traceback, and no warning from
    multiprocessing's resource tracker about the semaphores of the cluster it stopped."""
    p = start(["sweep", *LONG, "--out", str(tmp_path / "k.csv")], tmp_path, PROCESSES)
    try:
        time.sleep(delay)
        err, latency = stop(p, "SIGINT")
        assert p.returncode == 130 and latency < 3.0, (p.returncode, err[-2000:])
        assert "Traceback" not in err and "resource_tracker" not in err, err[-2000:]
        assert err.strip().splitlines()[-1].startswith("snake: stopped by SIGINT")
    finally:
        kill_all(p, [])


_CHILD_MASKS = """
import signal, subprocess
masks = []
real_init = subprocess.Popen.__init__
def spy(self, *args, **kwargs):
    masks.append(signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, []))
    real_init(self, *args, **kwargs)
subprocess.Popen.__init__ = spy
import snake_mj.mujoco_engine.model
print(masks, signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, []))
"""


def test_the_child_python_of_mujocos_import_cannot_be_killed_by_ctrl_c():
    """Importing mujoco starts a child Python (glfw's import reads its library's version in one). A Ctrl-C to the
    process group while that child started killed it with a 'Fatal Python error' traceback on the user's terminal
    (CI, the start-up test above at 1.2 s). The project imports mujoco with SIGINT blocked, which the child
    inherits: every child started during the import has SIGINT blocked, and the parent has it unblocked after."""
    env = {k: v for k, v in ENV.items() if k != "MUJOCO_GL"}  # unset: mujoco's default GL context, glfw
    out = subprocess.run([sys.executable, "-c", _CHILD_MASKS], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    masks, parent_blocked = out.stdout.strip().rsplit(" ", 1)
    masks = eval(masks)  # a printed list of booleans
    assert masks, "mujoco's import started no child process: this test no longer checks anything"
    assert all(masks), masks
    assert parent_blocked == "False"


_FORKSERVER_OFF_MAIN = """
import multiprocessing, signal, threading
from snake_mj.studies import executor

def masks(q):
    status = dict(line.split(":", 1) for line in open("/proc/self/status").read().splitlines() if ":" in line)
    bit = 1 << (signal.SIGINT - 1)
    q.put((bool(int(status["SigBlk"], 16) & bit), bool(int(status["SigIgn"], 16) & bit)))

def start(after):
    executor._start_forkserver()
    after.append(signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, []))  # the starting thread's own mask

if __name__ == "__main__":
    after = []
    t = threading.Thread(target=start, args=(after,))
    t.start(); t.join()
    ctx = multiprocessing.get_context("forkserver")
    q = ctx.Queue()
    p = ctx.Process(target=masks, args=(q,))
    p.start(); print(*q.get()); p.join()
    print(after[0])
"""


def test_a_fork_server_started_off_the_main_thread_keeps_ctrl_c_from_its_workers(tmp_path):
    """A cluster started from a thread other than the main one (an in-process caller's) cannot set SIGINT ignored
    for its fork server (only the main thread may), and its workers then took a terminal's Ctrl-C (issue 19): SIGINT
    is blocked in the starting thread instead, which the fork server and every worker forked from it inherit.
    The starting thread has it unblocked again afterwards."""
    script = tmp_path / "fs.py"
    script.write_text(_FORKSERVER_OFF_MAIN)
    out = subprocess.run([sys.executable, str(script)], env=ENV, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    worker, caller = out.stdout.strip().splitlines()
    blocked, ignored = worker.split()
    assert "True" in (blocked, ignored), worker
    assert caller == "False"


def test_worker_processes_keep_a_terminals_ctrl_c_from_them(tmp_path):
    """A terminal's Ctrl-C reaches the whole process group; the workers do not take it (they are forked from a fork
    server started with SIGINT blocked, a mask they inherit) and leave the stop to the parent, which kills them."""
    p, workers, _ = running_sweep(tmp_path)
    try:
        for pid in workers:
            status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                          if ":" in line)
            bit = 1 << (signal.SIGINT - 1)
            assert (int(status["SigBlk"], 16) | int(status["SigIgn"], 16)) & bit, f"worker {pid} takes SIGINT"
    finally:
        kill_all(p, workers)


def test_sigkill_of_the_main_process_leaves_no_worker(tmp_path):
    """SIGKILL of the main process: every worker exits within 10 s (they notice their parent is gone), so a
    wrapper reading the pipe sees EOF instead of hanging."""
    p, workers, _ = running_sweep(tmp_path)
    try:
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=10)  # EOF on stdout/stderr: no worker holds them open
        assert wait_for(lambda: not any(alive(w) for w in workers), 10)
    finally:
        kill_all(p, workers)


def test_two_writers_on_one_out_lose_nothing(tmp_path):
    """Two sweeps with different grids on one --out, started together while a third party holds the lock:
    both say they wait, both exit 0, and the file holds the union of both grids with no duplicate."""
    out = tmp_path / "k.csv"
    lock = FileLock(out, quiet=True)
    lock.acquire()
    grid_a = ["--omega-min", "5", "--omega-max", "6", "--omega-step", "0.1"]
    grid_b = ["--omega-min", "5.05", "--omega-max", "5.95", "--omega-step", "0.1"]
    procs = [start(["sweep", *g, "--out", str(out)], tmp_path) for g in (grid_a, grid_b)]
    try:
        assert wait_for(lambda: lock_waiters(lock.path) == 2, 60), "the writers did not queue on the lock"
        lock.release()
        errs = [q.communicate(timeout=120)[1] for q in procs]
        assert [q.returncode for q in procs] == [0, 0], errs
        assert all("waiting for it to finish" in e for e in errs)
        rows = load_csv_rows(out, COLUMNS, "omega")
        assert rows.rejected == [] and rows.duplicates == 0
        assert sorted(rows.rows) == sorted(round(5 + 0.05 * k, 9) for k in range(21))
        assert "the file holds 21 points" in errs[0] + errs[1]
    finally:
        lock.release()
        for q in procs:
            kill_all(q, [])


def test_interrupted_render_leaves_no_broken_mp4(tmp_path):
    """A render stopped mid-way (SIGINT) exits 130 and leaves neither an unplayable MP4 at --out nor a temp file."""
    from snake_mj.render.gl import RenderBackendError, choose_gl_backend

    try:
        backend = choose_gl_backend()
    except RenderBackendError as exc:
        pytest.skip(f"no offscreen OpenGL: {exc}")
    out = tmp_path / "v.mp4"
    p = subprocess.Popen([sys.executable, "-m", "snake_mj.cli.main", "render", "--engine", "analytic", "--omega", "1",
                          "--periods", "3", "--out", str(out)], cwd=tmp_path, env=dict(ENV, MUJOCO_GL=backend),
                         text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        assert wait_for(lambda: any(f.stat().st_size for f in tmp_path.glob("v.mp4.*.tmp")), 60), "no frames written"
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=10)
        assert p.returncode == 130 and "Traceback" not in err, err
        assert list(tmp_path.iterdir()) == []
    finally:
        kill_all(p, [])


def _handle_sigint_where_python_ignores_exceptions() -> list:
    """Run this process's SIGINT handler inside a weakref callback, where Python prints an exception and goes on (as
    it does in a ctypes callback: numba's LLVM calls back into Python while it loads a kernel). The swallowed
    exceptions, as sys.unraisablehook saw them."""
    import weakref

    seen, hook = [], sys.unraisablehook
    sys.unraisablehook = lambda u: seen.append(u.exc_type)

    class Thing:
        pass

    try:
        thing = Thing()
        ref = weakref.ref(thing, lambda r: signal.getsignal(signal.SIGINT)(signal.SIGINT, None))  # noqa: F841
        del thing  # the callback runs now, and the handler's exception goes to the hook
    finally:
        sys.unraisablehook = hook
    return seen


def test_a_ctrl_c_whose_exception_python_swallowed_still_stops_the_job():
    """A signal handler's exception raised where Python ignores it (a weakref or ctypes callback) still stops the job
    (executor.check_interrupted): a pool's next result raises Interrupted, so do its start and the end of the
    command's block. Before, the job ran on to exit 0 and a second Ctrl-C was ignored as "already stopping"
    (measured: 1 of 40 Ctrl-Cs in `snake map`'s first seconds on a busy machine). Not physics: stopping."""
    from snake_mj.studies.executor import Interrupted, PointPool, stop_on_signals

    with pytest.raises(Interrupted) as stop:
        with stop_on_signals():
            seen = _handle_sigint_where_python_ignores_exceptions()
            finished = True  # nothing was raised here: the exception went to the hook
    assert finished and seen == [Interrupted] and stop.value.exit_code == 130

    got = []
    with pytest.raises(Interrupted):
        with stop_on_signals(), PointPool(lambda p: {"p": p}, 1) as pool:
            for p, _res, _err in pool.results([1.0, 2.0, 3.0]):
                got.append(p)
                _handle_sigint_where_python_ignores_exceptions()
    assert got == [1.0]  # the pool stopped at its next result

    with stop_on_signals():  # a new job starts clean
        assert [r[1] for r in PointPool(lambda p: {"p": p}, 1).__enter__().results([4.0])] == [{"p": 4.0}]
