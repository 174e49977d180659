"""``njit``: numba's compiler where numba is installed, else the identity.

The hybrid model's physics (analytic.physics) is written once as plain functions over arrays; both
drivers call the same functions, compiled here when numba is importable. With NUMBA_DISABLE_JIT=1
numba itself leaves them uncompiled, so the same physics can be run (and debugged) as Python.
"""

from __future__ import annotations

try:
    from numba import njit as _numba_njit
except ImportError:  # pragma: no cover - numba is a dependency; the fallback keeps the model usable
    _numba_njit = None

HAVE_NUMBA = _numba_njit is not None


def njit(fn):
    """Compile ``fn`` with numba (cached on disk), or return it unchanged without numba."""
    if _numba_njit is None:  # pragma: no cover
        return fn
    return _numba_njit(cache=True)(fn)
