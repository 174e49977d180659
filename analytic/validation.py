"""Input checks shared by the parameter dataclasses: a bad value raises naming the parameter."""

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
