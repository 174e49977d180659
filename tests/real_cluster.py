"""A real dask cluster for tests: a `dask scheduler` and single-threaded `dask worker` processes on 127.0.0.1,
started as separate programs (as a user starts them), and the count of point tasks the scheduler finished."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ENV = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))


def start(cmd: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(cmd, env=ENV, stdout=log.open("w"), stderr=subprocess.STDOUT, start_new_session=True)


def stop(p: subprocess.Popen) -> None:
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    p.wait(timeout=10)


def real_cluster(tmp_path: Path, n_workers: int) -> tuple[list, str]:
    """A `dask scheduler` on 127.0.0.1 and ``n_workers`` single-threaded `dask worker`s, started here:
    (processes, scheduler first, then the workers w0, w1, ...; the scheduler's address)."""
    sched_file = tmp_path / "scheduler.json"
    procs = [start([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                     "--no-dashboard", "--scheduler-file", str(sched_file)], tmp_path / "scheduler.log")]
    try:
        for _ in range(300):
            if sched_file.exists() and sched_file.stat().st_size:
                break
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        for k in range(n_workers):
            procs.append(start([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                                 "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{k}"],
                                tmp_path / f"w{k}.log"))
    except BaseException:  # nothing left running if the cluster does not come up
        for p in procs:
            stop(p)
        raise
    return procs, address


def finished_tasks(address: str) -> int:
    """How many point tasks (executor.run_batch / run_runs) the scheduler at ``address`` has seen finish."""
    from dask.distributed import Client

    def count(dask_scheduler) -> int:
        return sum(dask_scheduler.task_prefixes[k].state_counts["memory"] for k in ("run_batch", "run_runs")
                   if k in dask_scheduler.task_prefixes)

    with Client(address, timeout="10s", set_as_default=False) as client:
        return client.run_on_scheduler(count)
