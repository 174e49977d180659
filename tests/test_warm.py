"""`python3 -m analytic.warm` (what .ci/run runs before the tests): each named kernel module compiled or loaded, an
unknown one refused. Not physics: the cache the compiled drivers load from."""

from analytic import warm


def test_warm_loads_the_named_modules_and_refuses_an_unknown_one(capsys):
    """A known module is warmed and said so on stderr (exit 0); an unknown name exits 2 naming the choices, before
    any module is warmed."""
    assert warm.main(["smooth"]) == 0
    assert "analytic.warm: smooth ready in" in capsys.readouterr().err
    assert warm.main(["timestep", "bogus"]) == 2
    err = capsys.readouterr().err
    assert "unknown module 'bogus'" in err and "fast_kernel, timestep, smooth" in err and "ready" not in err


def test_the_report_compiles_the_kernel_groups_side_by_side():
    """snake_mj.studies.engines.compile_kernels (the report's first-run step): one `python3 -m analytic.warm`
    process per group; True when every group is ready (here loaded from the warm cache), False when one fails (an
    unknown module), and no process left behind either way."""
    import psutil  # noqa: F401 - dask's dependency, here to list children

    from snake_mj.studies.engines import compile_kernels

    before = {p.pid for p in psutil.Process().children(recursive=True)}  # other tests' (a cluster's, say)
    assert compile_kernels((("smooth",), ("timestep",))) is True
    assert compile_kernels((("smooth",), ("bogus",))) is False
    assert {p.pid for p in psutil.Process().children(recursive=True)} <= before


def test_ctrl_c_stops_the_warm_command_with_one_line(tmp_path):
    """`python3 -m analytic.warm` stopped by SIGINT in its first second (while it imports numba): exit 130, one
    line, no traceback, as the snake commands stop."""
    import os
    import signal
    import subprocess
    import sys
    import time

    p = subprocess.Popen([sys.executable, "-m", "analytic.warm", "smooth"], stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path)))  # a cold cache: it is still working
    time.sleep(0.8)
    p.send_signal(signal.SIGINT)
    err = p.communicate(timeout=60)[1]
    lines = [x for x in err.splitlines() if x.strip()]
    assert p.returncode == 130 and lines == ["analytic.warm: stopped by SIGINT"], err[-2000:]


_LOAD_SCRIPT = """
import json, sys
import numpy as np
from analytic import RobotParams, preset_gait
from analytic.fast_kernel import simulate_fast
from analytic.hybrid import initial_state
from numba import njit  # not analytic.jit's: nothing to cache from a -c script
robot, gait = RobotParams(), preset_gait("shifted-circle", 3.6)
run = simulate_fast(robot, gait, 0.0, gait.period, initial_state(robot, gait), record=False)
skipped = "numba.np.arraymath" not in sys.modules  # the lowering registries numba's refresh imports


@njit
def fresh_sum(a):  # compiled here and now: np.sum's lowering lives in numba.np.arraymath
    return np.sum(a * a)


print(json.dumps({"skipped": skipped, "y": [float(v) for v in run.y_end], "fresh": fresh_sum(np.arange(4.0))}))
"""


def test_kernels_load_from_the_cache_without_numbas_registries_and_compiling_still_works():
    """analytic.jit's cache load (issue 21: numba refreshes its whole target context, ~0.5 s, before it reads a
    cached function): in a fresh process the compiled driver loads from the warm cache without importing numba's
    lowering registries, runs one period to the state this process computes, bit for bit, and a function compiled
    after it (np.sum, from those registries) still compiles and gives 14. Fails if the load refreshes the context
    again (the registries are imported) or if skipping it left the compiler unable to lower np.sum."""
    import json
    import os
    import subprocess
    import sys

    import numpy as np

    from analytic import RobotParams, preset_gait
    from analytic.fast_kernel import simulate_fast, warm
    from analytic.hybrid import initial_state
    from analytic.jit import HAVE_NUMBA

    if not HAVE_NUMBA:  # pragma: no cover - numba is a dependency
        return
    warm()  # the cache is warm (.ci/run warms it; here too, in case this test runs alone on a fresh clone)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run([sys.executable, "-c", _LOAD_SCRIPT], capture_output=True, text=True, timeout=120, cwd=root)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["skipped"], "loading the cached kernel imported numba's lowering registries (a context refresh)"
    robot, gait = RobotParams(), preset_gait("shifted-circle", 3.6)
    here = simulate_fast(robot, gait, 0.0, gait.period, initial_state(robot, gait), record=False)
    assert np.array_equal(np.array(got["y"]), here.y_end)
    assert got["fresh"] == 14.0


def test_signals_are_held_back_while_a_kernel_loads_and_delivered_after():
    """analytic.jit.signals_held (around each cached kernel's load: a handler's exception raised inside LLVM's
    callback into Python is lost, or leaves LLVM a half-made buffer and segfaults): a SIGINT and a SIGTERM raised
    inside the block reach their handlers once each, after it, and the handlers of before are back. Not physics."""
    import signal

    from analytic.jit import signals_held

    got = []
    old = {s: signal.signal(s, lambda signum, frame: got.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with signals_held():
            signal.raise_signal(signal.SIGINT)
            signal.raise_signal(signal.SIGTERM)
            signal.raise_signal(signal.SIGINT)
            inside = list(got)
        assert inside == [] and sorted(got) == sorted([signal.SIGINT, signal.SIGTERM])
        signal.raise_signal(signal.SIGINT)
        assert got[-1] == signal.SIGINT and len(got) == 3
    finally:
        for s, h in old.items():
            signal.signal(s, h)
