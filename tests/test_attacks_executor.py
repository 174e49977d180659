"""Issue 30's attacks on where points run and how a job starts and stops (snake_mj.studies.executor, the CLI's
start-up and signals, the numba cache, environment values): nothing of an embedded cluster listens beyond loopback,
nothing waits on a silent peer without saying so and giving up, a corrupted kernel cache is recompiled, bad
environment values are refused in one line, and a closed terminal stops a job as SIGTERM does.

Every network peer here is on 127.0.0.1, started by the test; every wait is bounded."""

from __future__ import annotations

import http.server
import io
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
