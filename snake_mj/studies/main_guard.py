"""Whether worker processes may be started from here: the ``if __name__ == "__main__":`` guard of a script.

Worker processes started by spawn or a fork server (the embedded dask cluster's, snake_mj.studies.executor) import
the script that started them again, as ``__mp_main__``. A script that runs a study at its top level, without the
guard, runs it again in every worker while it is being started: the study waits for workers that never come, at
0 % CPU, with nothing on the screen. Here the script's source is read to see whether the call that is about to
start workers sits inside the guard; multiprocessing's own rules decide which scripts are imported again (a
package's ``__main__``, ``python -c`` and an interactive session are not).
"""

from __future__ import annotations

import ast
import sys
from functools import lru_cache

#: What the user must add, said wherever the guard is missing.
ADVICE = ('put the calls that run studies under `if __name__ == "__main__":` (worker processes import the script '
          'again and would run them again)')


def reimported() -> bool:
    """Whether this process is a worker importing its parent's script again (spawn / forkserver: ``__mp_main__``)."""
    main = sys.modules.get("__main__")
    return getattr(main, "__name__", "__main__") == "__mp_main__"


def check_not_reimported(what: str) -> None:
    """RuntimeError at once where ``what`` is called from a script imported again by a worker process."""
    if reimported():
        raise RuntimeError(f"{what} was called while a worker process imported the script {_main_file()} again: "
                           f"{ADVICE}")


def _main_file() -> str | None:
    """The file of the running script that worker processes would import again, or None where they import none."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if spec is not None and (spec.name == "__main__" or spec.name.endswith(".__main__")):
        return None  # `python -m package`: multiprocessing does not import a package's __main__ again
    path = getattr(main, "__file__", None)
    return path if isinstance(path, str) and path.endswith(".py") else None


@lru_cache(maxsize=8)
def _guarded_lines(path: str) -> tuple[tuple[int, int], ...] | None:
    """Line ranges of the top-level ``if __name__ == "__main__":`` blocks of ``path``; None if it cannot be read."""
    try:
        with open(path, encoding="utf-8") as f:
            tree = ast.parse(f.read(), path)
    except (OSError, SyntaxError, ValueError, UnicodeDecodeError):
        return None
    spans = []
    for node in tree.body:
        if isinstance(node, ast.If) and _is_main_test(node.test):
            spans.append((node.body[0].lineno, max(getattr(n, "end_lineno", n.lineno) for n in node.body)))
    return tuple(spans)


def _is_main_test(test: ast.expr) -> bool:
    """``__name__ == "__main__"`` (either side)."""
    if not (isinstance(test, ast.Compare) and len(test.ops) == 1 and isinstance(test.ops[0], ast.Eq)):
        return False
    sides = [test.left, test.comparators[0]]
    return (any(isinstance(s, ast.Name) and s.id == "__name__" for s in sides)
            and any(isinstance(s, ast.Constant) and s.value == "__main__" for s in sides))


def unguarded_script() -> str | None:
    """The script's file where this call comes from its top level outside the ``__main__`` guard, else None.

    The script's own top-level frame is on the stack while it runs; the line it is at tells whether the call
    is inside the guard (a function called from inside the guard is inside it too). Unknown (a file that cannot
    be read) counts as guarded: nothing is changed where nothing is known.
    """
    if reimported():
        return None  # the worker's own import: check_not_reimported says so
    path = _main_file()
    if path is None:
        return None
    main_globals = vars(sys.modules["__main__"])
    frame = sys._getframe(1)
    while frame is not None:
        if frame.f_globals is main_globals and frame.f_code.co_name == "<module>":
            spans = _guarded_lines(path)
            if spans is None or any(lo <= frame.f_lineno <= hi for lo, hi in spans):
                return None
            return path
        frame = frame.f_back
    return None  # not while the script's top level runs (e.g. an atexit hook, a thread started later)


#: The scripts whose note was printed.
_NOTED: set[str] = set()


def threads_for_unguarded_script(processes_asked: bool = False) -> bool:
    """True where the embedded cluster must take threads instead of worker processes: the call comes from a
    script's top level without the guard (the processes would run the script again and never start). Says so on
    stderr (also where progress is off: it is what the user must change). Where worker processes were asked for
    (``processes_asked``: SNAKE_DASK_WORKERS=processes), or this is a worker's import of the script,
    RuntimeError at once, saying what to add."""
    check_not_reimported("a study with worker processes")
    path = unguarded_script()
    if path is None:
        return False
    if processes_asked:
        raise RuntimeError(f"SNAKE_DASK_WORKERS=processes, but {path} starts the study at its top level: {ADVICE}")
    if path in _NOTED:  # once per script, not once per sweep of a study
        return True
    _NOTED.add(path)
    print(f"snake: note: {path} runs this study at its top level, without `if __name__ == \"__main__\":`; its "
          "points run on worker threads of this process (worker processes would import the script again); "
          "add the guard for worker processes", file=sys.stderr)
    return True
