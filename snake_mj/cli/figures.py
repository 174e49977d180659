"""Figure drawing at the command line's edge: a failure to draw is said as one, never as bad input.

A command's results are written before its figures are drawn. An exception from drawing (matplotlib's ValueError
on data it cannot place, say) reached the command's error handler as a ValueError, "snake: error: ...", exit 2:
the user was told their arguments were wrong (issue 19). :func:`drawing` turns it into a :class:`FigureError`
that says what was kept; the handler prints it on one line and exits 4 (something failed; not the input).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager


class FigureError(RuntimeError):
    """Drawing a command's figures failed after its results were written."""


@contextmanager
def drawing(what: str, kept: str) -> Iterator[None]:
    """Draw ``what`` inside the block; any Exception becomes a FigureError naming it and ``kept`` (where the
    results are). A signal (snake_mj.studies.executor.Interrupted, a BaseException) passes through."""
    try:
        yield
    except Exception as exc:  # noqa: BLE001 - any failure to draw is a failure to draw
        raise FigureError(f"drawing {what} failed ({type(exc).__name__}: {exc}); the results are kept in "
                          f"{kept}") from exc
