"""The `snake` command: ``main`` in snake_mj.cli.main, shared options in snake_mj.cli.args.

Run as the program (the `snake` script, or ``python -m snake_mj.cli[.main]``), SIGINT, SIGTERM and the other
STOP_SIGNALS stop it from the moment this package is imported: before ``main`` installs its own handlers
(executor.stop_on_signals) the imports take ~0.3 s, a second or more on a loaded machine, and Python's default
turned a Ctrl-C there into a KeyboardInterrupt traceback (issue 19). Nothing has started then, so the early
handler just says so and exits 128 + the signal's number (130 for SIGINT, 143 for SIGTERM). Imported as a library
(tests, scripts), nothing is installed.
"""

import os
import signal
import sys
import threading


def _launched_as_program() -> bool:
    argv = list(getattr(sys, "orig_argv", sys.argv))
    if os.path.basename(sys.argv[0] if sys.argv else "") == "snake":
        return True
    return any(a == "-m" and argv[k + 1] in ("snake_mj.cli", "snake_mj.cli.main")
               for k, a in enumerate(argv[:-1]))


def _stop_before_start(signum, frame) -> None:
    # A dask worker process forked for the job imports this package again with the job's argv (multiprocessing
    # prepares a child so): a signal to the whole process group (`timeout`, systemd, `kill -- -PGID`) would print
    # this line once per worker. The job itself says how it stopped; a worker ends quietly.
    from multiprocessing import parent_process

    if parent_process() is None:
        os.write(2, f"snake: stopped by {signal.Signals(signum).name} (before it started)\n".encode())
    os._exit(128 + signum)


#: The signals that stop the command (snake_mj.studies.executor.STOP_SIGNALS, named again here: this package
#: imports nothing of the project before its handlers are set).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR1, signal.SIGUSR2)



def environment_error() -> str | None:
    """Why an environment value read at import makes every command fail, or None: NUMBA_NUM_THREADS that is no whole
    number >= 1 made numba's import raise (`snake --help` included). Checked before anything imports numba."""
    threads = os.environ.get("NUMBA_NUM_THREADS")
    if threads is not None and not (threads.strip().isdigit() and int(threads) >= 1):
        return (f"NUMBA_NUM_THREADS={threads!r} must be a whole number >= 1 (numba's thread count; unset it for one "
                f"per core)")
    return None


if threading.current_thread() is threading.main_thread() and _launched_as_program():
    for _sig in STOP_SIGNALS:
        signal.signal(_sig, _stop_before_start)
    _bad = environment_error()
    if _bad:
        sys.stderr.write(f"snake: error: {_bad}\n")
        sys.exit(2)  # EXIT_BAD_INPUT (snake_mj.cli.args imports numpy: not yet)
    from snake_mj.render.gl import set_aside_mujoco_gl

    set_aside_mujoco_gl()
