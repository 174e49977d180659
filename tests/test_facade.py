"""The public facade `import snake_mj` (snake_mj.api): light to import, documented with units, and safe from a
script without the ``if __name__ == "__main__":`` guard - it works or stops at once saying what to add, never a
silent wait (worker processes import the script again; snake_mj.studies.main_guard)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import snake_mj

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
ENV.pop("SNAKE_DASK_WORKERS", None)
NAMES = ("RobotParams", "ChainParams", "preset_gait", "wave_gait", "load_gait", "run_periodic", "compare", "sweep")


def _script(tmp_path: Path, body: str, env: dict | None = None, timeout: float = 150) -> subprocess.CompletedProcess:
    path = tmp_path / "study.py"
    path.write_text(textwrap.dedent(body))
    return subprocess.run([sys.executable, str(path)], cwd=tmp_path, env=env or ENV, capture_output=True, text=True,
                          timeout=timeout)


def test_import_is_light():
    """`import snake_mj` loads neither numpy, numba, MuJoCo nor dask; the names load on first use."""
    out = subprocess.run([sys.executable, "-c", "import sys, snake_mj; print(sorted(m for m in ('numpy', 'numba', "
                          "'mujoco', 'dask', 'distributed') if m in sys.modules)); snake_mj.run_periodic; "
                          "print('numpy' in sys.modules)"], cwd=ROOT, env=ENV, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["[]", "True"]


def test_facade_exports_the_tutorial_names_with_units():
    """Every name the tutorials use is exported, in __all__, and the study wrappers' docstrings give units."""
    for name in NAMES:
        assert name in snake_mj.__all__ and getattr(snake_mj, name).__doc__, name
    for name in ("run_periodic", "sweep", "compare", "load_gait"):
        assert "rad/s" in getattr(snake_mj, name).__doc__, name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        snake_mj.nope  # noqa: B018


def test_run_periodic_matches_the_engine():
    """snake_mj.run_periodic gives the engine's own result (the paper's robot, shifted circle at 4 rad/s)."""
    from snake_mj.studies.engines import run_periodic

    robot, gait = snake_mj.RobotParams(), snake_mj.preset_gait("shifted-circle", 4.0)
    a, b = snake_mj.run_periodic(robot, gait), run_periodic("analytic", robot, gait)
    assert a.converged and a.metrics.delta_d_over_l == b.metrics.delta_d_over_l


UNGUARDED_FACADE = """
    import snake_mj
    out = snake_mj.sweep(snake_mj.RobotParams(), snake_mj.preset_gait("shifted-circle", 3.0), [3.0, 3.5],
                         "s.csv", method="transient", jobs=2, progress=False)
    print("DONE", out.computed)
"""


def test_guardless_script_finishes_on_worker_threads(tmp_path):
    """A script that runs a two-worker sweep at its top level, without the guard, on an engine that would take
    worker processes (the transient method holds the GIL), finishes: its points run on threads of its process,
    and stderr says why and what to add. (It waited forever at 0 % CPU.)"""
    out = _script(tmp_path, UNGUARDED_FACADE)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["DONE", "2"]
    assert 'without `if __name__ == "__main__":`' in out.stderr and "worker threads" in out.stderr
    rows = list(csv.DictReader((tmp_path / "s.csv").open()))
    assert [r["converged"] for r in rows] == ["True", "True"]


def test_guardless_script_of_the_internal_api_finishes(tmp_path):
    """The issue's route: snake_mj.studies' own sweep called at a script's top level with two workers finishes
    too (the executor decides, so every route is covered)."""
    out = _script(tmp_path, """
        from analytic.gaits import preset_gait
        from analytic.robot import RobotParams
        from snake_mj.studies.engines import PeriodicPoint
        from snake_mj.studies.sweep import sweep
        fn = PeriodicPoint("analytic", RobotParams(), preset_gait("ellipse", 4.0), method="transient")
        print("DONE", sweep(fn, [4.0, 4.4], "s.csv", jobs=2, progress=False).computed)
    """)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["DONE", "2"]


def test_guardless_script_asking_for_processes_stops_at_once(tmp_path):
    """SNAKE_DASK_WORKERS=processes from an unguarded script: a one-line error saying to add the guard, within
    seconds (no worker is started)."""
    out = _script(tmp_path, UNGUARDED_FACADE, env=dict(ENV, SNAKE_DASK_WORKERS="processes"), timeout=90)
    assert out.returncode == 1
    assert "RuntimeError" in out.stderr and 'if __name__ == "__main__":' in out.stderr
    assert not (tmp_path / "s.csv").exists()


def test_guard_detection_reads_the_call_site(tmp_path):
    """unguarded_script() is the script's path for a call at its top level outside the guard, None inside it
    (directly or through a function) and for `python -c`."""
    out = _script(tmp_path, """
        from snake_mj.studies.main_guard import unguarded_script
        def f():
            return unguarded_script()
        print("outside", f() is not None)
        if "__main__" == __name__:
            print("inside", f() is not None)
    """)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["outside True", "inside False"]
    c = subprocess.run([sys.executable, "-c", "from snake_mj.studies.main_guard import unguarded_script as u; "
                        "print(u())"], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert c.stdout.strip() == "None", c.stderr


def test_a_workers_reimport_stops_at_once(monkeypatch):
    """Where a worker process imports the script again (__main__ is __mp_main__), a facade call raises at once,
    saying to add the guard."""
    import types

    monkeypatch.setitem(sys.modules, "__main__", types.ModuleType("__mp_main__"))
    with pytest.raises(RuntimeError, match='if __name__ == "__main__":'):
        snake_mj.sweep(snake_mj.RobotParams(), snake_mj.preset_gait("shifted-circle", 3.0), [3.0], "never.csv")


def test_compare_takes_a_gait_object(tmp_path):
    """snake_mj.compare on a gait object (here a gait file's) over two omegas: both engines ran, and the hybrid
    model's side is snake_mj.run_periodic's."""
    path = tmp_path / "g.json"
    path.write_text('{"joints": [{"offset": -0.6283, "sin": [0.3142]}, {"offset": 0.6283, "cos": [0.3142]}]}')
    gait = snake_mj.load_gait(path, omega=1.0)
    res = snake_mj.compare(gait, tmp_path / "cmp", omegas=[4.0, 4.5], jobs=1, progress=False)
    assert res["summary"]["compared"] == 2 and res["engines"] == ["analytic", "mujoco"]
    ref = snake_mj.run_periodic(snake_mj.RobotParams(), gait.with_omega(4.0))
    assert res["points"][0]["analytic"]["delta_d_over_l"] == pytest.approx(ref.metrics.delta_d_over_l, rel=1e-6)
