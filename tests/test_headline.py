"""The report's headline (issue 20, item 2): a one-sentence verdict, then every compared sweep - the paper's
gaits, the circle gait and the chains - worst agreement first, each number from the studies passed in."""

from snake_mj.report.document import Document
from snake_mj.report.headline_section import headline_rows, headline_section, summary_section, verdict_sentence


def _summary(rel_max, rel_med=0.001, slip=0.1, rev=None, points=5, failed=0):
    return {"summary": {"points": points, "failed": failed, "delta_d_rel_max": rel_max,
                        "delta_d_rel_median": rel_med, "slip_percent_abs_max": slip,
                        "frequency_difference": {"reversal": rev}}}


CMPS = {"shifted-circle": _summary(0.0023, rev=-0.0004), "ellipse": _summary(0.0007)}
CHAINS = {4: _summary(0.0004), 5: _summary(0.0003, failed=1)}
CIRCLE = {"mujoco_match": [{"omega": 3.0, "delta_d_rel": -0.0001, "slip_diff": [0.0, 0.0, 0.0]},
                           {"omega": 6.0, "delta_d_rel": -0.0166, "slip_diff": [2.6, -0.1, 0.0]},
                           {"omega": 9.0, "error": "boom"}]}
ARBITER = {"cases": [{"verdict": "the hybrid model is right: ..."}, {"verdict": "the hybrid model is right: ..."},
                     {"verdict": "undecided: the time stepper did not converge"}]}


def test_rows_are_every_sweep_worst_first_with_the_circle_gait_and_the_chains():
    """The circle gait's -1.66 % (the report's worst case) heads the table; chains and paper gaits follow by their
    worst |Delta d| difference; the circle row counts its failed MuJoCo point."""
    rows = headline_rows(dict(CMPS, still={"summary": {"points": 3, "failed": 3}}), CHAINS, CIRCLE)
    assert [r.sweep for r in rows] == ["circle gait (the circle study)", "shifted-circle", "ellipse",
                                       "wave, N = 4 (longer chains)", "wave, N = 5 (longer chains)", "still"]
    circle = rows[0]
    assert circle.points == 3 and circle.failed == 1 and abs(circle.delta_d_rel_max - 0.0166) < 1e-12
    assert circle.slip_abs_max == 2.6 and rows[1].reversal_difference == -0.0004


def test_verdict_sentence_names_the_worst_case_and_the_arbiters_count():
    """The sentence is written from the rows and the arbiter's verdicts: worst 1.66 % (the circle gait), the
    compared points (3 + 5 + 5 + 5 + 4 = 22 - 1 failed circle point), and 2 of 3 cases for the hybrid model."""
    s = verdict_sentence(headline_rows(CMPS, CHAINS, CIRCLE), ARBITER)
    assert "within 1.66 % of the hybrid model's (the worst: circle gait" in s
    assert "Over 21 compared points in 5 sweeps" in s
    assert "sides with the hybrid model in 2 of 3 cases (1 undecided)" in s
    assert verdict_sentence([], None) == "No sweep could be compared in this run."


def test_summary_puts_the_verdict_first_and_the_headline_section_the_table(tmp_path):
    """In the document the bold verdict comes right under the summary's heading, before what the paper got wrong
    (issue 29: a one-screen summary up front); the headline section below holds the table of every sweep."""
    doc = Document("t")
    fig = tmp_path / "f.png"
    fig.write_bytes(b"")
    rows = headline_rows(CMPS, CHAINS, CIRCLE)
    summary_section(doc, rows, None, [{"quantity": "q", "paper": "1", "ours": 2.0, "status": "differs",
                                       "note": "why"}])
    headline_section(doc, rows, fig)
    md = doc.markdown(tmp_path)
    summ = md.index("## Summary")
    assert md[summ:].split("\n\n")[1].startswith("**Over 21 compared points")
    assert md.index("**Over 21") < md.index("What the paper got wrong") < md.index("- **q**: the paper says 1; ours 2")
    head = md.index("## Headline agreement")
    assert summ < head < md.index("| sweep |") < md.index("| circle gait (the circle study) |")
