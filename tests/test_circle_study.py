"""The circle study (snake_mj.studies.circle) and the report's section "The circle gait" (snake_mj.report.
circle_section): the prose states the study's numbers (from a synthetic study, so a frozen number fails), the
branch bookkeeping (which orbit `snake periodic` and MuJoCo pick), the study on the tiny grid with its resume,
and the single-orbit check of the other gaits. Each test names the physics or contract it checks."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from analytic.gaits import preset_gait
from analytic.robot import RobotParams
from snake_mj.report.circle_section import bifurcation_figure, circle_section
from snake_mj.report.document import Document
from snake_mj.studies.circle import _match_mujoco, same_orbit


def _pt(w, dd, slip, floquet=None, err="", periods=3):
    return {"omega": w, "delta_d_over_l": dd, "delta_theta": 0.0, "slip_percent": list(slip), "converged": not err,
            "error": err, "floquet": floquet, "stable": True, "periods": periods, "friction_usage": None}


def _orbit(w, dd, slip, branch, basin, floquet=(0.5, 0.0, 0.0), symmetric=True):
    return {"omega": w, "delta_d_over_l": dd, "delta_theta": 0.0, "slip_percent": list(slip), "floquet": list(floquet),
            "stable": max(abs(x) for x in floquet) < 1, "branch": branch, "basin": basin, "symmetric": symmetric,
            "section_state": [0.1, 0.0, 0.0], "section_mode": [1, 1, 0], "converged": True}


def synthetic_study() -> dict:
    """A made-up study with an off-branch orbit at omega = 7 that continuation follows down until it fails, a
    MuJoCo point near that orbit (not the periodic one) and a failed hybrid point."""
    hybrid = [_pt(1.0, 5.2, (0, 0, 0), [0.0, 0.0, 0.0]), _pt(3.0, 5.2, (0, 0, 0), [0.0, 0.0, 0.0]),
              _pt(6.0, 4.0, (30.0, 90.0, 5.0), [0.7312, 0.0, 0.0]),
              _pt(7.0, 3.3, (80.0, 100.0, 30.0), [[0.01, 0.02], [0.01, -0.02], 0.0]),
              _pt(8.0, 2.5, (100.0, 100.0, 20.0), [0.3, 0.1, 0.0]), _pt(9.0, None, (0, 0, 0), None, err="boom 9")]
    hybrid[5]["converged"] = False
    mujoco = [_pt(3.0, 5.19, (4.25, 0, 0), periods=4), _pt(7.0, 3.62, (80.5, 100.0, 31.0), periods=41)]
    searches = [{"gait": "circle", "omega": 7.0, "starts": 6, "seed": 0, "unresolved": ["HybridSimulationError: x"],
                 "symmetric_gait": True, "wall_s": 0.1,
                 "orbits": [_orbit(7.0, 3.3, (80.0, 100.0, 30.0), "periodic", 4 / 6),
                            _orbit(7.0, 3.6, (70.0, 100.0, 40.0), "start-1", 1 / 6, symmetric=False)]}]
    cont = {"passes": [{"name": "up", "from_omega": 1.0, "off_periodic": [],
                        "steps": [dict(_pt(w, 1.0, (0, 0, 0)), on_periodic=True) for w in (3.0, 6.0, 7.0, 8.0)],
                        "failed": []}],
            "other_orbits": [{"omega": 7.0, "branch": "start-1", "delta_d_over_l": 3.6,
                              "up": [dict(_pt(8.0, 2.5, (100.0, 100.0, 20.0)), on_periodic=True)],
                              "down": [dict(_pt(6.0, 3.9, (1, 2, 3)), on_periodic=False),
                                       {"omega": 3.0, "converged": False, "reason": "no consistent mode",
                                        "on_periodic": False}]}]}
    others = [{"gait": "ellipse", "omega": 4.8, "starts": 5, "unresolved": [], "symmetric_gait": True,
               "orbits": [_orbit(4.8, 4.604446, (64.9, 55.5, 56.4), "periodic", 1.0)]}]
    onset = {"omega": 5.5823553, "from_omega": 3.0, "friction_usage": [0.3, 0.2887, 0.2887], "wheels": [1, 2],
             "confirmed": True, "check": {"below": {"omega": 5.577, "converged": True, "slip_percent": [0, 0, 0]},
                                          "above": {"omega": 5.588, "converged": True,
                                                    "slip_percent": [0, 10.17, 9.22]}}}
    st = {"grid": "tiny", "hybrid": hybrid, "mujoco": mujoco, "onset": onset, "searches": searches, "others": others,
          "continuation": cont, "failed": [{"engine": "analytic", "omega": 9.0, "reason": "boom 9"}],
          "computed": 3, "wall_s": 1.25}
    st["mujoco_match"] = _match_mujoco(mujoco, {round(p["omega"], 9): p for p in hybrid}, searches)
    return st


def test_mujoco_is_matched_to_the_nearest_orbit_not_always_the_periodic_branch():
    """Which orbit an engine picks: where the search found two orbits, MuJoCo's run is attributed to the one
    whose Delta d is nearest (here the off-branch orbit start-1), with the relative gap to it; elsewhere to the
    periodic branch of the sweep."""
    st = synthetic_study()
    m3, m7 = st["mujoco_match"]
    assert m3["branch"] == "periodic" and m3["candidates"] == 1
    assert m3["delta_d_rel"] == pytest.approx((5.19 - 5.2) / 5.2)
    assert m7["branch"] == "start-1" and m7["candidates"] == 2
    assert m7["delta_d_rel"] == pytest.approx((3.62 - 3.6) / 3.6)


def test_same_orbit_separates_orbits_by_their_metrics():
    """Two orbits at one omega are one when Delta d, Delta theta and slip % agree (to 1e-6, 1e-3 points)."""
    a = _orbit(7.0, 3.3, (80.0, 100.0, 30.0), "periodic", 1.0)
    assert same_orbit(a, dict(a, delta_d_over_l=3.3 + 1e-8))
    assert not same_orbit(a, dict(a, delta_d_over_l=3.3 + 1e-4))
    assert not same_orbit(a, dict(a, slip_percent=[80.0, 100.0, 30.1]))
    assert not same_orbit(a, dict(a, delta_d_over_l=None))


def test_section_prose_is_the_studys_numbers(tmp_path):
    """The section states the synthetic study's numbers as formatted (onset, its check, the no-slip Delta d,
    the largest multiplier and where, the orbits of the search with basins, the continuation's fate, MuJoCo's
    branch and gap, the other gait's single orbit, the failure with its reason): a number typed in by hand,
    or an orbit or failure left out, fails."""
    st = synthetic_study()
    fig = bifurcation_figure(st, tmp_path / "fig.png")
    assert fig.is_file() and fig.stat().st_size > 10_000
    doc = Document("t")
    circle_section(doc, st, fig)
    md = doc.markdown(tmp_path)
    assert "## The circle gait" in md and "fig.png" in md
    assert "omega* = 5.5824 rad/s, from the no-slip point omega = 3" in md
    assert "30.0 / 28.9 / 28.9 %" in md and "wheels 1 and 2 reach" in md and "(confirmed)" in md
    assert "Delta d / l = 5.2000000000" in md and "No slip** at 2 frequencies (1 .. 3 rad/s)" in md
    assert "6 frequencies 1 .. 9 rad/s): 5 converged; 1 did not: omega = 9: boom 9" in md
    assert "the largest |mu| is 0.7312 (omega = 6)" in md and "complex pairs at omega = 7" in md
    assert "1 orbit(s) besides the periodic branch" in md
    assert "omega = 7: 2 orbit(s) from 6 starts" in md and "start-1: Delta d / l = 3.600000, basin 17 %" in md
    assert "not S-symmetric" in md and "1 start(s) unresolved" in md
    assert ("orbit start-1 of omega = 7 (Delta d / l = 3.600000) followed up: joins the periodic branch at "
            "omega = 8") in md
    assert "followed down: ends at omega = 3 (no consistent mode)" in md
    assert "every one the periodic branch (no fold, no hysteresis)" in md
    assert "picks 'periodic' / 'start-1'" in md
    assert f"at most {100 * (3.62 - 3.6) / 3.6:.2f} %" in md or f"at most {100 * 0.01 / 5.2:.2f} %" in md
    assert "MuJoCo's wheels slip for up to 4.2 % of the period (omega = 3" in md
    assert "at omega = 7 (41 periods)" in md
    assert "**ellipse, omega = 4.8** (5 starts): a single orbit (confirmed)" in md
    assert "Points that failed or did not converge: 1 (analytic omega = 9: boom 9)" in md


def test_periodic_json_says_which_branch():
    """`snake periodic --json` of the analytic engine carries "branch": "periodic" (the orbit reached from the
    paper's initial condition, both methods); a fixed point started from another section state is "start";
    MuJoCo's dict has no such key."""
    from analytic.poincare import periodic_fixed_point
    from snake_mj.cli.main import main

    g = preset_gait("circle", 2.0)
    fp = periodic_fixed_point(RobotParams(), g)
    assert fp.as_json()["branch"] == "periodic"
    xi = np.array(fp.info["section_state"])
    other = periodic_fixed_point(RobotParams(), g, xi0=xi, mode0=tuple(fp.info["section_mode"]))
    assert other.as_json()["branch"] == "start"
    from snake_mj.studies.engines import periodic_json

    assert periodic_json("analytic", RobotParams(), g, method="transient")["branch"] == "periodic"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["periodic", "--gait", "circle", "--omega", "2", "--json"]) == 0
    assert json.loads(buf.getvalue())["branch"] == "periodic"


@pytest.mark.slow
def test_circle_study_on_the_tiny_grid_resumes_and_confirms_one_orbit(tmp_path):
    """The study on the tiny grid: every point converges in both engines; the slip onset from the no-slip point
    by the omega^2 law is 5.5823 rad/s (Appendix A) and is confirmed by the runs beside it; every search finds
    one S-symmetric orbit (the periodic branch, basin 1) at the circle and at the ellipse; both continuation
    passes stay on the periodic branch; MuJoCo's run is attributed to the periodic branch, Delta d within 0.5 %
    (measured: 0.06 % at 2 rad/s, 0.41 % at 10, a point tests/test_circle_gait.py's 0.3 % does not cover). A
    rerun recomputes nothing: no search is redone and the sweep files are not rewritten."""
    from snake_mj.studies.circle import circle_study

    out = tmp_path / "circle"
    st = circle_study(out, grid="tiny", jobs=1, progress=False)
    assert st["failed"] == []
    assert st["onset"]["omega"] == pytest.approx(5.5823, abs=1e-3) and st["onset"]["confirmed"]
    assert st["onset"]["wheels"] == [1, 2]
    for s in st["searches"] + st["others"]:
        assert len(s["orbits"]) == 1, s
        o = s["orbits"][0]
        assert o["branch"] == "periodic" and o["basin"] == 1.0 and o["symmetric"] is True
        assert abs(o["delta_theta"]) < 1e-9
    assert [o["gait"] for o in st["others"]] == ["ellipse"]
    for p in st["continuation"]["passes"]:
        assert p["steps"] and p["off_periodic"] == [] and p["failed"] == []
    low = next(p for p in st["hybrid"] if p["omega"] == 2.0)
    assert low["delta_d_over_l"] == pytest.approx(5.1543250998, abs=1e-9)
    for m in st["mujoco_match"]:
        assert m["branch"] == "periodic" and abs(m["delta_d_rel"]) < 5e-3
    assert math.isfinite(st["wall_s"])
    stamps = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    again = circle_study(out, grid="tiny", jobs=1, progress=False)
    assert again["computed"] == 0
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.name in stamps and p.suffix == ".csv"} == \
        {k: v for k, v in stamps.items() if k.endswith(".csv")}
    assert again["onset"] == st["onset"] and again["searches"] == st["searches"]


def test_orbit_cache_keeps_entries_another_study_wrote_meanwhile(tmp_path):
    """Two studies in one directory: each OrbitCache writes orbits.json under its lock after reading it again,
    so an entry the other one added since this one opened the file is kept, not overwritten (bookkeeping)."""
    from snake_mj.studies.circle import OrbitCache

    path = tmp_path / "orbits.json"
    a, b = OrbitCache(path), OrbitCache(path)
    assert a.get({"omega": 1.0}, lambda: {"v": 1}) == {"v": 1}
    assert b.get({"omega": 2.0}, lambda: {"v": 2}) == {"v": 2}
    fresh = OrbitCache(path)
    assert len(fresh.store) == 2
    assert fresh.get({"omega": 1.0}, lambda: pytest.fail("recomputed a cached orbit")) == {"v": 1}
