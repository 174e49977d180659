"""The assumption ladder's bookkeeping (snake_mj.studies.ladder): frequencies read off a grid, shifts from the
ideal rung, the prediction table and its verdicts. The MuJoCo runs themselves are exercised at the end (slow)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from snake_mj.report.ladder_section import prediction_table, survival_bullets
from snake_mj.studies.ladder import _shifts, grid_frequencies


def _pt(omega: float, dd: float, dp: float, slip: list[float], ok: bool = True) -> dict:
    return {"omega": omega, "delta_d_over_l": dd, "d_p_over_l": dp, "slip_percent": slip, "converged": ok,
            "error": "" if ok else "not converged: test"}


def _curve(peak: float, reversal: float, onset: float, step: float = 1.0) -> list[dict]:
    """Delta d a parabola peaking at ``peak``, d_p linear through zero at ``reversal``, slip from ``onset``, on a
    grid of ``step`` from 2 to 8 rad/s."""
    return [_pt(w, 1.0 - (w - peak) ** 2 / 50, reversal - w, [0.0 if w < onset else 10.0, 0.0, 0.0])
            for w in (2.0 + step * k for k in range(round(6 / step) + 1))]


def test_grid_frequencies_locate_features_to_the_grid_step():
    """Read off a grid: a parabola's vertex exactly, a linear d_p's zero exactly, a slip onset to half a step."""
    res: dict = {}
    f = grid_frequencies(_curve(peak=4.3, reversal=6.6, onset=3.7), res)
    assert f["max_delta_d"] == pytest.approx(4.3, abs=1e-9)
    assert f["reversal"] == pytest.approx(6.6, abs=1e-9)
    assert f["slip_onset"] == 3.5  # bracket (3, 4): its middle, within half a step of 3.7
    assert res == {"slip_onset": 0.5, "reversal": 0.5, "max_delta_d": 0.5}  # half a step each


def test_grid_frequencies_ignore_failed_points_and_say_none_when_absent():
    """A failed point never feeds a frequency; a feature outside the range gives None, not a number."""
    pts = _curve(peak=4.3, reversal=20.0, onset=30.0)
    pts[2] = _pt(4.0, 99.0, 1.0, [50.0, 0, 0], ok=False)  # a wild failed point at the peak
    f = grid_frequencies(pts)
    assert f["reversal"] is None and f["slip_onset"] is None
    assert 3.0 < f["max_delta_d"] < 5.0


def _ladder(step: float = 0.1) -> dict:
    ideal = {"points": _curve(4.3, 6.6, 3.7, step), "failed": [], "relaxation": "ideal"}
    moved = {"points": [dict(p, delta_d_over_l=1.1 * p["delta_d_over_l"]) for p in _curve(4.3, 7.1, 3.7, step)],
             "failed": [], "relaxation": "raised"}
    same = {"points": _curve(4.3, 6.6, 3.7, step), "failed": [], "relaxation": "same"}
    rungs = {"ideal": ideal, "b0.4": moved, "c": same}
    for e in rungs.values():
        e["frequency_resolution"] = {}
        e["frequencies"] = grid_frequencies(e["points"], e["frequency_resolution"])
    for e in rungs.values():
        e["shift"] = _shifts(e, ideal)
    return {"gaits": {"shifted-circle": {"rungs": rungs, "hybrid": {"paper": ideal}}}, "frequency_method": "grid"}


def test_shifts_are_relative_to_the_ideal_rung():
    """A rung whose Delta d is 10 % larger everywhere shows +10 % at every point; its reversal moved by 0.5 rad/s."""
    lad = _ladder()
    sh = lad["gaits"]["shifted-circle"]["rungs"]["b0.4"]["shift"]
    assert all(p["delta_d_rel"] == pytest.approx(0.1) for p in sh["points"])
    assert sh["frequencies"]["reversal"] == pytest.approx(0.5)
    assert lad["gaits"]["shifted-circle"]["rungs"]["c"]["shift"]["frequencies"]["reversal"] == 0.0


def test_verdicts_follow_the_shifts():
    """The prose says a prediction broke exactly where its shift exceeds the bound and its resolution (on a 0.1
    rad/s grid: +-0.10), and the rungs where everything survives share one bullet."""
    text = survival_bullets(_ladder(0.1))
    moved = next(t for t in text if "rung b0.4**" in t)
    assert "Delta d moves by up to +10.0 %" in moved
    assert "the reversal shifts by +0.50 +- 0.10 rad/s" in moved
    assert text[0].startswith("**Every prediction survives**") and text[0].endswith("on: shifted-circle rung c.")
    assert sum("survives" in t for t in text) == 1  # one bullet, not one per rung


def test_a_shift_below_the_grid_resolution_is_no_verdict():
    """Issue 20: on a 1 rad/s grid each frequency estimate is good to half a step, so a 0.5 rad/s reversal shift is
    within the two estimates' +-1.0: the prose says the grid does not resolve it instead of calling it broken (the
    old ladder quoted shifts of -0.17 and -0.36 rad/s off a grid with 1.5 rad/s steps)."""
    text = survival_bullets(_ladder(1.0))
    moved = next(t for t in text if "rung b0.4**" in t)
    assert "reversal" not in moved and "Delta d moves by up to +10.0 %" in moved
    want = "shifted-circle, the reversal (R = 1.00 rad/s): rungs b0.4 (+0.50)"
    assert any(t.startswith("**Not resolved by the grid**") and want in t
               for t in text)


def test_prediction_table_has_a_row_per_rung_and_is_json_safe():
    """One row per rung, in ladder order; nothing in it is NaN (the table goes into report and JSON)."""
    header, rows = prediction_table(_ladder())
    assert [r[0] for r in rows] == ["ideal", "b0.4", "c"]
    assert all(len(r) == len(header) for r in rows)
    json.dumps(rows, allow_nan=False)
    assert not any(isinstance(c, float) and math.isnan(c) for r in rows for c in r)


# -- one rung of each kind against what it must reduce to (MuJoCo; CI runs the slow tests) -----------------

def _rung_a(**kw):
    from snake_mj.mujoco_engine.prototype import PrototypeOptions

    return PrototypeOptions(free_chain=True, track=0.08, wheel_radius=0.02, **kw)


@pytest.mark.slow
@pytest.mark.parametrize("gait, omega", [("shifted-circle", 10.0), ("ellipse", 4.8)])
def test_rung_b_follows_the_coupled_hybrid_model(gait, omega):
    """Rung b at its largest height (centre of mass 0.4 l above the axle): MuJoCo's free chain and the hybrid model
    with normal forces coupled to the accelerations (robot.load, the zero-moment-point balance on equal springs)
    agree on each link's range of N_i / (m_i g) to 0.01 and on Delta d to 0.3 % (the engines' agreement on the
    ideal model). Fails if either engine's load transfer is wrong in size or sign."""
    from dataclasses import replace

    from analytic.gaits import preset_gait
    from analytic.poincare import periodic_fixed_point
    from analytic.robot import RobotParams
    from snake_mj.mujoco_engine.sim import periodic

    robot, g = RobotParams(), preset_gait(gait, omega)
    p = _rung_a(com_height=0.04)
    m = periodic(robot, g, prototype=p, max_periods=60)
    h = periodic_fixed_point(replace(robot, load=p.load_geometry()), g)
    assert m.converged and h.converged
    for mp, hp in zip(m.info["normal_force_ratio"], h.info["normal_force_ratio"]):
        assert mp == pytest.approx(hp, abs=0.01)
    swing = max(abs(x - 1) for pair in h.info["normal_force_ratio"] for x in pair)
    assert swing > 0.03  # the coupling is really exercised
    assert m.metrics.delta_d_over_l == pytest.approx(h.metrics.delta_d_over_l, rel=3e-3)


@pytest.mark.slow
def test_rung_c_and_d_reduce_to_rung_a():
    """Rungs c (wheel mass and spin inertia) and d (a servo of finite bandwidth w) are continuous relaxations of
    rung a (shifted circle, omega = 3.6): nearly massless wheels give rung a's Delta d to 1e-4; a servo's tracking
    lag is ~ 1/w, so Delta d's departure from rung a falls about threefold from w = 1000 to 3000 rad/s and is
    below 0.3 % at 3000. Fails if a relaxation changes the model beyond its own parameter."""
    from analytic.gaits import preset_gait
    from analytic.robot import RobotParams
    from snake_mj.mujoco_engine.sim import periodic

    robot, g = RobotParams(), preset_gait("shifted-circle", 3.6)

    def dd(**kw) -> float:
        res = periodic(robot, g, prototype=_rung_a(**kw))
        assert res.converged
        return res.metrics.delta_d_over_l

    a = dd()
    assert dd(wheel_mass=1e-6) == pytest.approx(a, rel=1e-4)
    dev = {w: dd(servo_bandwidth=w) - a for w in (1000.0, 3000.0)}
    assert 2.0 < dev[1000.0] / dev[3000.0] < 5.0
    assert abs(dev[3000.0]) < 3e-3 * a


@pytest.mark.slow
def test_snake_ladder_command_writes_and_resumes(tmp_path):
    """`snake ladder --gait ellipse --grid tiny`: every rung in ladder.json with its point (failures listed, never
    dropped), the figures; a rerun recomputes nothing (every sweep file unchanged)."""
    from snake_mj.cli.main import main

    out = tmp_path / "lad"
    argv = ["ladder", "--gait", "ellipse", "--grid", "tiny", "--out", str(out), "--jobs", "1", "--no-traces"]
    code = main(argv)
    lad = json.loads((out / "ladder.json").read_text())
    rungs = lad["gaits"]["ellipse"]["rungs"]
    assert set(rungs) == {"ideal", "a", "b0.2", "c", "d", "e"}
    assert code == (3 if lad["failed_points"] else 0)
    for e in rungs.values():
        assert len(e["points"]) == 1 and (e["points"][0]["converged"] or e["failed"])
    assert (out / "figures" / "ladder_ellipse.png").is_file()
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.csv")}
    assert main(argv) == code
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.csv")} == stamps


def test_slip_onset_from_the_omega_squared_law():
    """Below the slip onset the constraint forces scale as omega^2 (Appendix A): from a grid point without slip at
    omega_0 with friction usage u, the onset is omega_0 / sqrt(max u) when that lies in the bracket of the first
    slip; outside the bracket (the law broken) the bracket's middle is kept."""
    pts = _curve(peak=4.3, reversal=6.6, onset=3.7)
    pts[1]["friction_usage"] = [(3.0 / 3.4) ** 2, 0.2, 0.2]  # a no-slip point at 3.0 whose forces reach mu N at 3.4
    assert grid_frequencies(pts)["slip_onset"] == pytest.approx(3.4, abs=1e-12)
    pts[1]["friction_usage"] = [0.1, 0.1, 0.1]  # would say 9.5: outside (3, 4]
    assert grid_frequencies(pts)["slip_onset"] == 3.5


def test_friction_usage_scales_as_omega_squared_without_slip():
    """The hybrid model's friction usage max |lambda_i| / (mu_i N_i) of a gait that never slips grows exactly as
    omega^2 (Appendix A: the no-slip motion's accelerations are omega^2 times a function of the phase)."""
    from analytic.gaits import preset_gait
    from analytic.robot import RobotParams
    from snake_mj.studies.engines import run_periodic

    u = {w: run_periodic("analytic", RobotParams(), preset_gait("shifted-circle", w)).info["friction_usage"]
         for w in (1.0, 2.0)}
    assert max(u[2.0]) < 1.0
    for a, b in zip(u[1.0], u[2.0]):
        assert b == pytest.approx(4.0 * a, rel=1e-6)


def _ratio_rows(tmp_path, ratios: dict) -> tuple:
    """A ladder sweep CSV written by the store (signed): omega -> normal_force_ratio (None: no column value; a
    string: the point failed with that reason); its path and columns."""
    from snake_mj.studies.ladder import EXTRA_COLUMNS
    from snake_mj.studies.store import atomic_write_text, csv_text
    from snake_mj.studies.sweep import columns_for, result_row

    columns = columns_for(3) + EXTRA_COLUMNS
    rows = []
    for w, ratio in ratios.items():
        if isinstance(ratio, str):
            rows.append(result_row(w, None, ratio, extra=EXTRA_COLUMNS))
            continue
        res = {"delta_d_over_l": 0.5, "delta_theta": 0.03, "slip_percent": [10.0, 0.0, 0.0], "d_p_over_l": 0.4,
               "gamma": 0.2, "kappa": 0.06, "mean_speed": 0.03, "periods": 3, "converged": True, "wall_s": 0.1,
               "method": "transient", "normal_force_ratio": ratio, "friction_usage": [0.5, 0.4, 0.4]}
        rows.append(result_row(w, res, "", extra=EXTRA_COLUMNS))
    path = tmp_path / "r.csv"
    atomic_write_text(path, csv_text(rows, columns))
    return path, columns


def test_normal_force_range_skips_failed_rows(tmp_path):
    """A rung's N_i / (m_i g) range is the envelope over its converged points only: a failed row and a point
    without the column do not enter it."""
    from snake_mj.studies.ladder import _ratio_range

    path, columns = _ratio_rows(tmp_path, {2.0: [[0.9, 1.1], [0.95, 1.05], [0.9, 1.0]],
                                           3.0: [[0.8, 1.0], [0.99, 1.2], [0.9, 1.0]],
                                           4.0: "not converged: test", 5.0: None})
    assert _ratio_range(path, columns) == [[0.8, 1.1], [0.95, 1.2], [0.9, 1.0]]


def test_coupling_bullets_compare_the_engines_shifts_on_rung_b_only():
    """The coupled hybrid model is held against rung b (a raised centre of mass alone): each engine's Delta d shift
    from its own reference at the point of MuJoCo's largest shift, and the largest gap over the sweep; rung e
    (mostly the servo) is not compared."""
    from snake_mj.report.ladder_section import coupling_bullets

    lad = _ladder()
    g = lad["gaits"]["shifted-circle"]
    hyb = {"points": [dict(p, delta_d_over_l=1.05 * p["delta_d_over_l"]) for p in _curve(4.3, 6.6, 3.7)],
           "failed": []}
    hyb["frequencies"] = grid_frequencies(hyb["points"])
    hyb["shift"] = _shifts(hyb, g["hybrid"]["paper"])
    g["hybrid"]["b0.4"] = hyb
    g["hybrid"]["e"] = hyb
    g["rungs"]["e"] = g["rungs"]["b0.4"]
    text = coupling_bullets(lad)
    assert len(text) == 1 and "rung b0.4" in text[0]
    assert "MuJoCo's largest Delta d shift +10.0 %" in text[0] and "the coupled hybrid model's there +5.0 %" in text[0]
    assert "differ by at most 5.0 percentage points" in text[0]


def test_ladder_figure_holds_slip_like_with_like(monkeypatch, tmp_path):
    """The ladder's slip panels draw each engine's own slip % (docs/design.md, "Slip %: one meaning"): the hybrid
    model's exact slip_percent, not its count at the common floor (slip_percent_common); a MuJoCo wheel it cannot
    resolve (null) is a gap (NaN), never 0. The caption says so."""
    import snake_mj.report.ladder_section as ls
    from snake_mj.report.document import Document

    lad = _ladder(1.0)
    g = lad["gaits"]["shifted-circle"]
    hyb_pts = [dict(p, slip_percent=[s + 7.0 for s in p["slip_percent"]], slip_percent_common=list(p["slip_percent"]))
               for p in g["hybrid"]["paper"]["points"]]
    g["hybrid"] = {"paper": {"points": hyb_pts, "failed": []}}
    ideal_pts = g["rungs"]["ideal"]["points"]
    ideal_pts[0] = dict(ideal_pts[0], slip_percent=[None] + list(ideal_pts[0]["slip_percent"][1:]))
    figs = []
    monkeypatch.setattr(ls, "save", lambda fig, path: figs.append(fig) or Path(path))
    path = ls.ladder_figure(lad, "shifted-circle", tmp_path / "ladder.png")
    (fig,) = figs
    slip0, side = fig.axes[2], fig.axes[3]
    for ax, want in ((slip0, [p["slip_percent"][0] for p in hyb_pts]),
                     (side, [max(p["slip_percent"][1:]) for p in hyb_pts])):
        (hyb,) = [ln for ln in ax.get_lines() if ln.get_label() == "hybrid model"]
        assert list(hyb.get_ydata()) == want  # the old figure drew slip_percent_common: 7 points lower
    (ideal,) = [ln for ln in slip0.get_lines() if ln.get_label() == "MuJoCo ideal"]
    y = list(ideal.get_ydata())
    assert math.isnan(y[0]) and y[1:] == [p["slip_percent"][0] for p in ideal_pts[1:]]
    assert "each engine's own slip %" in fig._suptitle.get_text()
    import matplotlib.pyplot as plt

    plt.close(fig)
    doc = Document("t")
    ls.ladder_section(doc, lad, {"ladder_shifted-circle": path})
    cap = next(b[2] for b in doc.blocks if b[0] == "img")
    assert ls.SLIP_AS_MOTION in cap
