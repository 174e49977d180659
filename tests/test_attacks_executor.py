"""Issue 30's attacks on where points run and how a job starts and stops (snake_mj.studies.executor, the CLI's
start-up and signals, the numba cache, environment values): nothing of an embedded cluster listens beyond loopback,
nothing waits on a silent peer without saying so and giving up, a corrupted kernel cache is recompiled, bad
environment values are refused in one line, and a closed terminal stops a job as SIGTERM does.

Every network peer here is on 127.0.0.1, started by the test; every wait is bounded."""

from __future__ import annotations

import http.server
import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import redirect_stderr
from pathlib import Path

import pytest
from polling import wait_for

from snake_mj.studies import executor

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def snake(args: list[str], env: dict | None = None, timeout: float = 120, cwd: Path | None = None):
    return subprocess.run([sys.executable, "-m", "snake_mj.cli", *args], env=env or ENV, cwd=cwd or ROOT,
                          capture_output=True, text=True, timeout=timeout)


# -- 7 + 17: listeners ------------------------------------------------------------------------------------------------


def listening() -> list[tuple[int, str, int]]:
    """(pid, address, port) of every LISTEN socket of this process and its children, read from the kernel."""
    import psutil

    me = psutil.Process()
    out = []
    for proc in [me, *me.children(recursive=True)]:
        try:
            out += [(proc.pid, c.laddr.ip, c.laddr.port) for c in proc.net_connections("inet")
                    if c.status == psutil.CONN_LISTEN]
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.mark.parametrize("threads", [True, False], ids=["threads", "processes"])
def test_the_embedded_cluster_listens_on_loopback_only(threads):
    """Issue 30 items 7 and 17: every listening socket of the embedded cluster (scheduler, worker, nannies, their HTTP
    servers), in threads and in processes mode, is bound to 127.0.0.1 (threaded, the worker's HTTP server listened
    on 0.0.0.0 and ::), and the dashboard link printed is a socket that listens (it named the external address)."""
    pytest.importorskip("psutil")
    before = {(a, p) for _, a, p in listening()}
    err = io.StringIO()
    try:
        with redirect_stderr(err):
            executor._Cluster.client(2, False, threads=threads)
        socks = [s for s in listening() if (s[1], s[2]) not in before]
        assert socks, "the cluster listens nowhere?"
        assert {a for _, a, _ in socks} <= {"127.0.0.1", "::1"}, socks
        link = err.getvalue().split("dashboard ")[-1].strip()
        assert link.startswith("http://127.0.0.1:"), link
        assert int(link.split(":")[2].split("/")[0]) in {p for _, _, p in socks}
    finally:
        executor._Cluster.stop()


# -- 9 + 11: a --scheduler that is not dask ---------------------------------------------------------------------------


class SilentServer:
    """A loopback port that accepts connections and never answers (a thread; closed on exit)."""

    def __enter__(self) -> int:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.held: list[socket.socket] = []
        self.thread = threading.Thread(target=self._accept, daemon=True)
        self.thread.start()
        return self.sock.getsockname()[1]

    def _accept(self) -> None:
        try:
            while True:
                self.held.append(self.sock.accept()[0])
        except OSError:  # closed
            pass

    def __exit__(self, *exc) -> None:
        self.sock.close()
        for c in self.held:
            c.close()


class HttpServer:
    """An http.server on a loopback port (a thread; closed on exit)."""

    def __enter__(self) -> int:
        class Quiet(http.server.SimpleHTTPRequestHandler):
            def log_message(self, *args):
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
        threading.Thread(target=self.server.serve_forever, daemon=True).start()
        return self.server.server_address[1]

    def __exit__(self, *exc) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.mark.parametrize("server, scheme", [(SilentServer, "tcp"), (HttpServer, "tcp"), (HttpServer, "ws")],
                         ids=["silent", "http", "ws-at-http"])
def test_a_scheduler_address_that_is_not_dask_is_refused_in_bounded_time(server, scheme, tmp_path):
    """Issue 30 items 9 and 11: `--scheduler` at a loopback port that accepts and never answers, or at an HTTP
    server (tcp:// and ws://), ends within CONNECT_TIMEOUT_S and a margin with exit 4 and one stderr line naming
    the address (it waited forever inside Client(), or printed a tornado traceback)."""
    with server() as port:
        address = f"{scheme}://127.0.0.1:{port}"
        t = time.monotonic()
        r = snake(["sweep", "--omega-min", "4", "--omega-max", "4.2", "--scheduler", address,
                   "--out", str(tmp_path / "x.csv")], timeout=executor.CONNECT_TIMEOUT_S + 60)
        took = time.monotonic() - t
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 4 and len(lines) == 1 and address in lines[0], r.stderr[-2000:]
    assert "Traceback" not in r.stderr and took < executor.CONNECT_TIMEOUT_S + 30
    assert not (tmp_path / "x.csv.lock").exists()


# -- 10: every worker of a remote cluster dies mid-sweep ---------------------------------------------------------------


@pytest.mark.slow
def test_a_sweep_whose_remote_workers_all_die_says_so_and_gives_up(tmp_path, monkeypatch):
    """Issue 30 item 10: a `dask scheduler` and one `dask worker` on 127.0.0.1 started here; `snake sweep
    --scheduler` runs on them and the worker (nanny and process) is SIGKILLed once points are saved. The job says
    on stderr what it waits for (HEARTBEAT_S, shortened here) and gives up after NO_WORKER_S (shortened) with exit 4
    naming the scheduler, the points finished before the kill in the file and no lock left (it waited forever)."""
    from real_cluster import real_cluster, stop

    from snake_mj.cli.main import main
    from snake_mj.studies.store import load_csv_rows
    from snake_mj.studies.sweep import COLUMNS

    monkeypatch.setattr(executor, "HEARTBEAT_S", 1.0)
    monkeypatch.setattr(executor, "NO_WORKER_S", 4.0)
    monkeypatch.setattr(executor, "WORKER_CHECK_S", 0.5)
    procs, address = real_cluster(tmp_path, 1)
    out = tmp_path / "s.csv"

    def kill_when_saved() -> None:
        end = time.monotonic() + 300  # the worker loads the kernels first: on a loaded machine, minutes
        while time.monotonic() < end and not (out.exists() and len(out.read_text().splitlines()) > 3):
            time.sleep(0.05)
        stop(procs[1])

    killer = threading.Thread(target=kill_when_saved, daemon=True)
    killer.start()
    err = io.StringIO()
    try:
        t = time.monotonic()
        with redirect_stderr(err):  # 801 transient points: far more than finish before the kill
            code = main(["sweep", "--omega-min", "2", "--omega-max", "10", "--omega-step", "0.01", "--method",
                         "transient", "--scheduler", address, "--out", str(out)])
        took = time.monotonic() - t
    finally:
        killer.join(timeout=310)
        for p in procs:
            stop(p)
    text = err.getvalue()
    assert code == 4 and "has had no worker for 4 s" in text and address in text, text[-2000:]
    assert "snake: waiting for" in text and took < 400
    rows = load_csv_rows(out, COLUMNS, "omega").rows
    assert 3 <= len(rows) < 801 and not (tmp_path / "s.csv.lock").exists()



@pytest.mark.slow
def test_a_remote_worker_that_stops_answering_before_the_first_point_is_a_bounded_wait(tmp_path, monkeypatch):
    """Issue 30 item 10, the workers' warm-up: a `dask worker` on 127.0.0.1 stopped (SIGSTOP: alive to the
    scheduler, answering nothing) before `snake sweep --scheduler` starts. The job's warm-up of the workers (they
    load the engine before the first point) says what it waits for and gives up after WARM_TIMEOUT_S (shortened
    here) with exit 4 and one line, no lock left (client.run waited for ever)."""
    from dask.distributed import Client
    from real_cluster import real_cluster, stop

    from snake_mj.cli.main import main

    monkeypatch.setattr(executor, "HEARTBEAT_S", 1.0)
    monkeypatch.setattr(executor, "WARM_TIMEOUT_S", 4.0)
    monkeypatch.setattr(executor, "WORKER_CHECK_S", 0.5)
    procs, address = real_cluster(tmp_path, 1)
    out = tmp_path / "s.csv"
    err = io.StringIO()
    try:
        with Client(address, timeout="30s", set_as_default=False) as client:
            client.wait_for_workers(1, timeout=180)
        os.killpg(procs[1].pid, signal.SIGSTOP)  # the nanny and its worker process
        t = time.monotonic()
        with redirect_stderr(err):
            code = main(["sweep", "--omega-min", "2", "--omega-max", "3", "--omega-step", "0.5", "--scheduler",
                         address, "--out", str(out)])
        took = time.monotonic() - t
    finally:
        try:
            os.killpg(procs[1].pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
        for p in procs:
            stop(p)
    text = err.getvalue()
    assert code == 4 and "did not load the engine within 4 s" in text, text[-2000:]
    assert "waiting for the dask workers to load the engine" in text and took < 60
    assert not (tmp_path / "s.csv.lock").exists()

# -- 16 and SIGHUP / SIGQUIT / SIGUSR1: signals ------------------------------------------------------------------------


def snake_program(tmp_path: Path) -> Path:
    """A `snake` program (as pip installs it: a script named snake calling main), running this checkout."""
    exe = tmp_path / "bin" / "snake"
    exe.parent.mkdir(exist_ok=True)
    exe.write_text(f"#!{sys.executable}\nimport sys\nfrom snake_mj.cli.main import main\n"
                   "if __name__ == '__main__':\n    sys.exit(main())\n")
    exe.chmod(0o755)
    return exe


def started(tmp_path: Path, args: list[str], env: dict) -> tuple[subprocess.Popen, Path]:
    """The `snake` program in a session of its own (its own process group), stderr to a file: (process, file)."""
    err = tmp_path / "stderr.txt"
    p = subprocess.Popen([str(snake_program(tmp_path)), *args], cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                         stderr=err.open("w"), start_new_session=True)
    return p, err


def ended(p: subprocess.Popen, timeout: float = 30) -> int:
    try:
        return p.wait(timeout=timeout)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@pytest.mark.parametrize("delay", [0.0, 0.4, 1.0])
def test_sigterm_to_the_process_group_prints_one_line(tmp_path, delay):
    """Issue 30 item 16: SIGTERM to the whole process group of a `snake sweep` on two worker processes (what
    `timeout`, systemd and `kill -- -PGID` send), as the workers start and load: exit 143 and one line, the job's
    "stopped by SIGTERM" (each worker also printed "stopped by SIGTERM (before it started)")."""
    env = dict(ENV, SNAKE_DASK_WORKERS="processes")
    p, err = started(tmp_path, ["sweep", "--omega-min", "2", "--omega-max", "10", "--method", "transient",
                                "--jobs", "2", "--out", "s.csv"], env)
    try:
        assert wait_for(lambda: "dashboard" in err.read_text(), 90), err.read_text()
        time.sleep(delay)
        os.killpg(p.pid, signal.SIGTERM)
    finally:
        code = ended(p)
    lines = [line for line in err.read_text().splitlines() if "dashboard" not in line]
    assert code == 143 and len(lines) == 1 and lines[0].startswith("snake: stopped by SIGTERM;"), lines


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR1])
def test_a_closed_terminal_and_other_signals_stop_a_job_as_sigterm_does(tmp_path, sig):
    """Issue 30: SIGHUP (the terminal closed), SIGQUIT and SIGUSR1 to a running `snake sweep` stop it as SIGTERM
    does: exit 128 + the signal's number, one "stopped by" line, the finished points in the file (a valid one) and
    no lock left (they killed the job silently, losing the points since the last write and leaving the lock)."""
    from snake_mj.studies.store import load_csv_rows
    from snake_mj.studies.sweep import COLUMNS

    p, err = started(tmp_path, ["sweep", "--omega-min", "2", "--omega-max", "10", "--omega-step", "0.002",
                                "--out", "s.csv"], ENV)
    out = tmp_path / "s.csv"
    try:
        assert wait_for(lambda: out.exists() and len(out.read_text().splitlines()) > 2, 120), err.read_text()
        p.send_signal(sig)
    finally:
        code = ended(p)
    text = err.read_text()
    name = signal.Signals(sig).name
    assert code == 128 + sig and text.count("snake: stopped by") == 1 and f"stopped by {name};" in text, text
    assert "Traceback" not in text and not (tmp_path / "s.csv.lock").exists()
    loaded = load_csv_rows(out, COLUMNS, "omega")
    assert loaded.rejected == [] and len(loaded.rows) >= 2


def test_the_early_handlers_cover_the_same_signals_as_the_jobs():
    """The signals the `snake` program handles from its first import (snake_mj.cli) are those a job handles
    (executor.STOP_SIGNALS): a closed terminal during the imports stops it in one line too."""
    import snake_mj.cli

    assert snake_mj.cli.STOP_SIGNALS == executor.STOP_SIGNALS
    r = subprocess.run([sys.executable, "-m", "snake_mj.cli", "--help"], env=ENV, capture_output=True, timeout=60)
    assert r.returncode == 0


def result(r: subprocess.CompletedProcess) -> dict:
    """The JSON a command printed, less its wall time; the command must have exited 0."""
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    out.pop("wall_s")
    return out


# -- 12: a corrupted numba cache ---------------------------------------------------------------------------------------

TINY = """from analytic.jit import njit


@njit
def plus_one(x):
    return x + 1.0


print(plus_one(1.0))
"""


@pytest.mark.parametrize("damage", ["garbage index", "truncated code"])
def test_a_corrupted_kernel_cache_entry_is_recompiled_with_a_note(tmp_path, damage):
    """Issue 30 item 12: a function compiled through analytic.jit.njit whose cache entry (NUMBA_CACHE_DIR, a temp
    directory here) is garbage (.nbi) or truncated (.nbc) still runs, with one note naming the function, and
    leaves a good entry behind: the next run says nothing (each run failed with UnpicklingError, for ever)."""
    (tmp_path / "tiny_mod.py").write_text(TINY)
    env = dict(ENV, NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def run():
        return subprocess.run([sys.executable, "tiny_mod.py"], cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=120)

    assert run().stdout.strip() == "2.0"
    index, = (tmp_path / "cache").rglob("*.nbi")
    code, = (tmp_path / "cache").rglob("*.nbc")
    if damage == "garbage index":
        index.write_bytes(b"garbage\n")
    else:
        code.write_bytes(code.read_bytes()[:100])
    r = run()
    notes = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 0 and r.stdout.strip() == "2.0", r.stderr[-2000:]
    assert len(notes) == 1 and "analytic.jit: note:" in notes[0] and "plus_one" in notes[0], notes
    again = run()
    assert again.stdout.strip() == "2.0" and again.stderr.strip() == ""


@pytest.mark.slow
def test_snake_runs_on_a_corrupted_copy_of_its_kernel_cache(tmp_path):
    """Issue 30 item 12, end to end: `snake periodic` on a copy of this checkout's compiled-kernel cache whose
    driver's machine code (fast_kernel.simulate_kernel's .nbc) is truncated still exits 0 with the same result and
    one note; the next run loads the repaired cache and says nothing."""
    import shutil

    from analytic.jit import numba

    src = Path(numba.config.CACHE_DIR)
    if not any(src.rglob("*.nbi")):
        pytest.skip("no compiled-kernel cache here to copy (python3 -m analytic.warm)")
    clean = snake(["periodic", "--omega", "4", "--json"])
    cache = tmp_path / "cache"
    shutil.copytree(src, cache)
    code, = cache.rglob("fast_kernel.simulate_kernel-*.nbc")
    code.write_bytes(code.read_bytes()[:1000])

    env = dict(ENV, NUMBA_CACHE_DIR=str(cache))
    r = snake(["periodic", "--omega", "4", "--json"], env=env, timeout=900)
    assert result(r) == result(clean)
    assert r.stderr.count("analytic.jit: note:") == 1 and "simulate_kernel" in r.stderr and "Traceback" not in r.stderr
    again = snake(["periodic", "--omega", "4", "--json"], env=env, timeout=900)
    assert result(again) == result(clean) and "note" not in again.stderr


# -- 13 + 19: environment values ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("value", ["0", "-1", "two"])
def test_a_bad_numba_num_threads_is_refused_in_one_line(value):
    """Issue 30 item 13: NUMBA_NUM_THREADS that is no whole number >= 1 makes `snake --help` (and every command)
    exit 2 with one line naming the variable (0 crashed numba's import with a traceback)."""
    r = snake(["--help"], env=dict(ENV, NUMBA_NUM_THREADS=value), timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "NUMBA_NUM_THREADS" in r.stderr, r.stderr[-2000:]


def test_a_bad_mujoco_gl_breaks_no_command_that_does_not_render_and_is_refused_by_one_that_does(tmp_path):
    """Issue 30 item 19: MUJOCO_GL=garbage leaves `snake periodic --engine mujoco` (no frames drawn) working, as
    without it (exit 4 "simulation failed" from mujoco's import), and `snake render` refuses it at once: exit 2, one
    line naming MUJOCO_GL, no video written."""
    bad = dict(ENV, MUJOCO_GL="garbage")
    args = ["periodic", "--engine", "mujoco", "--omega", "4", "--json"]
    assert result(snake(args, env=bad, timeout=300)) == result(snake(args, timeout=300))
    video = tmp_path / "v.mp4"
    t = time.monotonic()
    r = snake(["render", "--omega", "4", "--out", str(video)], env=bad, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "MUJOCO_GL='garbage'" in r.stderr, r.stderr
    assert not video.exists() and time.monotonic() - t < 60


def test_the_documented_waits_are_the_codes():
    """docs/design.md's operator guarantees name the executor's own bounds (a changed constant fails here)."""
    text = " ".join((ROOT / "docs" / "design.md").read_text().split())
    for name in ("CONNECT_TIMEOUT_S", "WORKER_WAIT_S", "HEARTBEAT_S", "NO_WORKER_S", "WARM_TIMEOUT_S"):
        assert f"{getattr(executor, name):g} s (`{name}`" in text, name
    assert f"within {executor.PROBE_TIMEOUT_S:g} s" in text
