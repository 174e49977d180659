"""Where study points run: in this process, or as tasks on dask.distributed.

:class:`PointPool` is the one place that knows where points run. With one job they run here, one by
one. Otherwise they run on a dask cluster: an embedded ``LocalCluster``, or an existing scheduler given by
address (``snake map --scheduler tcp://host:8786``; workers started there with ``dask worker``). The embedded
cluster (reused by every study of this process) is one worker with a thread per job where the point function
says its points run in compiled code that releases the GIL (``fn.releases_gil``: the hybrid model's fixed points
and the time stepper, numba kernels compiled ``nogil``), else one single-threaded worker process per job
(MuJoCo, the reference driver). Threads start in ~0.3 s and load nothing: worker processes each import
numpy, scipy, numba and load the kernels again, which cost more than the points of a typical sweep (issue 21).
``SNAKE_DASK_WORKERS=processes`` (or ``threads``) overrides the choice. Guarantees:
  - points go out in batches sized so that dask's per-task cost stays under 5 % of the compute
    and a task holds about MAX_BATCH_S of it at most (the first task per worker measures a point's
    cost, every result re-estimates it: ``BatchPlanner``), large batches first and small ones last
    so that the workers finish together (``batch_sizes``);
  - a worker that dies mid-task loses nothing finished: the scheduler reruns its tasks elsewhere,
    and the caller records each result as it arrives;
  - SIGINT / SIGTERM raise :class:`Interrupted` in the main process (:func:`stop_on_signals`);
    leaving the pool on an exception cancels what has not run and, for the embedded cluster, stops
    its workers at once (worker threads finish the point they are in: a compiled point cannot be interrupted,
    and the hybrid model's take milliseconds), so the caller keeps every finished point and exits within a
    second or two;
  - worker processes of the embedded cluster die with their parent, even a SIGKILLed one (dask's worker
    processes watch their parent's pipe); a study with one job runs no extra process at all.
"""

from __future__ import annotations

import asyncio
import atexit
import math
import os
import random
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar

from snake_mj.studies.main_guard import threads_for_unguarded_script

#: The signals that stop a job as SIGTERM does: its finished points saved, its lock removed, one line, exit 128 + the
#: signal's number. SIGHUP is a closed terminal or a lost ssh session; SIGQUIT (Ctrl-\) and SIGUSR1 / SIGUSR2 end a
#: Python program at once by default, losing the points since the last write and leaving the lock behind, which no
#: operator sending them wants (docs/design.md, "Signals"). snake_mj.cli names the same ones for its start-up.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR1, signal.SIGUSR2)


class Interrupted(BaseException):
    """A signal of STOP_SIGNALS arrived; a BaseException so that no ``except Exception`` swallows it."""

    def __init__(self, signum: int, kept: str = "") -> None:
        super().__init__(signum)
        self.signum, self.kept = signum, kept

    @property
    def exit_code(self) -> int:
        return 128 + self.signum  # the shell's convention: 130 for SIGINT, 143 for SIGTERM


_stopping = False
#: The signal that raised :class:`Interrupted` in this job (None before one). Python runs a signal handler between
#: any two bytecodes of the main thread, also inside a weakref callback, a __del__ or a ctypes callback (numba's
#: LLVM), where the exception it raises is printed and ignored: the job then ran on to exit 0 and every later Ctrl-C
#: was ignored as "already stopping" (measured: 1 of 40 Ctrl-Cs during `snake map`'s start on a busy machine).
#: :func:`check_interrupted` raises it again at the job's safe points.
_pending: int | None = None


def _raise_interrupted(signum: int, frame) -> None:
    global _stopping, _pending
    if _stopping:  # already stopping: a second Ctrl-C must not cut the final write short
        return
    _stopping, _pending = True, signum
    raise Interrupted(signum)


def check_interrupted() -> None:
    """Raise :class:`Interrupted` where a signal arrived in this job and its handler's exception was swallowed (see
    ``_pending``). Called where a job goes on to its next piece of work: each result of a PointPool, its start, and
    the end of :func:`stop_on_signals`' block. Where the first exception did propagate, the job is unwinding and
    reaches none of these again."""
    if _pending is not None:
        raise Interrupted(_pending)


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """Each of STOP_SIGNALS raises :class:`Interrupted` inside the block (main thread only; a no-op elsewhere).

    Only the first signal raises; later ones are ignored while the job saves its finished work and exits.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global _stopping, _pending
    _stopping, _pending = False, None
    old = {s: signal.signal(s, _raise_interrupted) for s in STOP_SIGNALS}
    try:
        yield
        check_interrupted()  # the job's work finished, but a signal's exception was swallowed on the way: stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _stopping, _pending = False, None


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


def point_error(exc: Exception) -> str:
    """The reason a point failed with ``exc``, as its row records it; or, where a signal caused the failure, the
    stop it is: :class:`Interrupted` (KeyboardInterrupt without :func:`stop_on_signals`) raised from ``exc``.

    Why: a signal's exception raised inside numba's compiled driver comes back as ``SystemError: CPUDispatcher(...)
    returned a result with an exception set``, caused by it; recorded as the point's error, every rerun reused that
    failed row (issue 30). A failure caused by a signal is no result: nothing is recorded for the point, and the
    next run computes it. Where a signal arrived but its exception was swallowed (``_pending``), a failure that
    follows it is counted as the signal's too."""
    from analytic.validation import in_chain

    stop = in_chain(exc, Interrupted)
    pending = _pending if threading.current_thread() is threading.main_thread() else None  # where handlers run
    if stop is not None or pending is not None:
        raise Interrupted(stop.signum if stop is not None else pending) from exc
    if in_chain(exc, KeyboardInterrupt) is not None:
        raise KeyboardInterrupt from exc
    return f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]


def safe_call(fn: Callable[[float], dict], p: float) -> tuple[float, dict | None, str]:
    """(p, fn(p), "") or (p, None, reason): a failed point is recorded with its reason, never dropped; a failure
    caused by a signal is a stop, not a failed point (:func:`point_error`)."""
    try:
        return p, fn(p), ""
    except Exception as exc:
        return p, None, point_error(exc)


#: dask's cost of one task in core-seconds, scheduler, client and worker together (~5 ms on 2 cores, where they share
#: the cores with the workers: 800 empty tasks through two workers): the batch rule's unit.
TASK_OVERHEAD_S = 5e-3
#: Largest share of the compute that task overhead may take.
OVERHEAD_SHARE = 0.05
#: Most compute one task should hold [s] (BatchPlanner keeps a task's mean plus two standard deviations within it):
#: a lost worker or a Ctrl-C costs about this much work per worker, and the progress bar moves about this often.
#: Stopping does not wait for it: the embedded cluster's workers are killed (_Cluster.stop).
MAX_BATCH_S = 1.0


def batch_size(point_cost_s: float, n_points: int) -> int:
    """Fewest points per task so that TASK_OVERHEAD_S is at most OVERHEAD_SHARE of a task's compute."""
    if not (point_cost_s > 0 and math.isfinite(point_cost_s)):
        return 1
    return max(1, min(n_points, math.ceil(TASK_OVERHEAD_S / (OVERHEAD_SHARE * point_cost_s))))


def batch_sizes(point_cost_s: float, n_points: int, workers: int) -> list[int]:
    """Points per task, in submission order (guided self-scheduling): each task takes 1 / (2 workers) of the
    points left, at least :func:`batch_size` and at most MAX_BATCH_S of compute (a smaller remainder joins the
    task before it). Large tasks first keep the per-task cost far below OVERHEAD_SHARE; small ones last let the
    workers finish together. A cost that could not be measured gives one point per task."""
    if not (point_cost_s > 0 and math.isfinite(point_cost_s)):
        return [1] * max(0, n_points)
    lo = batch_size(point_cost_s, n_points)
    hi = max(lo, math.floor(MAX_BATCH_S / point_cost_s))
    sizes, left = [], n_points
    while left > 0:
        b = min(left, max(lo, min(hi, math.ceil(left / (2 * max(1, workers))))))
        if left - b < lo:  # a remainder below the overhead rule's size goes with this task
            b = left
        sizes.append(b)
        left -= b
    return sizes


class BatchPlanner:
    """Sizes the next task from every point measured so far, as results arrive.

    A task takes :func:`batch_sizes`' first size, re-estimated from the points measured so far; and since a
    task's compute is a sum of random point costs (the points are shuffled), the mean plus two standard deviations
    of that sum stays within MAX_BATCH_S; and a task never holds more points than have been measured (slow
    start: a few cheap first points say little of the rest). The overhead rule's size (:func:`batch_size`)
    overrides both caps.

    Why: a sweep's points differ ~15x in cost (a transient point that slips against one that sticks). Planned
    whole from one cheap first point, tasks held 20 points and 2-3 s of compute. In a simulated 81-point sweep
    of such costs, the median over shuffles of the largest task went from 2.1 s to 1.2 s, with ~24 tasks
    instead of ~14 (0.1 s of dask overhead on 8 s of compute).
    """

    def __init__(self, workers: int) -> None:
        self.workers, self.points, self.total, self.total_sq = max(1, workers), 0, 0.0, 0.0

    def record(self, seconds: Iterable[float]) -> None:
        """The compute seconds of each point of a finished task."""
        for t in seconds:
            self.points += 1
            self.total += t
            self.total_sq += t * t

    @property
    def cost(self) -> float:
        """Mean compute per measured point [s] (NaN before the first)."""
        return self.total / self.points if self.points else math.nan

    @property
    def spread(self) -> float:
        """Standard deviation of the measured points' compute [s] (0 before the second)."""
        if self.points < 2:
            return 0.0
        return math.sqrt(max(0.0, self.total_sq / self.points - self.cost ** 2))

    def size(self, n_left: int) -> int:
        if n_left <= 0:
            return 0
        mu, sd = self.cost, self.spread
        lo = batch_size(mu, n_left)
        b = batch_sizes(mu, n_left, self.workers)[0]
        if mu > 0 and math.isfinite(mu):
            # largest b with b mu + 2 sqrt(b) sd <= MAX_BATCH_S (a quadratic in sqrt(b))
            root = (math.sqrt(sd * sd + mu * MAX_BATCH_S) - sd) / mu
            b = min(b, max(lo, math.floor(root * root)), max(lo, self.points))
        return n_left if n_left - b < lo else b


def shuffled(points: list, seed: int = 0) -> list:
    """``points`` in a fixed pseudo-random order (the same for the same points): batches of them cost alike."""
    out = list(points)
    random.Random(seed).shuffle(out)
    return out


#: Set when a job stops: tasks running on worker threads of this process then end before their next point (a
#: thread cannot be killed, and a task holds up to MAX_BATCH_S of points; under load a transient point takes
#: seconds). Worker processes never see it set: they are SIGKILLed instead.
_STOP = threading.Event()


def run_batch(fn: Callable, points: list) -> tuple[list[tuple], list[float]]:
    """A task: ``safe_call`` over a batch of points, with the compute seconds of each (for batch sizing)."""
    out, seconds = [], []
    for p in points:
        if _STOP.is_set():  # the job stopped: what is left is not wanted
            break
        t = time.perf_counter()
        out.append(safe_call(fn, p))
        seconds.append(time.perf_counter() - t)
    return out, seconds


#: Points per run of neighbours for a point function that continues (``fn.continues``, ``fn.continue_from``):
#: each run's first point starts cold, the others from their neighbour's orbit. Longer runs start fewer points
#: cold; shorter ones balance the workers' load better and lose less to a failed audit.
RUN_LENGTH = 16
#: A continued run's audit: its last point's result and the cold start's agree when every metric does to this
#: (relative to max(1, |value|)); one orbit agrees to Newton's accuracy (~1e-9), another differs by far more.
AUDIT_TOL = 1e-6
_AUDITED = ("delta_d_over_l", "delta_theta", "slip_percent")


def runs_of(points: list, length: int = RUN_LENGTH) -> list[tuple]:
    """``points`` sorted (a map's (x, y) pairs: along y for each x), in runs of ``length`` neighbours."""
    ordered = sorted(points)
    return [tuple(ordered[i:i + length]) for i in range(0, len(ordered), length)]


def _same_result(a: dict, b: dict) -> bool:
    for k in _AUDITED:
        va, vb = a.get(k), b.get(k)
        va, vb = (va, vb) if isinstance(va, list) else ([va], [vb])
        if not isinstance(vb, list) or len(va) != len(vb):
            return False
        if any(not (x is None and y is None)  # both null: a wheel a soft engine cannot resolve, alike
               and (not (isinstance(x, (int, float)) and isinstance(y, (int, float)))
                    or abs(x - y) > AUDIT_TOL * max(1.0, abs(x))) for x, y in zip(va, vb)):
            return False
    return True


def continued_calls(fn: Callable, run: tuple) -> list[tuple[tuple, float]]:
    """((p, result or None, error), compute seconds) for each point of ``run``, in order, each started from the
    previous converged point's orbit (``fn.continue_from(p, start) -> (result, next start)``; a failed point, or
    one without a start to give, makes the next one start cold).

    The audit: where the run's last point was continued, the cold start is solved there too; if the two differ
    (another orbit: continuation kept a branch that the paper's initial condition no longer reaches), every
    continued point of the run is solved cold again, so that a sweep's values never depend on how its points
    were run (counted in the result's ``continuation_audit``)."""

    def call(p, start):
        t = time.perf_counter()
        try:
            res, nxt = fn.continue_from(p, start)
            out = (p, res, "")
        except Exception as exc:
            out, nxt = (p, None, point_error(exc)), None
        return out, nxt, time.perf_counter() - t

    done, start, continued = [], None, []
    for p in run:
        if _STOP.is_set():  # the job stopped (see _STOP)
            return done
        warm = start is not None
        out, start, sec = call(p, start)
        if warm and out[1] is not None:
            continued.append(len(done))
        done.append((out, sec))
    if continued and continued[-1] == len(done) - 1:
        (p, last, _), sec = done[-1]
        cold, _, csec = call(p, None)
        done[-1] = ((p, last, ""), sec + csec)
        if cold[1] is None or not _same_result(last, cold[1]):
            for i in continued:
                (q, _, _), s0 = done[i]
                redo, _, s1 = call(q, None) if i != len(done) - 1 else (cold, None, 0.0)
                if redo[1] is not None:
                    redo[1]["continuation_audit"] = "recomputed cold: the continued run ended on another orbit"
                done[i] = (redo, s0 + s1)
    return done


def run_runs(fn: Callable, runs: list[tuple]) -> tuple[list[tuple], list[float]]:
    """A task of a continuing point function: :func:`continued_calls` over each run; the compute seconds per run."""
    out, seconds = [], []
    for run in runs:
        done = continued_calls(fn, run)
        out += [o for o, _ in done]
        seconds.append(sum(s for _, s in done))
    return out, seconds


def _start_forkserver() -> None:
    """Start multiprocessing's fork server (once per process) with SIGINT blocked, a fraction of a second.

    The embedded process cluster forks its workers from it (PROCESS_CLUSTER_CONFIG's multiprocessing-method), and
    a forked worker keeps the server's signal mask: SIGINT blocked, so a terminal's Ctrl-C to the process group is
    the parent's to handle (it kills the workers). The parent itself keeps its own SIGINT while the cluster starts
    (~2 s), where spawned workers needed it ignored the whole time and a Ctrl-C then was lost (issue 19)."""
    from multiprocessing import forkserver, resource_tracker

    # The resource tracker (started here too) warns at its exit of the semaphores a cluster stopped during its
    # start-up leaves (the job then exits at once, on purpose): not the user's business, so not on their terminal.
    old = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = ",".join(filter(None, [old, TRACKER_WARNINGS]))
    try:
        resource_tracker.ensure_running()  # it keeps SIGINT from its own child (blocked for the spawn, ignored there)
        with _sigint_blocked():
            forkserver.ensure_running()
    finally:
        if old is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = old


#: The warning filter the resource tracker starts with (:func:`_start_forkserver`).
TRACKER_WARNINGS = "ignore::UserWarning:multiprocessing.resource_tracker"


@contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread while the fork server starts. A blocked signal stays blocked in a child, across
    exec and fork, so the server and every worker forked from it never see a terminal's Ctrl-C. Blocked, not
    ignored: a disposition is process-wide, and an ignored window lost a Ctrl-C that came meanwhile (taken by
    another thread with SIGINT unblocked, or delivered while still ignored when the resource tracker's start
    unblocked it); blocked, this process gets it when the block ends, and from any thread (only the main thread may
    change a disposition: from another one the workers took the Ctrl-C, issue 19)."""
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)


#: dask settings of the embedded cluster (a cluster given by --scheduler keeps its own): no statistical profiler
#: sampling each running task's stack every 10 ms; one task at a time per single-threaded worker (dask's default
#: 1.1 queues a second one there, and when a point kills its worker the task queued beside it is counted as a
#: suspect too: three such deaths and dask gives up on an innocent point).
EMBEDDED_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False,
                           "distributed.scheduler.worker-saturation": 1.0}
#: The process cluster's workers are forked from multiprocessing's fork server (:func:`_start_forkserver`).
FORKSERVER_KEY = "distributed.worker.multiprocessing-method"
PROCESS_CLUSTER_CONFIG = {**EMBEDDED_CLUSTER_CONFIG, FORKSERVER_KEY: "forkserver"}


#: Environment variable that picks the embedded cluster's workers: "processes", "threads", or unset (by the point
#: function's ``releases_gil``).
WORKERS_ENV = "SNAKE_DASK_WORKERS"


def use_threads(fn: Callable) -> bool:
    """Whether the embedded cluster runs ``fn``'s points on threads of this process (see the module docstring)."""
    choice = os.environ.get(WORKERS_ENV, "").strip().lower()
    if choice not in ("", "processes", "threads"):
        raise ValueError(f"{WORKERS_ENV}={choice!r}: choose processes or threads (or leave it unset)")
    if choice:
        return choice == "threads"
    return bool(getattr(fn, "releases_gil", False))


#: Where every server of the embedded cluster listens (scheduler, workers, nannies, their HTTP servers): this machine
#: only, on a port the system picks. A cluster others may reach is one started with `dask scheduler` (--scheduler).
LOOPBACK = "127.0.0.1:0"


def dashboard_link(cluster) -> str:
    """The dashboard's URL at the address its server is bound to (dask's own link names the scheduler's host, which
    for the threaded cluster's inproc:// address is the machine's external one, where nothing listens)."""
    from distributed.utils import format_dashboard_link

    server = getattr(cluster.scheduler, "http_server", None)
    for sock in getattr(server, "_sockets", {}).values():
        host, port = sock.getsockname()[:2]
        return format_dashboard_link(host, port)
    return cluster.dashboard_link


class _Cluster:
    """The embedded LocalCluster of this process (one per worker count and kind), started on first use."""

    lock = threading.Lock()
    clusters: dict[tuple[int, bool], tuple] = {}

    @classmethod
    def client(cls, workers: int, quiet: bool, threads: bool = False):
        import dask
        from dask.distributed import Client, LocalCluster

        key = (workers, threads)
        with cls.lock:
            if key not in cls.clusters:
                # dask's INFO lines (workers retiring, nannies closing: dask's own exit hook closes the clusters
                # before ours) are not the user's: its loggers stay at ERROR in a process that embeds a cluster.
                import logging

                logging.getLogger("distributed").setLevel(logging.ERROR)
                # Worker processes are forked from a fork server started with SIGINT blocked, and inherit that (a
                # terminal's Ctrl-C is the parent's to handle) and, through their nannies, the cluster config (the
                # scheduler, made here, reads it too). The parent keeps SIGINT throughout: a Ctrl-C while either
                # kind of cluster starts stops the job (issue 19).
                if threads:
                    # The worker's HTTP server (health, metrics) binds the host of the worker's address, which
                    # inproc:// has none of: it listened on every interface (0.0.0.0 and ::) unless told.
                    with dask.config.set(EMBEDDED_CLUSTER_CONFIG):
                        cluster = LocalCluster(n_workers=1, threads_per_worker=workers, processes=False,
                                               dashboard_address=LOOPBACK, worker_dashboard_address=LOOPBACK,
                                               silence_logs=50, memory_limit=0)
                else:
                    _start_forkserver()
                    # for the process's lifetime, not the constructor's: a nanny restarting a dead worker later
                    # reads the method again (spawned, that worker would take SIGINT)
                    dask.config.set({FORKSERVER_KEY: "forkserver"})
                    with dask.config.set(PROCESS_CLUSTER_CONFIG):
                        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                               host="127.0.0.1", dashboard_address=LOOPBACK, silence_logs=50,
                                               memory_limit=0)
                cls.clusters[key] = (cluster, Client(cluster, set_as_default=False))
                if not quiet:
                    kind = "worker threads in this process" if threads else "worker processes on this machine"
                    print(f"snake: {workers} dask {kind}; dashboard {dashboard_link(cluster)}", file=sys.stderr)
            return cls.clusters[key][1]

    @classmethod
    def stop(cls, workers: int | None = None, kill: bool = False, threads: bool | None = None) -> None:
        """Close the embedded cluster(s) now (those of ``workers`` and ``threads`` where given); with ``kill``,
        SIGKILL the worker processes first.

        Why kill: a worker inside a compiled point holds the GIL until the point ends, so it cannot hear dask's
        stop; its nanny then waits ~1.6 s before killing it, our close times out at 2 s, and dask's own atexit
        hook closes the cluster again with a 10 s timeout (a SIGTERMed sweep took >10 s to exit). Their results
        are not wanted: every finished point is already with the caller. Worker threads cannot be killed: they
        finish the point they are in (compiled nogil code: the main thread stops meanwhile).
        """
        # dask logs its own shutdown at INFO once a closed cluster has restored the log levels it silenced (a
        # threaded and a process cluster in one job: 14 lines after the report's last): quiet while closing.
        with cls.lock, _quiet_dask_teardown():
            keys = [k for k in cls.clusters if (workers is None or k[0] == workers)
                    and (threads is None or k[1] == threads)]
            for k in keys:
                cluster, client = cls.clusters.pop(k, (None, None))
                if cluster is None:
                    continue
                if kill and not k[1]:
                    _kill_workers(cluster)
                elif kill:  # worker threads: closing waits for the points they are in (seconds); they end at
                    continue  # their next point (_STOP) and the process exits; dask's exit hook closes the rest
                for closing in (client.close, cluster.close):
                    try:
                        closing(timeout=2)
                    except Exception:  # noqa: BLE001 - best effort: we are stopping
                        pass


def _kill_workers(cluster) -> None:
    """SIGKILL the worker processes of a LocalCluster, their nannies told first not to restart them."""
    for nanny in list(getattr(cluster, "workers", {}).values()):
        pid = getattr(nanny, "pid", None)
        if hasattr(nanny, "close_gracefully"):
            nanny.close_gracefully(reason="snake-stop")  # a status flag: the nanny closes when its worker exits
        if pid:
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def shutdown() -> None:
    """Stop this process's embedded dask cluster(s) now (also done at exit)."""
    _Cluster.stop()


atexit.register(_Cluster.stop)


@contextmanager
def _quiet_dask_teardown() -> Iterator[None]:
    """dask's loggers silenced while we stop the embedded cluster on purpose, then restored: its scheduler logs a
    CRITICAL traceback ("Closed comm ... while trying to write") when a task finishes just as the client goes,
    which is the stop we asked for, not an error the user should read (the job's own 'stopped by' line says what
    happened)."""
    import logging

    loggers = [logging.getLogger(n) for n in list(logging.root.manager.loggerDict)
               if n == "distributed" or n.startswith("distributed.")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


#: Seconds for a TCP connection to a scheduler given by --scheduler (a refused port fails at once, an unreachable
#: host after this), then seconds for dask's own handshake with one that accepted it.
PROBE_TIMEOUT_S = 2.0
CONNECT_TIMEOUT_S = 10.0
#: Seconds a job waits for a scheduler with no workers to get one, saying so, before it stops with a ClusterError.
WORKER_WAIT_S = 30.0
_ADDRESS = re.compile(r"^(?:(?P<scheme>[a-z]+)://)?(?P<host>\[[0-9a-fA-F:.]+\]|[^:/\s\[\]]+):(?P<port>\d{1,5})/?$")


def check_address(address: str) -> tuple[str, str, int]:
    """(scheme, host, port) of a scheduler address (tcp://host:8786, host:8786, tls://..., ws://...), else
    ValueError naming --scheduler. Checked before a Client is made: one made of a bad address hung 20 s in its
    own clean-up and printed a traceback (issue 19). No dask import: this runs before the command does anything."""
    if str(address).startswith("inproc://"):  # a cluster inside this process (tests): nothing to probe
        return "inproc", "", 0
    m = _ADDRESS.match(str(address).strip())
    scheme = (m.group("scheme") or "tcp") if m else ""
    if not m or scheme not in ("tcp", "tls", "ws", "wss") or not 0 < int(m.group("port")) < 65536:
        raise ValueError(f"--scheduler {address!r} is not a scheduler address (like tcp://host:8786)")
    return scheme, m.group("host").strip("[]"), int(m.group("port"))


def probe(address: str) -> None:
    """ValueError naming --scheduler unless ``address`` parses (:func:`check_address`) and accepts a TCP connection
    within PROBE_TIMEOUT_S (the CLI probes before a command writes anything)."""
    import socket

    scheme, host, port = check_address(address)
    if scheme == "inproc":
        return
    try:
        socket.create_connection((host, port), timeout=PROBE_TIMEOUT_S).close()
    except OSError as exc:
        raise ValueError(f"--scheduler {address}: cannot connect ({exc.strerror or exc})") from None


def check_scheduler(address: str) -> None:
    """ClusterError naming ``address`` unless a dask scheduler there answers its identity within CONNECT_TIMEOUT_S.

    Why: a port that accepts but is not dask (an HTTP server, a process that accepts and never answers) left
    ``Client()`` waiting forever, silently: its timeout covers the connection, not the handshake after it; and
    ws:// at an HTTP server came back as a tornado traceback."""

    if address.startswith("inproc://"):
        return
    from distributed.comm import connect as open_comm
    from distributed.security import Security

    async def identity():
        comm = await open_comm(address, timeout=CONNECT_TIMEOUT_S, **Security().get_connection_args("client"))
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    try:
        reply = asyncio.run(asyncio.wait_for(identity(), CONNECT_TIMEOUT_S))
    except (asyncio.TimeoutError, TimeoutError):
        raise ClusterError(f"waited {CONNECT_TIMEOUT_S:g} s for the dask scheduler at {address} to answer: it accepts "
                           f"connections but gives no dask handshake (not a dask scheduler?)") from None
    except Exception as exc:  # noqa: BLE001 - whatever the peer did, it is not a scheduler's answer
        raise ClusterError(f"{address} is not a dask scheduler: {_causes(exc)}") from None
    if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
        raise ClusterError(f"{address} is not a dask scheduler: it answered as {str(reply)[:100]!r}")


def connect(address: str, quiet: bool = False):
    """A dask Client of the scheduler at ``address``; ValueError naming --scheduler when it cannot be reached: a
    refused port at once, a host that does not answer within PROBE_TIMEOUT_S (a refused port cost dask's 10 s of
    retries)."""
    from dask.distributed import Client

    probe(address)
    check_scheduler(address)
    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
    except (OSError, ValueError, TypeError) as exc:  # timed out, or not a dask scheduler
        raise ValueError(f"--scheduler {address}: cannot connect ({exc})") from None
    if not quiet:
        print(f"snake: dask scheduler {address}; dashboard {client.dashboard_link}", file=sys.stderr)
    return client


_SCHEDULER: ContextVar[tuple[str, object] | None] = ContextVar("snake_scheduler", default=None)


def shared_scheduler() -> str | None:
    """The address of the scheduler an enclosing :func:`on_scheduler` block runs every job on, or None."""
    shared = _SCHEDULER.get()
    return None if shared is None else shared[0]


@contextmanager
def on_scheduler(address: str | None, quiet: bool = False) -> Iterator[None]:
    """Every :class:`PointPool` opened in the block without an address of its own runs on the dask scheduler at
    ``address``, through one client (None: no change). How one option reaches every stage of a long job
    (``snake report --scheduler``) without each stage passing it on."""
    if not address:
        yield
        return
    client = connect(address, quiet)
    token = _SCHEDULER.set((address, client))
    try:
        yield
    finally:
        _SCHEDULER.reset(token)
        client.close(timeout=2)


class ClusterError(RuntimeError):
    """The dask cluster could not run a task (not a point's own failure, which is recorded with its reason)."""


#: Seconds without a result after which a job waiting on dask says so on stderr, and again every as many seconds.
HEARTBEAT_S = 30.0
#: Seconds a job waits for results while its scheduler has no worker (or does not answer) before it gives up with
#: a ClusterError (exit 4; every finished point is already with the caller, saved).
NO_WORKER_S = 60.0
#: Seconds between two looks at the scheduler's workers while no result arrives (and the most one look waits).
WORKER_CHECK_S = 5.0
#: Seconds the workers may take to load the engine before the first point (a worker with a cold kernel cache
#: compiles it first: 1-3 minutes on 2 cores); the wait says so every HEARTBEAT_S.
WARM_TIMEOUT_S = 600.0


class _Heartbeat:
    """Watches a job's wait for task results: every HEARTBEAT_S without one it says on stderr what it waits for;
    where the scheduler has had no worker (all died, or it stopped answering) for NO_WORKER_S it raises ClusterError.

    Why: the workers of a remote cluster all dying mid-map left the job waiting forever, silently (dask keeps the
    tasks until a worker joins)."""

    def __init__(self, where: str, client, quiet: bool, address: str | None) -> None:
        self.where, self.client, self.quiet, self.address = where, client, quiet, address
        self.last = self.noted = self.checked = time.monotonic()
        self.alone_since: float | None = None  # since when the scheduler has had no worker

    def arrived(self) -> None:
        self.last = self.noted = time.monotonic()
        self.alone_since = None

    def tick(self, tasks: int) -> None:
        """Called while ``tasks`` tasks are awaited and none has come back since the last call."""
        now = time.monotonic()
        if now - self.checked >= WORKER_CHECK_S and now - self.last >= WORKER_CHECK_S:
            self.checked = now
            if self._workers():
                self.alone_since = None
            elif self.alone_since is None:
                self.alone_since = now
        alone = None if self.alone_since is None else now - self.alone_since
        if alone is not None and alone >= NO_WORKER_S:
            start = f": start some with `dask worker {self.address}`" if self.address else ""
            raise ClusterError(f"{self.where} has had no worker for {NO_WORKER_S:g} s while {tasks} task(s) of "
                               f"points waited for one{start}, then rerun to resume")
        if now - self.noted >= HEARTBEAT_S:
            self.noted = now
            if not self.quiet:
                why = (f"it has no worker, giving up in {NO_WORKER_S - alone:.0f} s unless one joins"
                       if alone is not None else "its workers are computing")
                print(f"snake: waiting for {tasks} task(s) on {self.where}: no result for {now - self.last:.0f} s; "
                      f"{why}", file=sys.stderr)

    def _workers(self) -> int:
        """The scheduler's workers now (0 where it does not answer within WORKER_CHECK_S: no worker to be had)."""
        try:
            return len(self.client.nthreads(callback_timeout=WORKER_CHECK_S))
        except Exception:  # noqa: BLE001 - a scheduler gone or silent has no worker for us
            return 0


def _causes(exc: BaseException) -> str:
    """``exc`` and what caused it, one line: dask wraps a worker's or the scheduler's error in its own."""
    parts, seen = [], set()
    while exc is not None and id(exc) not in seen and len(parts) < 4:
        seen.add(id(exc))
        parts.append(f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:400])
        exc = exc.__cause__
    return "; caused by ".join(parts)


def _killed_reason(exc: BaseException) -> str:
    """A failed point's reason where dask gave up on its task because its workers kept dying."""
    why = str(exc).replace("\n", " ")[:300]
    return (f"KilledWorker: the dask workers running this point kept dying (an engine crash or out of memory, in this "
            f"point or one queued beside it on the same worker): {why}")


def _killed_worker(exc: BaseException) -> bool:
    from distributed.scheduler import KilledWorker

    return isinstance(exc, KilledWorker)


class PointPool:
    """``fn`` over points, results ``(p, result or None, error)`` in completion order.

    jobs = 1 and no scheduler: in this process, one by one. Otherwise tasks on dask: the embedded
    LocalCluster with ``jobs`` workers, or the scheduler at ``scheduler`` (an address). Use as a
    context manager: leaving it on an exception (:class:`Interrupted` included) cancels what has not
    run (and stops the embedded cluster's workers).
    """

    def __init__(self, fn: Callable, jobs: int = 1, scheduler: str | None = None, quiet: bool = False) -> None:
        self.fn, self.jobs, self.scheduler, self.quiet = fn, jobs, scheduler, quiet
        self.client = None
        self._own_client = False
        self._shared = False  # the client of an enclosing on_scheduler block: used, never closed here
        self._threads = False  # the embedded cluster's workers are threads of this process
        self._futs: list = []
        self._call_lock = threading.Lock()  # call() from several threads: one submits at a time
        self._warmed = False
        self._closed = False  # set on leaving: call() then refuses (see call)

    def __enter__(self) -> PointPool:
        _STOP.clear()  # a new job: tasks run again (a stopped one set it)
        shared = _SCHEDULER.get()
        if self.scheduler:
            self.client = connect(self.scheduler, self.quiet)
            self._own_client = True
        elif shared is not None:
            self.scheduler, self.client = shared
            self._shared = True
        elif self.jobs > 1:
            # worker processes would import an unguarded script again and never start (main_guard)
            self._threads = use_threads(self.fn) or threads_for_unguarded_script(
                os.environ.get(WORKERS_ENV, "").strip().lower() == "processes")
            warm = getattr(self.fn, "warm", None)
            if warm is not None:  # compile here once, so that each worker process loads the on-disk cache (~1 s)
                warm()
            check_interrupted()  # a Ctrl-C whose exception was swallowed while the kernels loaded (see _pending)
            self.client = _Cluster.client(self.jobs, self.quiet, self._threads)
        try:
            check_interrupted()  # ... or while the cluster started
        except BaseException:  # __exit__ does not run when __enter__ raises: stop what was started here
            self.__exit__(*sys.exc_info())
            raise
        return self

    def workers(self) -> int:
        """Points that run at once: the threads of every worker. A scheduler with none is given WORKER_WAIT_S to
        get one, said on stderr; then ClusterError (a job on a scheduler with no workers waited forever, silently)."""
        if self.client is None:
            return 1
        info = self.client.scheduler_info(n_workers=-1).get("workers", {})
        if not info:
            if not self.quiet:
                print(f"snake: the dask scheduler {self.scheduler} has 0 workers; waiting up to {WORKER_WAIT_S:g} s "
                      f"for one", file=sys.stderr)
            try:
                self.client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError as exc:
                raise ClusterError(f"the dask scheduler {self.scheduler} has no workers (waited "
                                   f"{WORKER_WAIT_S:g} s): start some with `dask worker {self.scheduler}`") from exc
            info = self.client.scheduler_info(n_workers=-1).get("workers", {})
        return max(1, sum(int(w.get("nthreads", 1)) for w in info.values()))

    def results(self, points: Iterable) -> Iterator[tuple]:
        """``(p, result or None, error)`` for every point, in completion order.

        A point that raises is a failed point (``safe_call``). A task that fails as a whole is not: where dask
        gives up on it because the workers running it kept dying (KilledWorker: a crash in the engine, or out
        of memory), its points are sent again one per task, and a point that still kills its workers comes back
        failed with that reason; any other task failure (e.g. a worker that cannot load the point function)
        raises :class:`ClusterError` naming the cause, after every result that arrived before it was yielded.
        """
        points = list(points)
        continuing = bool(getattr(self.fn, "continues", False)) and len(points) > 1
        if self.client is None:
            if continuing:
                for run in runs_of(points):
                    for o, _ in continued_calls(self.fn, run):
                        yield o
                        check_interrupted()
                return
            for p in points:
                yield safe_call(self.fn, p)
                check_interrupted()  # after the yield: the caller has kept the point before the job stops
            return
        # A task's items: points, or runs of neighbours for a function that continues (each run one item).
        items, task = (runs_of(points), run_runs) if continuing else (points, run_batch)
        from dask.distributed import as_completed

        nw = self.workers()
        self._warm_workers()  # first, so that batch sizing measures compute
        # A sweep point's cost follows its parameter smoothly (e.g. the fixed point of a gait that slips costs 10x
        # one that sticks), so batches of neighbours differ in cost and the first points misjudge it: the last
        # task of a frequency sweep took half the run while the other worker waited. The points go out in a
        # fixed pseudo-random order instead (results come back in completion order either way).
        items = shuffled(items)
        probe, rest = items[:nw], items[nw:]
        held: dict[str, list] = {}  # task key -> its items

        def submit(batches: list[list]) -> list:
            futs = [self.client.submit(task, self.fn, b, pure=False) for b in batches]
            held.update((f.key, b) for f, b in zip(futs, batches))
            self._futs += futs
            return futs

        queue = as_completed(submit([[p] for p in probe]), loop=self.client.loop)
        plan = BatchPlanner(nw)
        for fu in self._arrivals(queue):
            batch = held.pop(fu.key)
            try:
                out, took = fu.result()
            except Exception as exc:  # noqa: BLE001 - the task failed as a whole (a point's own error is caught)
                out = []
                if not _killed_worker(exc):
                    raise ClusterError(f"dask could not run a task of {len(batch)} point(s): {_causes(exc)}") from exc
                if len(batch) > 1:
                    queue.update(submit([[p] for p in batch]))
                else:
                    lost = batch[0] if continuing else (batch[0],)
                    out = [(p, None, _killed_reason(exc)) for p in lost]
            else:
                plan.record(took)
            # Two tasks per worker submitted (one running, one waiting at the scheduler), each sized from every
            # point measured so far; before the first measurement only when nothing else is running.
            while rest and (plan.points or not held) and len(held) < 2 * nw:
                b = plan.size(len(rest))
                queue.update(submit([rest[:b]]))
                rest = rest[b:]
            for o in out:
                yield o
                check_interrupted()

    def _heartbeat(self) -> _Heartbeat:
        where = f"the dask scheduler {self.scheduler}" if self.scheduler else "the embedded dask cluster"
        return _Heartbeat(where, self.client, self.quiet, self.scheduler)

    def _arrivals(self, queue) -> Iterator:
        """The futures of ``queue`` (an as_completed) as they finish, while a :class:`_Heartbeat` watches the wait."""
        beat = self._heartbeat()
        cond = getattr(queue, "thread_condition", None)
        while True:
            while not queue.has_ready():
                if queue.is_empty():
                    return
                beat.tick(queue.count())
                if cond is None:  # pragma: no cover - another dask: poll as its own iterator does
                    time.sleep(0.1)
                    continue
                with cond:
                    cond.wait(timeout=0.1)
            beat.arrived()
            yield next(queue)

    def _warm_workers(self) -> None:
        """Every worker process loads what the points need (``fn.warm``; worker threads share this process, warmed
        in __enter__); ClusterError where they cannot."""
        warm = getattr(self.fn, "warm", None)
        if warm is None or self._threads:
            return
        import concurrent.futures

        # client.run waits without a bound: a worker that stops answering (stopped, or gone without closing its
        # connection) held the job for ever, silently. Its coroutine on the client's loop is waited for in steps.
        fut = asyncio.run_coroutine_threadsafe(self.client._run(warm), self.client.loop.asyncio_loop)
        start = noted = time.monotonic()
        try:
            while not concurrent.futures.wait([fut], timeout=WORKER_CHECK_S).done:
                now = time.monotonic()
                if now - start >= WARM_TIMEOUT_S:
                    raise ClusterError(f"the dask workers did not load the engine within {WARM_TIMEOUT_S:g} s (a "
                                       f"worker stopped or out of reach?); nothing was computed")
                if now - noted >= HEARTBEAT_S and not self.quiet:
                    noted = now
                    print(f"snake: waiting for the dask workers to load the engine: {now - start:.0f} s so far, "
                          f"giving up at {WARM_TIMEOUT_S:g} s", file=sys.stderr)
            try:
                fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. a worker with another version of this package
                raise ClusterError(f"the dask workers could not load the engine: {_causes(exc)}") from exc
        finally:
            fut.cancel()  # a no-op where it finished; else the broadcast is dropped with the job

    def call(self, p) -> tuple:
        """``safe_call(fn, p)`` as one task on this pool's cluster (in this thread without one): ``(p, result or
        None, error)``. Safe to call from several threads at once, each waiting for its own task, so that
        sequential searches (a root's bisection, say) run side by side on the workers. A task that fails as a whole
        raises ClusterError, as in :meth:`results`."""
        if self._closed:  # a search thread still running after its job stopped: it must not compute here instead
            raise ClusterError("the point pool is closed: its job has stopped")
        if self.client is None:
            return safe_call(self.fn, p)
        with self._call_lock:
            if not self._warmed:
                self._warm_workers()
                self._warmed = True
            fut = self.client.submit(run_batch, self.fn, [p], pure=False)
            self._futs.append(fut)
        beat = self._heartbeat()
        try:
            while True:
                try:
                    out, _ = fut.result(timeout=WORKER_CHECK_S)
                    break
                except (asyncio.TimeoutError, TimeoutError):  # two classes on Python 3.10, dask raises asyncio's
                    if fut.done():  # the task itself failed with one: not a wait (a point's own comes back inside)
                        raise
                    beat.tick(1)
        except ClusterError:
            raise
        except Exception as exc:  # noqa: BLE001 - the task failed as a whole (a point's own error is caught)
            if _killed_worker(exc):  # the point kills its workers: a failed point, as in results()
                return p, None, _killed_reason(exc)
            raise ClusterError(f"dask could not run the task of point {p!r}: {_causes(exc)}") from exc
        if not out:  # the job stopped (run_batch saw _STOP) before the point ran
            return p, None, "stopped"
        return out[0]

    def __exit__(self, exc_type, exc, tb) -> None:
        self._closed = True
        if self.client is None:
            return
        if self._shared:
            if exc_type is not None:
                self._cancel()
            self.client = None
            return
        if exc_type is not None:
            self.kill()
        elif self._own_client:
            self.client.close()

    def kill(self) -> None:
        """Cancel what has not run; stop the embedded cluster's workers now (a remote cluster is left running)."""
        self._closed = True
        if self._own_client:
            self._cancel()
            self.client.close(timeout=2)
        elif self._shared:
            self._cancel()
        else:
            if self._threads:
                _STOP.set()
            with _quiet_dask_teardown():
                self._cancel()
                _Cluster.stop(self.jobs, kill=True, threads=self._threads)
        self.client = None

    def _cancel(self) -> None:
        futs, self._futs = self._futs, []
        try:
            if futs:
                self.client.cancel(futs, force=True)
        except Exception:  # noqa: BLE001 - the cluster may already be gone
            pass
