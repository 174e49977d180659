"""Polling for the tests that watch another process: wait until a condition holds, within a bound."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(cond: Callable[[], object], timeout: float, step: float = 0.02) -> bool:
    """True as soon as ``cond()`` holds, False once ``timeout`` seconds passed without it."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(step)
    return True
