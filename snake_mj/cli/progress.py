"""What the `snake` command shows while it works, and the engines' names in its text (docs/schema.md, "Names").

Progress goes to stderr, stdout keeps the result (one JSON object with --json). It follows the sweeps' convention
(snake_mj.studies.sweep.progress_bar): tqdm bars, silent where stderr is not a terminal, so that a log or a pipe
gets the result and the one-line notes only. Every bar's label says in words what is computed, naming the engine
as on the command line ("sweep analytic shifted-circle"); prose names it by :data:`ENGINE_TEXT`.
"""

from __future__ import annotations

import math
import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from snake_mj.studies.engines import ENGINE_PROSE

#: The engines in human-readable text: the command-line name in brackets where the prose name differs from it.
ENGINE_TEXT = {e: ENGINE_PROSE[e] + ("" if ENGINE_PROSE[e] == "MuJoCo" else f" ({e})") for e in ENGINE_PROSE}
#: Seconds of silence before a ticking line appears (shorter work says nothing; SNAKE_TICK_DELAY overrides it) and
#: between its refreshes.
TICK_DELAY_S, TICK_EVERY_S = 2.0, 1.0


def engine_text(engine: str) -> str:
    """``engine`` (a command-line name) as prose names it."""
    return ENGINE_TEXT.get(engine, engine)


def _env_seconds(name: str, default: float) -> float:
    """A duration from the environment; ``default`` where it is unset or not a finite number >= 0 (a display
    setting never stops a command)."""
    try:
        value = float(os.environ.get(name, default))
    except ValueError:
        return default
    return value if math.isfinite(value) and value >= 0 else default


@contextmanager
def ticking(label: str, delay: float | None = None, every: float = TICK_EVERY_S) -> Iterator[None]:
    """A line ``label: elapsed`` on stderr, refreshed every ``every`` s from ``delay`` s on (default TICK_DELAY_S),
    for work that reports no count of its own (one smooth-friction orbit, a comparison's root finding). Nothing
    where stderr is not a terminal (the sweeps' rule) or where the work ends within ``delay``."""
    from tqdm import tqdm

    if delay is None:
        delay = _env_seconds("SNAKE_TICK_DELAY", TICK_DELAY_S)

    bar = tqdm(total=None, desc=label, bar_format="{desc}: {elapsed}", delay=delay, leave=True,
               disable=not sys.stderr.isatty(), file=sys.stderr)
    stop = threading.Event()

    def tick() -> None:
        if stop.wait(delay):
            return
        while True:
            bar.update(0)  # a redraw that also marks the bar as shown, so that closing ends its line
            if stop.wait(every):
                return

    thread = None if bar.disable else threading.Thread(target=tick, name="snake-ticking", daemon=True)
    if thread is not None:
        thread.start()
    try:
        yield
    finally:
        stop.set()
        if thread is not None:
            thread.join(timeout=2.0)  # bounded: a stop (Ctrl-C) must not wait on a display
        bar.close()


@contextmanager
def orbit_starts_bar(n_starts: int, label: str) -> Iterator[None]:
    """A bar over the starts of ``analytic.poincare.all_orbits`` (then the mirror images it solves), counted at its
    calls of ``periodic_fixed_point``: all_orbits takes no progress callback, and analytic/ is the paper's model,
    which knows nothing of terminals. Restored on leaving, also on an exception."""
    import analytic.poincare as poincare
    from snake_mj.studies.sweep import progress_bar

    bar = progress_bar(n_starts, 0, label)
    bar.unit = "start"
    solve = poincare.periodic_fixed_point
    reached = 0

    def counted(*args, **kw):
        nonlocal reached
        res = None
        try:
            res = solve(*args, **kw)
            return res
        finally:
            reached += bool(res is not None and res.converged)
            if bar.n >= n_starts:  # past the starts: the mirror images of the orbits found
                bar.total = bar.n + 1
                bar.set_description(f"{label}, then mirror images", refresh=False)
            bar.set_postfix_str(f"{reached} converged", refresh=False)
            bar.update(1)

    poincare.periodic_fixed_point = counted
    try:
        with bar:
            yield
    finally:
        poincare.periodic_fixed_point = solve
