"""Report prose from numbers (torque input, smooth friction): every sentence follows the run's fields, including
the cases where a run does not cross the singularity or a convergence rate cannot be fitted."""

from __future__ import annotations

from snake_mj.report.document import Document
from snake_mj.report.smooth_section import smooth_paragraph
from snake_mj.report.torque_section import torque_section


def _engine(t_s, bounded=True):
    return {"t_singular": t_s, "bounded": bounded, "max_qdot": 3.0, "max_abs_lambda": 0.05,
            "slip_percent": [100.0, 0.0, 0.0]}


def test_torque_prose_follows_each_engines_run():
    """A run that never reaches phi1 = phi2 is said so (not 'reaches'), one with NaN speeds is UNBOUNDED, and the
    no-slip verdict quotes the run's own force ratios."""
    st = {"mu_no_slip": 10.0, "runs": {
        "paper mu": {"t_singular": {"analytic": 0.3, "mujoco": None}, "mu": [0.2, 0.2, 0.2], "agreement": None,
                     "t_end": 0.8, "figure": "x.png",
                     "engines": {"analytic": _engine(0.3), "mujoco": _engine(None, bounded=False)},
                     "no_slip": {"coulomb_ratio": [3.61, 2.3, 2.3], "mu_needed": [0.722, 0.46, 0.46], "holds": False,
                                 "first_violation_t": 0.0}}}}
    doc = Document("t")
    torque_section(doc, st)
    text = " ".join(str(b) for b in doc.blocks)
    assert "MuJoCo (motors instead of servos) does not reach phi1 = phi2 within 0.8 s" in text
    assert "the torque-input hybrid model reaches phi1 = phi2 at 0.3 s with bounded" in text
    assert "max |lambda_i| / (mu_i N_i) = 361, 230, 230 % along" in text and "mu >= 0.722" in text


def test_the_report_says_its_units_once_and_prints_fractions_in_percent(tmp_path):
    """Issue 20, item 6 ("fractions in JSON but percentages in the report"): the report states the convention in one
    sentence, and the sections that printed a JSON fraction as it stands now print it in %:
    the torque table's t_singular relative difference (1.182e-05 before, beside %-columns), Appendix C's friction
    usage (3.61 before, where the circle section printed the same max |lambda_i| / (mu_i N_i) as 89.4 %), the
    arbiter's verdict floor (from its constant, not '1e-5 relative'), a wheel's spin inertia as a share of a link's
    mass (2.4e-05 before)."""
    from analytic.robot import RobotParams
    from snake_mj.report.comparison_section import _spin_inertia_ratio
    from snake_mj.report.headline_section import UNITS_SENTENCE
    from snake_mj.studies.arbiter import AGREE_REL_FLOOR

    # said once, at the report's top (build._write_doc; tests/test_report_build.py counts it in the built report)
    assert "fractions in the JSON and printed in % in this report" in UNITS_SENTENCE
    st = {"mu_no_slip": 10.0, "runs": {
        "paper mu": {"t_singular": {"analytic": 0.4925, "mujoco": 0.4922}, "mu": [0.2] * 3,
                    "agreement": 5.811e-4, "t_end": 0.8, "figure": "x.png",
                    "engines": {"analytic": _engine(0.4925), "mujoco": _engine(0.4922)},
                    "no_slip": {"coulomb_ratio": [0.8945, 0.9712, 0.9712], "mu_needed": [8.9, 9.7, 9.7],
                                "holds": True, "first_violation_t": None}}}}
    doc = Document("t")
    torque_section(doc, st)
    header, rows = next(b[1:] for b in doc.blocks if b[0] == "table")
    k = header.index("t_singular rel. difference [%]")
    assert rows[0][k] == 100 * 5.811e-4
    st["runs"]["paper mu"]["no_slip"].update(holds=False, first_violation_t=0.1)
    doc = Document("t")
    torque_section(doc, st)
    assert "max |lambda_i| / (mu_i N_i) = 89, 97, 97 % along its own run" in " ".join(map(str, doc.blocks))
    from snake_mj.report.arbiter_section import RULE

    text = RULE  # the verdicts' rule, said once (in the summary, above the verdicts table)
    assert f"(at least {100 * AGREE_REL_FLOOR:g} %)" in text and "1e-5 relative" not in text
    assert _spin_inertia_ratio(RobotParams()).endswith(" %")


def test_smooth_paragraph_without_a_rate():
    """A case with no slip in either engine has slip errors of 0, so no slip-% rate: the paragraph says so instead
    of failing on None."""
    pts = [{"slip_velocity": v, "delta_d_over_l": 1.0 + v, "rel_error": v, "slip_error": 0.0, "converged": True}
           for v in (1e-3, 1e-4)]
    study = {"law": "coulomb", "full": False, "notes": [], "wall_s": 1.0, "cases": [
        {"gait": "g", "omega": 2.0, "hybrid_delta_d_over_l": 1.0, "points": pts, "rate": 1.0, "slip_rate": None,
         "vs_at_1pct": None, "vs_at_1pct_extrapolated": False}]}
    text = smooth_paragraph(study)
    assert "slip % error ~ (no rate: fewer than two non-zero errors)" in text and "error ~ v_s^1.00" in text


def test_a_torque_run_whose_links_pass_through_each_other_is_flagged():
    """Issue 20, item 4: a run whose joint angle reaches pi (a link folded through its neighbour, which no engine
    models) is flagged in its JSON (physical False, with the angle and the time) and in the report's table and
    prose; a run that stays below pi is not."""
    import numpy as np

    from analytic.torque_hybrid import TorqueTrajectory
    from snake_mj.studies.torque import physical_range

    t = np.linspace(0.0, 0.8, 9)
    q = np.zeros((9, 5))
    q[:, 3] = np.linspace(0.8, 5.2, 9)  # phi1 runs past pi between the samples at t = 0.4 (3.0) and 0.5 (3.55)
    z = np.zeros((9, 3))
    tr = TorqueTrajectory(t, q, q.copy(), z, z, z.astype(bool), z, np.zeros((9, 2)), np.full(3, 0.2), None, None,
                          "analytic")
    flag = physical_range(tr)
    assert not flag["physical"] and flag["max_abs_phi"][0] == 5.2 and "t = 0.5 s" in flag["validity"]
    q[:, 3] = 0.5
    assert physical_range(tr)["physical"] and physical_range(tr)["validity"] is None
    st = {"mu_no_slip": 10.0, "runs": {
        "paper mu": {"t_singular": {"analytic": None, "mujoco": None}, "mu": [0.2] * 3, "agreement": None,
                     "t_end": 0.8, "figure": "x.png",
                     "engines": {"analytic": dict(_engine(None), **flag),
                                 "mujoco": dict(_engine(None), physical=True, max_abs_phi=[1.0, 1.0])}}}}
    doc = Document("t")
    torque_section(doc, st)
    text = " ".join(str(b) for b in doc.blocks)
    assert "hybrid model: NO (max |phi| 5.20 rad > pi); MuJoCo: yes" in text
    assert "**Outside the model's physical range**" in text and "|phi_1| reaches 5.20 rad" in text


def test_a_quantity_zero_by_symmetry_is_stated_not_plotted(tmp_path):
    """Issue 20, item 5: the ellipse's Delta theta (and kappa) is zero by the gait's symmetry; the hybrid model
    gives ~1e-14 round-off there, which a plot would show as a curve with MuJoCo's 1e-6 as outliers. Such a curve
    is recognised (below 1e-8) and its panel states the zero; a real turn (the shifted circle's 0.03 rad) is not."""
    from snake_mj.report.comparison_section import _zero_by_symmetry, overlay_figure

    sym = [{"omega": w, "delta_theta": 1e-14 * w, "kappa": -2e-15, "error": ""} for w in (3.0, 4.0, 5.0)]
    assert _zero_by_symmetry(sym, "delta_theta") and _zero_by_symmetry(sym, "kappa")
    assert not _zero_by_symmetry([dict(r, delta_theta=0.03) for r in sym], "delta_theta")
    assert not _zero_by_symmetry([{"omega": 1.0, "delta_theta": None}], "delta_theta")  # nothing measured
    side = {"delta_d_over_l": 4.6, "mean_speed": 0.3, "d_p_over_l": -4.6, "delta_theta": 1e-14, "kappa": 1e-15,
            "slip_percent": [60.0, 50.0, 50.0], "slip_percent_common": [58.0, 49.0, 49.0], "error": ""}
    cmp = {"param": "omega", "gait": "ellipse", "frequencies": None,
           "points": [{"omega": w, "analytic": side, "mujoco": dict(side, delta_theta=2e-6)} for w in (4.0, 4.8)]}
    import snake_mj.report.comparison_section as cs

    figs = []
    real_save = cs.save

    def keep(fig, p):  # the figure as drawn, before it is written and closed
        figs.append([(len(ax.lines), [t.get_text() for t in ax.texts]) for ax in fig.axes])
        return real_save(fig, p)

    cs.save = keep
    try:
        path = overlay_figure(cmp, [dict(r, **{k: v for k, v in side.items() if k not in r}) for r in sym],
                              tmp_path / "ellipse.png")
    finally:
        cs.save = real_save
    assert path.is_file() and path.stat().st_size > 1000
    panels = figs[0]  # slip, Delta d, mean speed, kappa, d_p, Delta theta
    for k in (3, 5):  # kappa and Delta theta: a statement, no curve
        assert panels[k][0] == 0 and any("by the gait's symmetry" in t for t in panels[k][1]), panels[k]
    assert panels[1][0] >= 2 and not panels[1][1]  # Delta d: the hybrid curve and MuJoCo's points


def test_report_stage_lines_say_time_spent_and_left():
    """Issue 20, item 7: after the first stage each of the report's stage lines says how long it has run and about
    how long is left, from the stages done against their measured shares; the first line (nothing measured yet)
    says neither."""
    from snake_mj.report.build import STAGE_SHARE, stage_line

    assert stage_line(1, "paper", {}) == "[1/6] paper"
    assert abs(sum(STAGE_SHARE.values()) - 1.0) < 1e-9
    line = stage_line(3, "chains", {"paper": 30.0, "compare": 90.0})  # 120 s for these two stages' share
    share = STAGE_SHARE["paper"] + STAGE_SHARE["compare"]
    left = 120.0 * (1 - share) / share
    assert line == f"[3/6] chains (2.0 min so far, about {left / 60:.1f} min left)"
