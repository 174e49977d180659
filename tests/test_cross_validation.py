"""Cross-validation: the hybrid model (analytic) against the MuJoCo physics model on the same gaits.

Tolerances are the agreement measured with mujoco 4.0.1 (snake report, default grid), with a
margin of a few times the measured gap, not the issue's targets:
  Delta d: measured |diff| <= 0.23% at omega = 2, 3.6, 10 and ellipse 4.8 -> tolerance 0.5%;
  Delta theta: measured <= 1.1e-4 rad over the shifted-circle sweep -> 3e-4 rad;
  slip %: MuJoCo's (analytic.slip_estimate) against the hybrid model's exact slip %: measured <= 0.06 points
    (shifted circle), 0.16 (ellipse) -> 0.3 / 0.5; its friction-at-the-cone count likewise: 0.06 / 0.16 -> 0.3 / 0.5;
  reversal frequency: measured -0.0004 rad/s (light wheels; -0.0085 with 1 g wheels) -> 0.03 rad/s.
"""

import json

import numpy as np
import pytest
from scipy.optimize import brentq

from analytic import RobotParams, preset_gait
from analytic.periodic import periodic_solution
from snake_mj.mujoco_engine.sim import periodic
from snake_mj.studies.compare import compare

ROBOT = RobotParams()

CASES = [  # (gait, omega, regime)
    ("shifted-circle", 2.0, "no slip"),
    ("shifted-circle", 3.6, "partial slip of wheel 0"),
    ("shifted-circle", 10.0, "beyond the reversal: wheel 0 slips all period, side wheels stick-slip"),
    ("ellipse", 4.8, "singular gait, all wheels stick-slip"),
]


@pytest.mark.slow
@pytest.mark.parametrize("gait,omega,regime", CASES)
def test_engines_agree(gait, omega, regime):
    """Both engines give the same Delta d, Delta theta, d_p and slip time per wheel (see module doc)."""
    g = preset_gait(gait, omega)
    ra, rm = periodic_solution(ROBOT, g), periodic(ROBOT, g)
    assert ra.converged and rm.converged
    a, m = ra.metrics, rm.metrics
    assert m.delta_d_over_l == pytest.approx(a.delta_d_over_l, rel=5e-3), regime
    assert m.delta_theta == pytest.approx(a.delta_theta, abs=3e-4), regime
    assert m.d_p_over_l == pytest.approx(a.d_p_over_l, rel=5e-3, abs=1e-3), regime
    ell = gait == "ellipse"
    np.testing.assert_allclose(m.slip_percent, a.slip_percent, atol=0.5 if ell else 0.3)
    np.testing.assert_allclose(rm.info["slip_percent_force"], a.slip_percent, atol=0.5 if ell else 0.3)


@pytest.mark.slow
def test_reversal_frequency_agrees():
    """The frequency where net motion reverses (d_p = 0), root-found on each engine, agrees within 0.03 rad/s."""
    sc = preset_gait("shifted-circle", 6.0)
    wa = brentq(lambda w: periodic_solution(ROBOT, sc.with_omega(w)).metrics.d_p_over_l, 6.2, 6.8, xtol=1e-4)
    wm = brentq(lambda w: periodic(ROBOT, sc.with_omega(w)).metrics.d_p_over_l, 6.2, 6.8, xtol=1e-3)
    assert abs(wm - wa) < 0.03


def test_mujoco_golden_values():
    """Golden values of the MuJoCo engine (mujoco 4.0.*, default model): a change in MuJoCo or in the
    model shows up here. Tolerance 1e-6 relative: runs are deterministic; allows for other CPUs' rounding."""
    res = periodic(ROBOT, preset_gait("shifted-circle", 3.6))
    m = res.metrics
    assert m.delta_d_over_l == pytest.approx(0.5358394, rel=1e-6)
    assert m.delta_theta == pytest.approx(0.0285578, rel=1e-5)
    # slip keys (issue 32): slip % is analytic.slip_estimate's (was the motion count, 61.063367, now in
    # slip_percent_common); nothing else changed
    assert m.slip_percent[0] == pytest.approx(65.589550, rel=1e-6)
    assert res.info["slip_percent_common"][0] == pytest.approx(61.063367, rel=1e-6)
    assert res.info["slip_percent_force"][0] == pytest.approx(65.54371, rel=1e-6)


@pytest.mark.slow
def test_compare_writes_agreement_json(tmp_path):
    """`snake compare` output: agreement.json with the contract's keys, both engines per point, and
    the characteristic frequencies of each engine (null where absent in the range)."""
    res = compare("shifted-circle", tmp_path, values=[2.0, 4.0, 6.0, 7.0], jobs=1, progress=False)
    data = json.loads((tmp_path / "agreement.json").read_text())
    assert data["gait"] == "shifted-circle" and len(data["points"]) == 4
    p = data["points"][0]
    assert set(p) >= {"omega", "analytic", "mujoco"} and p["omega"] == 2.0
    assert {"delta_d_over_l", "slip_percent", "converged"} <= set(p["mujoco"])
    for eng in ("analytic", "mujoco"):
        f = data["frequencies"][eng]
        assert set(f) >= {"slip_onset", "all_slip_onset", "reversal", "max_delta_d", "max_kappa"}
        assert f["all_slip_onset"] is None  # no side-wheel slip below omega = 7
        assert 6.0 < f["reversal"] < 7.0
    assert res["summary"]["failed"] == 0
    # Re-running reuses every finished point (nothing is recomputed).
    before = (tmp_path / "mujoco.csv").read_text()
    compare("shifted-circle", tmp_path, values=[2.0, 4.0, 6.0, 7.0], jobs=1, progress=False)
    assert (tmp_path / "mujoco.csv").read_text() == before
