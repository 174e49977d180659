"""Input checks shared by the parameter dataclasses: a bad value raises naming the parameter; and where in an
exception's chain a given kind sits (how the commands tell a stop by a signal from a failure)."""

from __future__ import annotations

import math


def require_finite(name: str, value: float) -> float:
    """Return ``value`` as float, or raise ValueError naming ``name`` if it is NaN/inf/non-numeric."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def require_positive(name: str, value: float) -> float:
    """Return ``value`` as float, or raise ValueError naming ``name`` unless it is finite and > 0."""
    v = require_finite(name, value)
    if v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v


def in_chain(exc: BaseException | None, kind: type[BaseException]) -> BaseException | None:
    """The first exception of type ``kind`` among ``exc`` and its causes / contexts, or None. A signal's exception
    raised inside a C extension's import or callback, or a class body's __set_name__ (Python 3.11), comes back
    wrapped, e.g. as an ImportError or RuntimeError caused by it."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, kind):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None
