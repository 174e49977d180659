"""One value per quantity: the findings that README.md and the docs print are generated from a report's data
(scripts/write_findings.py, docs/findings.json) and checked against the engines here.

What is checked, and how:
- every generated block in README.md, docs/index.md, docs/findings.md and docs/performance.md is exactly what
  docs/findings.json renders to (a number edited by hand, or a source changed without rewriting the pages, fails);
- the source is a default-grid report of a commit without local changes;
- the paper table's rows are recomputed by the hybrid model in this run (the rows that do not depend on the
  report's sweep grid, from a coarse reproduction) and must print the same digits;
- the headline's rows of the ellipse and the shifted circle are recomputed at the default grid, both engines
  (slow), and must print the same digits;
- extracting from a real report (the tiny one every run builds) gives a source that renders.
Not recomputed here: the headline rows of the amplitude sweeps, the chains and the circle gait (the MuJoCo points
at omega = 0.3 rad/s alone take minutes); they are the default report's, with its commit in the source.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("write_findings", ROOT / "scripts" / "write_findings.py")
wf = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(wf)


def source() -> dict:
    return json.loads(wf.SOURCE.read_text())


def test_pages_hold_what_the_source_renders():
    """Each page's generated blocks are exactly what docs/findings.json renders to, and none is empty."""
    assert wf.write_pages(source(), check=True) == []
    for rel, names in wf.PAGES.items():
        blocks = wf.blocks_of((ROOT / rel).read_text())
        assert set(names) <= set(blocks), rel
        assert all(blocks[n].strip() for n in names), rel


def test_a_hand_edit_is_caught(tmp_path, monkeypatch):
    """--check fails when a printed number differs from the source (the check can fail)."""
    src = source()
    src["paper"][1]["ours"] = src["paper"][1]["ours"] + 0.01
    assert wf.write_pages(src, check=True) != []


def test_source_is_a_default_report():
    """The findings come from a default-grid report of a committed state, with its identity recorded."""
    src = source()
    rep, tm = src["report"], src["timing"]
    assert rep["grid"] == "default" and not rep["dirty"] and rep["commit"] and rep["built"] and rep["machine"]
    assert tm["grid"] == "default" and not tm["dirty"] and tm["wall_s"] > 0 and tm["load"]


def _printed(v) -> str:
    return wf._num(v)


@pytest.fixture(scope="module")
def coarse_paper(tmp_path_factory):
    """The paper table reproduced here with a coarse sweep (its characteristic frequencies are root-found on the
    engine, not read off the grid)."""
    from snake_mj.paper.reproduce import reproduce

    return reproduce(tmp_path_factory.mktemp("paper"), jobs=1, step=1.0)


@pytest.mark.slow
def test_paper_rows_recomputed(coarse_paper):
    """Every row of the findings' paper table prints the same digits as the hybrid model gives in this run."""
    mine = {r["quantity"]: r for r in coarse_paper["rows"]}
    rows = source()["paper"]
    assert len(rows) == len(mine)
    for r in rows:
        m = mine[r["quantity"]]
        assert (m["paper"], m["status"]) == (r["paper"], r["status"]), r["quantity"]
        for k in ("ours", "ours_g10"):
            if r[k] is not None and abs(r[k]) < 1e-8:  # a zero by symmetry, at round-off: its digits are noise
                assert m[k] is not None and abs(m[k]) < 1e-8, (r["quantity"], k, m[k])
            else:
                assert _printed(m[k]) == _printed(r[k]), (r["quantity"], k, m[k], r[k])


def _headline_row(name: str) -> dict:
    return next(r for r in source()["headline"]["rows"] if r["sweep"] == name)


@pytest.mark.slow
@pytest.mark.parametrize("gait", ["ellipse", "shifted-circle"])
def test_headline_rows_recomputed(gait, tmp_path):
    """The headline's row of this sweep, recomputed at the default grid in both engines, prints the same digits."""
    from snake_mj.report.headline_section import headline_rows
    from snake_mj.studies.compare import compare

    res = compare(gait, tmp_path, grid="default", jobs=2, progress=False)
    row = headline_rows({gait: res}, {}, None)[0].cells()
    keys = ("sweep", "points", "failed", "delta_d_rel_max", "delta_d_rel_median", "slip_abs_max",
            "reversal_difference")
    want = _headline_row(gait)
    assert [_printed(v) for v in row] == [_printed(want[k]) for k in keys]


def test_extract_from_a_real_report(tiny_report):
    """scripts/write_findings.py reads a real report (the tiny one): every block renders from what it extracts."""
    out, _, _ = tiny_report
    src = wf.extract(out)
    assert src["report"]["grid"] == "tiny"
    assert len(src["paper"]) == len(source()["paper"])
    assert {r["sweep"] for r in src["headline"]["rows"]} == {r["sweep"] for r in source()["headline"]["rows"]}
    blocks = wf.render(src | {"timing": wf.timing(out)})
    assert set(blocks) == {"headline", "paper", "timing"} and all(blocks.values())
