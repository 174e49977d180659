"""Dense sweeps where the paper's ode45 left gaps (Figs. 9, 11): every point must converge, with the
transient method on the reference integrator (tests/test_poincare.py runs the same sweeps by Newton).

The gaps came from several stick-slip events at (nearly) the same instant; our mode selection
resolves them together, so the failure count must be exactly zero.
"""

import csv

import pytest

from analytic import RobotParams, preset_gait
from snake_mj.studies.engines import PeriodicPoint
from snake_mj.studies.sweep import frange, run_sweep


@pytest.mark.slow
@pytest.mark.parametrize("gait,lo,hi", [("shifted-circle", 9.3, 10.0), ("ellipse", 3.0, 5.2)])
def test_dense_sweep_has_no_failed_point(gait, lo, hi, tmp_path):
    fn = PeriodicPoint("analytic", RobotParams(), preset_gait(gait, lo), method="transient")
    out = tmp_path / f"{gait}.csv"
    rows = run_sweep(fn, frange(lo, hi, 0.01), out, jobs=2, progress=False)
    failed = [(r["omega"], r["error"]) for r in rows if r["error"] or str(r["converged"]) != "True"]
    assert len(rows) == round((hi - lo) / 0.01) + 1
    assert failed == []
    with out.open() as f:
        assert len(list(csv.DictReader(f))) == len(rows)
