"""Where sweep points run: in this process or in a pool of worker processes that stops when told.

:class:`PointPool` is the only place that knows about the pool (today ``concurrent.futures``; a
dask executor can replace it behind the same ``results`` iterator). Guarantees:
  - SIGINT / SIGTERM raise :class:`Interrupted` in the main process (see :func:`stop_on_signals`);
    leaving the pool on an exception cancels pending points and kills the workers at once, so the
    caller keeps every point that finished and returns within a fraction of a second;
  - workers die with their parent, even a SIGKILLed one: PR_SET_PDEATHSIG on Linux, and a
    parent-pid watchdog thread where that is missing;
  - workers ignore SIGINT (a terminal's Ctrl-C reaches the whole process group): the parent decides.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager

_PR_SET_PDEATHSIG = 1
_WATCHDOG_S = 0.5


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived; a BaseException so that no ``except Exception`` swallows it."""

    def __init__(self, signum: int, kept: str = "") -> None:
        super().__init__(signum)
        self.signum, self.kept = signum, kept

    @property
    def exit_code(self) -> int:
        return 128 + self.signum  # the shell's convention: 130 for SIGINT, 143 for SIGTERM


_stopping = False


def _raise_interrupted(signum: int, frame) -> None:
    global _stopping
    if _stopping:  # already stopping: a second Ctrl-C must not cut the final write short
        return
    _stopping = True
    raise Interrupted(signum)


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` inside the block (main thread only; a no-op elsewhere).

    Only the first signal raises; later ones are ignored while the job saves its finished work and exits.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global _stopping
    _stopping = False
    old = {s: signal.signal(s, _raise_interrupted) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _stopping = False


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def cap_jobs(jobs: int, tasks: int, quiet: bool = False) -> int:
    """``jobs`` limited to the cores this process may use and to the number of tasks (with a note)."""
    if jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    cores = available_cores()
    if jobs > cores and not quiet:
        print(f"snake: --jobs {jobs} capped at {cores}, the number of cores available", file=sys.stderr)
    return max(1, min(jobs, cores, tasks))


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(_WATCHDOG_S)
        if os.getppid() != parent:
            os._exit(1)


def _worker_init(parent: int) -> None:
    """Runs first in each worker: die with the parent, leave SIGINT to the parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):  # not Linux: the watchdog alone
        pass
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def safe_call(fn: Callable[[float], dict], p: float) -> tuple[float, dict | None, str]:
    """(p, fn(p), "") or (p, None, reason): a failed point is recorded with its reason, never dropped."""
    try:
        return p, fn(p), ""
    except Exception as exc:
        return p, None, f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]


class PointPool:
    """``fn`` over points, results in completion order; ``jobs`` = 1 runs them here, one by one.

    Use as a context manager: leaving it normally waits for the workers, leaving it on an exception
    (:class:`Interrupted` included) cancels what has not run and kills the workers.
    """

    def __init__(self, fn: Callable[[float], dict], jobs: int = 1) -> None:
        self.fn, self.jobs = fn, jobs
        self._ex: ProcessPoolExecutor | None = None
        self._futs: list[Future] = []

    def __enter__(self) -> PointPool:
        if self.jobs > 1:
            self._ex = ProcessPoolExecutor(max_workers=self.jobs, initializer=_worker_init, initargs=(os.getpid(),))
        return self

    def results(self, points: Iterable[float]) -> Iterator[tuple[float, dict | None, str]]:
        if self._ex is None:
            for p in points:
                yield safe_call(self.fn, p)
            return
        self._futs = [self._ex.submit(safe_call, self.fn, p) for p in points]
        try:
            for fu in as_completed(self._futs):
                yield fu.result()
        except BrokenProcessPool as exc:
            raise RuntimeError(f"a sweep worker process died ({exc}); finished points are kept, rerun to resume") \
                from None

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._ex is None:
            return
        if exc_type is None:
            self._ex.shutdown(wait=True)
        else:
            self.kill()

    def kill(self) -> None:
        """Cancel pending points and kill the workers now (their unfinished points are lost, nothing else)."""
        ex, self._ex = self._ex, None
        if ex is None:
            return
        for fu in self._futs:
            fu.cancel()
        procs = list((getattr(ex, "_processes", None) or {}).values())
        for p in procs:
            p.kill()
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.join(timeout=1.0)
