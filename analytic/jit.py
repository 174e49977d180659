"""``njit``: numba's compiler where numba is installed, else the identity.

The hybrid model's physics (analytic.physics) is written once as plain functions over arrays; both
drivers call the same functions, compiled here when numba is importable. With NUMBA_DISABLE_JIT=1
numba itself leaves them uncompiled, so the same physics can be run (and debugged) as Python.

The on-disk cache. numba keys a cached function on its own file only, not on the files of the
functions it calls: after an edit of physics.py the compiled driver (fast_kernel.py) would load its old
machine code, with the old physics inlined, and say nothing. So every compiled function of the
package is cached in one directory named after a hash of all the compiled sources: any edit to any
of them starts a fresh cache (and removes the stale ones). Unless NUMBA_CACHE_DIR is set, the
directory is analytic/__pycache__ (or, where the package is not writable, the user's cache directory).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

#: The modules whose functions are compiled, or that they read constants from.
COMPILED_SOURCES = ("jit.py", "options.py", "physics.py", "fast_kernel.py", "dop853_tableau.py", "timestep_kernel.py")

try:
    import numba
    from numba import njit as _numba_njit
except ImportError:  # pragma: no cover - numba is a dependency; the fallback keeps the model usable
    numba = None
    _numba_njit = None

HAVE_NUMBA = _numba_njit is not None


def _has_nrt_option() -> bool:
    """Whether this numba takes ``_nrt`` (a function compiled without reference counting): an underscored
    option (numba 0.68 has it); a numba without it gets reference-counted code, slower, not wrong."""
    try:
        from numba.core.cpu import CPUTargetOptions
    except ImportError:  # pragma: no cover - a numba laid out otherwise
        return False
    return hasattr(CPUTargetOptions, "_nrt")


NO_REFCOUNT_OPTION = {"_nrt": False} if HAVE_NUMBA and _has_nrt_option() else {}


def _sources_hash() -> str:
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in COMPILED_SOURCES:
        p = here / name
        h.update(name.encode() + (p.read_bytes() if p.is_file() else b""))
    return h.hexdigest()[:16]


def _cache_dir() -> str:
    tag = f"numba-{_sources_hash()}"
    for base in (Path(__file__).resolve().parent / "__pycache__",
                 Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "snake-stickslip"):
        d = base / tag
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(d, os.W_OK):
            for old in base.glob("numba-*"):  # caches of earlier sources can never be loaded again
                if old != d:
                    shutil.rmtree(old, ignore_errors=True)
            return str(d)
    return ""


if HAVE_NUMBA and not os.environ.get("NUMBA_CACHE_DIR"):
    _dir = _cache_dir()
    if _dir:
        numba.config.CACHE_DIR = _dir


def njit(fn=None, *, inline: bool = False, refcount: bool = True):
    """Compile ``fn`` with numba (cached on disk, see the module docstring), or return it unchanged.

    numba increfs and decrefs (an atomic instruction each) every array a compiled function is passed,
    takes from a tuple or slices, and prunes few of them across branches: that was 55 % of an
    evaluation's time (perf). So, for the hot path (docs/design.md, "The physics, written once"):
    ``@njit(refcount=False)`` compiles without reference counting (numba's ``_nrt=False``), for the
    functions that allocate nothing (numba refuses to compile one that does, or anything it calls);
    ``@njit(inline=True)`` inlines a thin wrapper into its callers in numba's IR.
    Every function is compiled ``nogil``: it holds no Python object, so it runs without the GIL.
    """
    if fn is None:
        return lambda f: njit(f, inline=inline, refcount=refcount)
    if _numba_njit is None:  # pragma: no cover
        return fn
    opts = {} if refcount else NO_REFCOUNT_OPTION
    # nogil: a compiled call releases the GIL, so that study points run in parallel on threads of one process
    # (snake_mj.studies.executor) instead of worker processes that each import and load everything again.
    dispatcher = _numba_njit(cache=True, nogil=True, inline="always" if inline else "never", **opts)(fn)
    _load_without_refresh(dispatcher)
    return dispatcher


def _load_without_refresh(dispatcher) -> None:
    """Make ``dispatcher`` load its cached machine code without refreshing numba's target context first.

    numba's cache load refreshes the whole CPU target context before it reads a cached function: it imports
    numba.np, numba.typed, numba.cpython & co. (~60 modules) and installs their lowering registries, 0.5-0.65 s
    of every process that loads a kernel, most of a small sweep's start (issue 21). Machine code read from the
    cache needs none of it: only numba's runtime (NRT, initialised here as the refresh would), the C helpers
    and math symbols that the context's construction installs, and the hash secret's symbols that
    numba.cpython.hashing adds when imported (imported here: no kernel of ours hashes today). A compile refreshes
    the context itself (numba's CompilerBase), so a cache miss, or any other function compiled later, gets the
    registries as before. Where this numba's cache lacks the private methods used, its own load is left as it is.

    The load runs with the signals that stop a job held back (:func:`signals_held`): LLVM calls back into Python while
    it reads the machine code, and an exception raised by a signal handler inside such a callback is ignored by ctypes
    (the Ctrl-C was lost and the job ran on) or left LLVM a half-made buffer (a segfault; measured: 2 of 30 Ctrl-Cs
    during `snake map`'s start on a busy machine lost).
    """
    cache = getattr(dispatcher, "_cache", None)
    load, guard = getattr(cache, "_load_overload", None), getattr(cache, "_guard_against_spurious_io_errors", None)
    if load is None or guard is None:  # pragma: no cover - another numba
        return
    from numba.core.runtime import rtsys

    def load_overload(sig, target_context):
        with signals_held():
            rtsys.initialize(target_context)
            # The one registry module that puts symbols into LLVM's table when imported (CPython's hash secret),
            # which a cached function that hashes would need at link time: 30 ms, against the refresh's 0.5 s.
            import numba.cpython.hashing  # noqa: F401
            try:
                with guard():
                    return load(sig, target_context)
            except Exception as exc:  # noqa: BLE001 - whatever a damaged entry raises, it is a cache miss
                _discard_entry(cache, exc)
        return None  # numba's guard swallowed an I/O error: a cache miss, as in numba's own load_overload

    cache.load_overload = load_overload


def _discard_entry(cache, exc: Exception) -> None:
    """Remove the cache entry (index and machine code) of the function whose load raised ``exc``, with a one-line
    note on stderr (the first such entry of this process; its callers' entries are often damaged alike): the caller
    compiles it again, and saves a fresh entry.

    Why: a cache file that is garbage or truncated (a full disk, a killed write, a bad copy) raised an
    UnpicklingError from every command that loaded it, for ever, since nothing ever rewrote it."""
    import sys

    cache_file = getattr(cache, "_cache_file", None)
    index = Path(getattr(cache_file, "_index_path", ""))
    if index.name:
        for f in [index, *index.parent.glob(f"{index.name.removesuffix('.nbi')}.*.nbc")]:
            f.unlink(missing_ok=True)
    global _noted_discard
    if _noted_discard:
        return
    _noted_discard = True
    fn = getattr(cache, "_py_func", None)
    name = f"{fn.__module__}.{fn.__qualname__}" if fn is not None else "a compiled function"
    what = f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:200]
    print(f"analytic.jit: note: the compiled-code cache of {name} ({index}) could not be read ({what}); removed "
          f"it (and any other unreadable entry), compiling again (up to a minute)", file=sys.stderr)


_noted_discard = False  # whether this process said that it removed an unreadable cache entry


@contextmanager
def signals_held() -> Iterator[None]:
    """SIGINT and every signal with a handler set from Python (the CLI's SIGTERM, SIGHUP, SIGQUIT, SIGUSR1...) held
    back while the block runs (in the main thread, where Python runs signal handlers): each one that arrives is
    recorded and raised again, to the handler of before, once the block is done. Elsewhere (another thread),
    nothing changes: a handler runs in the main thread only, so never inside this thread's block."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    before = {}
    try:  # the swap inside: a signal between the two swaps still finds the first handler restored
        for sig in signal.valid_signals():
            handler = signal.getsignal(sig)
            if sig == signal.SIGINT and handler is not None or callable(handler):
                before[sig] = signal.signal(sig, lambda signum, frame: got.append(signum))
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
        for sig in dict.fromkeys(got):
            signal.raise_signal(sig)


def kernels_cached(module: str = "fast_kernel") -> bool:
    """Whether ``module``'s compiled functions are in the on-disk cache (numba's index files there), i.e. whether
    the first call loads them (~1 s) rather than compiling them (~1 min): a long job says which it is doing."""
    if numba is None:
        return True
    d = Path(numba.config.CACHE_DIR) if numba.config.CACHE_DIR else None
    return bool(d and d.is_dir() and any(d.rglob(f"{module}.*.nbi")))
