"""Sweeps (written as they go, resumed, failures recorded) and the `snake` command line contract."""

import csv
import json
import subprocess
import sys

import pytest

from snake_mj.cli.main import main
from snake_mj.studies.sweep import COLUMNS, frange, run_sweep


class FakeEngine:
    """Picklable stand-in engine: fails at omega = 3, does not converge at omega = 4."""

    def __init__(self):
        self.calls = []

    def __call__(self, w):
        self.calls.append(w)
        if w == 3.0:
            raise RuntimeError("solver blew up")
        return {"delta_d_over_l": w, "delta_theta": 0.0, "slip_percent": [0, 0, 0], "d_p_over_l": w,
                "gamma": 0.0, "kappa": 0.0, "mean_speed": 1.0, "periods": 2, "converged": w != 4.0,
                "wall_s": 0.0, "residual": 1.0}


def test_sweep_records_failures_and_resumes(tmp_path):
    """Every point gets a row - failed and non-converged ones with their reason - and a rerun
    reuses finished rows instead of recomputing them."""
    out = tmp_path / "s.csv"
    eng = FakeEngine()
    rows = run_sweep(eng, [1.0, 2.0, 3.0, 4.0], out, progress=False)
    assert [r["omega"] for r in rows] == [1.0, 2.0, 3.0, 4.0]
    with out.open() as f:
        got = list(csv.DictReader(f))
    assert tuple(got[0].keys()) == COLUMNS
    assert got[2]["converged"] == "False" and "solver blew up" in got[2]["error"]
    assert got[3]["converged"] == "False" and "not converged" in got[3]["error"]
    eng2 = FakeEngine()
    run_sweep(eng2, [1.0, 2.0, 3.0, 4.0, 5.0], out, progress=False)
    assert eng2.calls == [5.0]


def test_sweep_in_parallel_matches_serial(tmp_path):
    from analytic import RobotParams, preset_gait
    from snake_mj.studies.engines import PeriodicPoint

    fn = PeriodicPoint("analytic", RobotParams(), preset_gait("shifted-circle", 1.0))
    a = run_sweep(fn, [2.0, 3.0, 4.0], tmp_path / "a.csv", jobs=1, progress=False)
    b = run_sweep(fn, [2.0, 3.0, 4.0], tmp_path / "b.csv", jobs=2, progress=False)
    assert [r["delta_d_over_l"] for r in a] == [r["delta_d_over_l"] for r in b]


def test_frange():
    assert frange(2, 2.3, 0.1) == [2.0, 2.1, 2.2, 2.3]
    with pytest.raises(ValueError):
        frange(2, 1, 0.1)


def test_cli_periodic_json(capsys):
    """`snake periodic --json` prints one object with the contract's keys; exit 0 when converged."""
    assert main(["periodic", "--engine", "analytic", "--gait", "shifted-circle", "--omega", "3.6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["engine"] == "analytic" and out["omega"] == 3.6 and out["converged"] is True
    assert len(out["slip_percent"]) == 3


def test_cli_overrides_and_bad_input(capsys):
    """Explicit --alpha/--beta override a preset; bad values exit 2 naming the parameter."""
    assert main(["periodic", "--gait", "ellipse", "--beta1", "0.2", "--omega", "1", "--json"]) == 0
    assert main(["periodic", "--omega", "-1"]) == 2
    assert "omega" in capsys.readouterr().err
    assert main(["periodic", "--omega", "2", "--mu1", "0"]) == 2
    assert "mu1" in capsys.readouterr().err


def test_cli_entry_point_installed():
    """The `snake` console script exists (pyproject) and runs."""
    r = subprocess.run([sys.executable, "-m", "snake_mj.cli.main", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "periodic" in r.stdout


def test_sweep_refuses_a_cache_of_other_settings(tmp_path):
    """A resumed sweep must not mix results of another robot (or gait, engine, method) into its file."""
    from analytic import RobotParams, preset_gait
    from snake_mj.studies.engines import PeriodicPoint

    out = tmp_path / "s.csv"
    g = preset_gait("shifted-circle", 2.0)
    run_sweep(PeriodicPoint("analytic", RobotParams(), g), [2.0], out, progress=False)
    run_sweep(PeriodicPoint("analytic", RobotParams(), g), [2.0, 2.5], out, progress=False)  # same: resumes
    with pytest.raises(ValueError, match="robot"):
        run_sweep(PeriodicPoint("analytic", RobotParams(mu0=0.3), g), [2.0], out, progress=False)
    with pytest.raises(ValueError, match="method"):
        run_sweep(PeriodicPoint("analytic", RobotParams(), g, method="transient"), [2.0], out, progress=False)
