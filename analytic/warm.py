"""Compile the numba kernels into their on-disk cache, module by module: ``python3 -m analytic.warm MODULE ...``.

MODULE is one of :data:`KERNELS` (default: all). Each module's ``warm()`` compiles its kernels on a cold cache and
loads them on a warm one (~1 s). Why a command: a fresh clone has no cache, and every process that needs a kernel
compiles it itself, so CI's pytest-xdist workers each compiled every kernel (~100 s of compile per worker on this
2-core machine, measured: fast_kernel 69 s, timestep 24 s, smooth 9 s). Two of these commands side by side fill both
cores once (.ci/run), and the tests then load what they wrote.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
import time

#: The modules with compiled kernels and a ``warm()``.
KERNELS = ("fast_kernel", "timestep", "smooth")


def main(argv: list[str] | None = None) -> int:
    names = list(sys.argv[1:] if argv is None else argv) or list(KERNELS)
    bad = [n for n in names if n not in KERNELS]
    if bad:
        print(f"analytic.warm: unknown module {bad[0]!r}; choose from {', '.join(KERNELS)}", file=sys.stderr)
        return 2
    for name in names:
        t = time.perf_counter()
        importlib.import_module(f"analytic.{name}").warm()
        if _signalled:  # a Ctrl-C whose KeyboardInterrupt numba or LLVM swallowed (see _stop)
            raise KeyboardInterrupt
        print(f"analytic.warm: {name} ready in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    return 0


#: SIGINTs received by the command (:func:`_stop`).
_signalled: list[int] = []


def _stop(signum: int, frame) -> None:
    """The command's SIGINT handler: KeyboardInterrupt, as Python's own, and a record of it. Raised inside numba's
    compiler or LLVM's callbacks into Python, the exception can be swallowed there (measured in the full suite: the
    command compiled on and exited 0); main() then stops after the module it is compiling."""
    _signalled.append(signum)
    raise KeyboardInterrupt


if __name__ == "__main__":
    signal.signal(signal.SIGINT, _stop)
    try:
        code = main()
    except BaseException as exc:  # Ctrl-C: one line, the shell's code; what compiled so far is in the cache
        from analytic.validation import in_chain

        # Python 3.11 wraps a KeyboardInterrupt raised in a class body's __set_name__ (functools' cached_property,
        # imported by numba) in a RuntimeError
        if in_chain(exc, KeyboardInterrupt) is None:
            raise
        print("analytic.warm: stopped by SIGINT", file=sys.stderr, flush=True)
        # os._exit: the interpreter, having seen a KeyboardInterrupt, may kill itself with SIGINT at its exit.
        os._exit(130)
    sys.exit(code)
