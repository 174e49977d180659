"""The `snake` command: ``main`` in snake_mj.cli.main, shared options in snake_mj.cli.args.

Run as the program (the `snake` script, or ``python -m snake_mj.cli[.main]``), SIGINT and SIGTERM stop it from
the moment this package is imported: before ``main`` installs its own handlers (executor.stop_on_signals) the
imports take ~0.3 s, a second or more on a loaded machine, and Python's default turned a Ctrl-C there into a
KeyboardInterrupt traceback (issue 19). Nothing has started then, so the early handler just says so and exits
130 / 143. Imported as a library (tests, scripts), nothing is installed.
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
    os.write(2, f"snake: stopped by {signal.Signals(signum).name} (before it started)\n".encode())
    os._exit(128 + signum)


if threading.current_thread() is threading.main_thread() and _launched_as_program():
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, _stop_before_start)
