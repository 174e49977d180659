"""The comparison layer for chains of N links (snake_mj.studies.compare.compare_chain / compare_points):
both engines on a wave gait, resumable sweeps with identity, failed points kept with their reason, one slip
entry per wheel, and `snake compare --gait wave`."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

from analytic.robot import ChainParams
from snake_mj.studies.compare import CHAIN_PLANS, compare_chain, compare_points, summarize
from snake_mj.studies.engines import run_periodic
from snake_mj.studies.store import ResultsFileError


def test_chain_plans_cover_two_four_five_links_with_small_default_grids():
    """The report's plans: N = 2, 4, 5 on the wave gait with lag pi/2, omega 3 .. 6, a default grid of 4 to 6
    points (the report's time budget), a denser full grid, and a two-point tiny grid inside the range.
    Fails if a plan is missing, its grid grows, or its gait drives the wrong number of joints."""
    assert sorted(CHAIN_PLANS) == [2, 4, 5]
    for n, plan in CHAIN_PLANS.items():
        assert plan.n_links == n and plan.lag == pytest.approx(math.pi / 2)
        assert 4 <= len(plan.default) <= 6 and len(plan.full) > len(plan.default) and len(plan.tiny) == 2
        assert min(plan.full) == 3.0 and max(plan.full) == 6.0 and set(plan.tiny) <= set(plan.full)
        assert plan.gait(4.0).n_joints == n - 1
    with pytest.raises(ValueError, match="unknown grid"):
        CHAIN_PLANS[4].grid("huge")


def test_uniform_two_link_chain_does_not_move_which_is_why_n2_is_uneven():
    """The report's claim for N = 2: a uniform 2-chain on the plan's reciprocal one-joint gait has Delta d = 0
    and Delta theta = 0 in the hybrid model, while the plan's uneven chain moves by more than one link length
    per period. Fails if either changes."""
    plan = CHAIN_PLANS[2]
    uniform = run_periodic("analytic", ChainParams.uniform(2), plan.gait(6.0), method=plan.method)
    uneven = run_periodic("analytic", plan.robot, plan.gait(6.0), method=plan.method)
    assert uniform.converged and uneven.converged
    assert abs(uniform.metrics.delta_d_over_l) < 1e-9 and abs(uniform.metrics.delta_theta) < 1e-9
    assert uneven.metrics.delta_d_over_l > 1.0


def test_compare_chain_agrees_writes_json_and_resumes(tmp_path):
    """N = 4 at omega = 6 through both engines: one point with four slip entries per engine, Delta d within
    0.5 % (measured 0.04 %), Delta theta within 1e-6 rad, agreement.json written with the chain's robot and
    gait; a second run computes nothing (every point read back from the CSVs) and gives the same summary.
    Fails if a slip entry is dropped, the engines drift apart, or the sweep is not resumed."""
    res = compare_chain(CHAIN_PLANS[4], tmp_path, values=[6.0], jobs=1, progress=False)
    (p,) = res["points"]
    assert len(p["analytic"]["slip_percent"]) == len(p["mujoco"]["slip_percent"]) == 4
    assert len(p["difference"]["slip_percent"]) == 4
    assert abs(p["difference"]["delta_d_rel"]) < 5e-3 and abs(p["difference"]["delta_theta"]) < 1e-6
    s = res["summary"]
    assert (s["points"], s["compared"], s["failed"], s["n_links"]) == (1, 1, 0, 4)
    disk = json.loads((tmp_path / "agreement.json").read_text())
    assert disk["gait"] == {"kind": "wave", "beta": 0.8, "lag": math.pi / 2} and len(disk["robot"]["links"]) == 4
    mtimes = {f: (tmp_path / f).stat().st_mtime_ns for f in ("analytic.csv", "mujoco.csv")}
    again = compare_chain(CHAIN_PLANS[4], tmp_path, values=[6.0], jobs=1, progress=False)
    assert again["summary"] == s
    assert {f: (tmp_path / f).stat().st_mtime_ns for f in mtimes} == mtimes


def test_compare_chain_refuses_another_plans_files(tmp_path):
    """The sweep files carry their identity: rerunning into the same directory with another amplitude is
    refused, naming what differs, instead of mixing two gaits' points. Fails if the files are reused."""
    compare_chain(CHAIN_PLANS[4], tmp_path, values=[6.0], jobs=1, progress=False)
    with pytest.raises(ResultsFileError):
        compare_chain(replace(CHAIN_PLANS[4], beta=0.7), tmp_path, values=[6.0], jobs=1, progress=False)


@dataclass(frozen=True)
class _Fake:
    """An engine stand-in over a 5-chain: fails at omega = 5 (raises) and at omega = 6 (does not converge)."""

    engine: str
    robot: ChainParams = ChainParams.uniform(5)

    def __call__(self, w: float) -> dict:
        if w == 5.0 and self.engine == "mujoco":
            raise RuntimeError("simulation blew up at t = 0.1")
        return {"delta_d_over_l": 2.0 + (0.01 if self.engine == "mujoco" else 0.0), "delta_theta": 0.0,
                "slip_percent": [10.0 * i + (1.0 if self.engine == "mujoco" else 0.0) for i in range(5)],
                "d_p_over_l": 2.0, "gamma": None, "kappa": None, "mean_speed": 0.1, "periods": 3,
                "converged": not (w == 6.0 and self.engine == "analytic"), "reason": "no fixed point",
                "wall_s": 0.0}


def test_failed_points_are_kept_with_their_reason(tmp_path):
    """A point that raises in one engine and one that does not converge in the other stay in the comparison
    in grid order, each with the reason in its difference; the summary counts them as failed and takes its
    agreement numbers from the good point only (Delta d 0.5 %, slip 1 point on all 5 wheels). Fails if a
    failed point is dropped, loses its reason, or leaks into the agreement numbers."""
    points, _ = compare_points({"analytic": _Fake("analytic"), "mujoco": _Fake("mujoco")}, [4.0, 5.0, 6.0],
                               tmp_path, jobs=1, progress=False)
    assert [p["omega"] for p in points] == [4.0, 5.0, 6.0]
    assert "error" not in points[0]["difference"]
    assert "simulation blew up" in points[1]["difference"]["error"]
    assert "not converged: no fixed point" in points[2]["difference"]["error"]
    s = summarize(points, None)
    assert (s["points"], s["compared"], s["failed"]) == (3, 1, 2)
    assert s["delta_d_rel_max"] == pytest.approx(0.005) and s["slip_percent_abs_max"] == pytest.approx(1.0)
    assert points[0]["difference"]["slip_percent"] == pytest.approx([1.0] * 5)


def test_cli_compare_wave(tmp_path):
    """`snake compare --gait wave --links 4 --omega-min 6 --omega-max 6` exits 0 and prints the summary of one
    compared point; --links 4 with a three-link preset, or --beta with one, exits 2 naming the option.
    Fails if the command is missing or accepts a gait that cannot drive the chain."""
    run = [sys.executable, "-m", "snake_mj.cli.main", "compare", "--jobs", "1", "--out", str(tmp_path / "c")]
    p = subprocess.run(run + ["--gait", "wave", "--links", "4", "--omega-min", "6", "--omega-max", "6"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert (s["points"], s["failed"], s["n_links"]) == (1, 0, 4)
    bad = subprocess.run(run + ["--gait", "ellipse", "--links", "4"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--gait wave" in bad.stderr
    bad = subprocess.run(run + ["--gait", "ellipse", "--beta", "0.3"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--beta" in bad.stderr


def test_relative_difference_is_undefined_where_the_hybrid_model_does_not_move():
    """A uniform two-link chain does not move in the hybrid model (Delta d ~ 1e-12 l by symmetry): MuJoCo's relative
    difference from it was 1.8e10. It is null there (below DELTA_D_REL_FLOOR), the summary then has no relative
    figures but keeps the absolute one, and the chains prose says so instead of quoting a ratio."""
    from snake_mj.report.chains_section import chain_section
    from snake_mj.report.document import Document
    from snake_mj.studies.compare import difference, summarize

    side = {"delta_d_over_l": 1e-12, "delta_theta": 0.0, "d_p_over_l": 1e-12, "slip_percent": [1.0, 0.0],
            "error": ""}
    d = difference(side, dict(side, delta_d_over_l=2e-5, d_p_over_l=2e-5))
    assert d["delta_d_rel"] is None and d["delta_d_over_l"] == pytest.approx(2e-5)
    moving = difference(dict(side, delta_d_over_l=1.0), dict(side, delta_d_over_l=1.01))
    assert moving["delta_d_rel"] == pytest.approx(0.01)
    pts = [{"omega": 3.0, "analytic": side, "mujoco": side, "difference": d}]
    s = summarize(pts, None)
    assert "delta_d_rel_max" not in s and s["delta_d_abs_max"] == pytest.approx(2e-5)
    chain = {"chain": "N2", "n_links": 2, "param": "omega", "gait": {"kind": "wave", "beta": 0.8, "lag": 1.57},
             "analytic_method": "fp",
             "points": pts, "summary": dict(s, n_links=2)}
    doc = Document("t")
    chain_section(doc, {2: chain}, {"stick": {}}, Path("f.png"), None)
    text = " ".join(str(b) for b in doc.blocks)
    assert "Delta d is zero in the hybrid model at every omega; MuJoCo's differs by at most 2.00e-05 l" in text
