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
