"""The longer-chains section's stick-set evidence (snake_mj.report.chains_section.chain_evidence): how much of the
period more than three wheels stick, per engine, at a few points of the N >= 4 plans. It runs as a job of the
report's cluster and is cached under what it depends on, so a rebuild does not run MuJoCo again."""

from __future__ import annotations

import json

import pytest

from snake_mj.report import chains_section
from snake_mj.studies.compare import CHAIN_PLANS
from snake_mj.studies.executor import shutdown


@pytest.mark.slow
def test_stick_fractions_pooled_equal_the_direct_runs_and_a_rebuild_reuses_them(tmp_path, monkeypatch):
    """On 2 worker processes the evidence equals _stick_fractions run here, point for point (the same deterministic
    runs); a second build reads stick_fractions.json and runs nothing (a run would raise); a changed plan (another
    robot) is not read from the old file."""
    chains = {n: None for n in CHAIN_PLANS}
    try:
        notes = chains_section.chain_evidence(tmp_path, chains, "tiny", 2)
    finally:
        shutdown()
    assert set(notes["stick"]) == {n for n in CHAIN_PLANS if n >= 4}
    for n, per in notes["stick"].items():
        for rec in per:
            assert "error" not in rec, rec
            plan = CHAIN_PLANS[n]
            assert chains_section._stick_fractions(plan.robot, plan.gait(rec["omega"])) == {
                "analytic": rec["analytic"], "mujoco": rec["mujoco"]}

    def no_run(*a, **k):
        raise AssertionError("the cached evidence was computed again")

    monkeypatch.setattr(chains_section, "_stick_fractions", no_run)
    assert chains_section.chain_evidence(tmp_path, chains, "tiny", 1)["stick"] == notes["stick"]
    cached = json.loads((tmp_path / "stick_fractions.json").read_text())
    assert [p[:2] for p in cached["key"]["points"]] == [[n, w] for n, per in notes["stick"].items() for w in
                                                         [r["omega"] for r in per]]
    monkeypatch.setattr(chains_section.StickFractions, "identities", staticmethod(lambda n, w: [{"other": 1}]))
    again = chains_section.chain_evidence(tmp_path, chains, "tiny", 1)["stick"]
    assert all("error" in r and "cached evidence was computed again" in r["error"] for per in again.values()
               for r in per)
