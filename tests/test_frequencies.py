"""Characteristic frequencies are root-found on the engine, not read off the grid; a failed or
non-converged refinement point leaves the frequency null with a reason, never a wrong number."""

import math

import pytest

from snake_mj.studies.frequencies import characteristic_frequencies


def fake(w: float, fail_between=None) -> dict:
    """A smooth stand-in engine with known answers: slip onset 2.7, all-slip 9.35, wheel 0 fully
    slipping from 6.55, reversal (d_p = 0) at 6.47, max Delta d at 3.56, max |kappa| at 6.21."""
    if fail_between and fail_between[0] < w < fail_between[1]:
        return {"omega": w, "converged": False, "error": ""}
    s0 = 0.0 if w < 2.7 else min(100.0, 30 + 70 * (w - 2.7) / (6.55 - 2.7))
    s1 = 0.0 if w < 9.35 else 10.0 * (w - 9.35)
    return {"omega": w, "converged": True, "error": "", "slip_percent": [s0, s1, s1 / 2],
            "d_p_over_l": 6.47 - w, "delta_d_over_l": 1 - (w - 3.56) ** 2 / 50,
            "kappa": -1 / (1 + (w - 6.21) ** 2)}


GRID = [2.0 + 0.5 * k for k in range(17)]


def test_located_between_grid_points():
    f = characteristic_frequencies(fake, [fake(w) for w in GRID], xtol=1e-6)
    assert f["slip_onset"] == pytest.approx(2.7, abs=1e-5)
    assert f["all_slip_onset"] == pytest.approx(9.35, abs=1e-5)
    # full slip is wheel 0 at >= 99.5 % of the period (FULL_SLIP_PERCENT, every engine): here at 2.7 + 69.5 / 70 * 3.85
    assert f["center_full_slip"] == pytest.approx(2.7 + 69.5 / 70 * 3.85, abs=1e-5)
    assert f["reversal"] == pytest.approx(6.47, abs=1e-6)
    assert f["max_delta_d"] == pytest.approx(3.56, abs=1e-4)
    assert f["max_kappa"] == pytest.approx(6.21, abs=1e-4)  # of |kappa|: this gait turns clockwise


def test_non_converged_refinement_is_reported_not_used():
    failures: dict = {}
    f = characteristic_frequencies(lambda w: fake(w, (6.0, 7.0)), [fake(w) for w in GRID], failures=failures)
    assert f["reversal"] is None and "not converged" in failures["reversal"]
    assert f["slip_onset"] == pytest.approx(2.7, abs=1e-3)


def test_absent_and_flat():
    """No sign change -> no reversal; a curve flat to noise has no maximum."""
    pts = [dict(fake(w), d_p_over_l=-1.0, kappa=1e-12 * math.sin(w)) for w in GRID]
    f = characteristic_frequencies(lambda w: dict(fake(w), d_p_over_l=-1.0, kappa=0.0), pts)
    assert f["reversal"] is None and f["max_kappa"] is None


def test_one_value_whatever_grid_brackets_it():
    """Issue 20, one value per quantity: two studies that sweep different grids of the same engine (the paper's
    0.1 rad/s grid, a comparison's coarser one) locate every characteristic frequency on the same lattice, so they
    quote the same number, to the last bit - not two values within a tolerance."""
    fine = [2.0 + 0.1 * k for k in range(81)]
    a = characteristic_frequencies(fake, [fake(w) for w in GRID], xtol=1e-4)
    b = characteristic_frequencies(fake, [fake(w) for w in fine], xtol=1e-4)
    assert a == b and None not in a.values()
    assert a["reversal"] == pytest.approx(6.47, abs=1e-9)  # linear in its lattice cell: exact for a linear d_p


def test_the_paper_table_and_the_comparison_quote_one_value_on_the_real_engine():
    """Issue 20: the report quotes the shifted circle's characteristic frequencies twice, from the paper
    reproduction's sweep (0.1 rad/s from 2 to 10) and from the comparison's (snake_mj.studies.compare.PLANS'
    default grid); on the hybrid model's lattice (FREQUENCY_XTOL) the two are the same numbers. Before, the two
    bisections and Brent searches started from different brackets: 2.689 against 2.688 for the slip onset."""
    from analytic.gaits import preset_gait
    from analytic.robot import RobotParams
    from snake_mj.studies.compare import PLANS
    from snake_mj.studies.engines import PeriodicPoint
    from snake_mj.studies.frequencies import frequency_xtol
    from snake_mj.studies.sweep import frange

    fn = PeriodicPoint("analytic", RobotParams(), preset_gait("shifted-circle", 2.0))

    def located(grid):
        return characteristic_frequencies(fn, [dict(fn(w), omega=w) for w in grid], xtol=frequency_xtol("analytic"))

    paper, comparison = located(frange(2.0, 10.0, 0.1)), located(PLANS["shifted-circle"].grid("default"))
    assert paper == comparison
    assert paper["slip_onset"] == pytest.approx(2.689, abs=1e-3) and paper["reversal"] == pytest.approx(6.466, abs=1e-3)


def test_onsets_read_the_force_count_where_an_engine_has_one():
    """onset_slip: Coulomb's events (an onset, full slip) are the friction reaching its bound; MuJoCo's slow slip
    starts under its motion floor, so its onsets read its force count; an engine without one (null or absent)
    uses its slip %, and an empty force list is the engine's answer, not a reason to fall back."""
    from snake_mj.studies.frequencies import onset_slip

    assert onset_slip({"slip_percent": [0.0, 0.0], "slip_percent_force": [3.0, 0.0]}) == [3.0, 0.0]
    assert onset_slip({"slip_percent": [1.0, 0.0], "slip_percent_force": None}) == [1.0, 0.0]
    assert onset_slip({"slip_percent": [1.0, 0.0]}) == [1.0, 0.0]
    assert onset_slip({"slip_percent": [1.0, 0.0], "slip_percent_force": []}) == []


def test_lattice_refinements_at_their_edges():
    """The lattice searches: a predicate switching at a lattice point gives that cell's middle; a root exactly on a
    lattice point is returned exactly; a maximum at the bracket's end is returned at the lattice point (no parabola
    through points that are not a maximum); an exact parabola's vertex is found off the lattice."""
    from snake_mj.studies.frequencies import _bisect, _lattice_peak, _lattice_root

    assert _bisect(lambda w: w >= 2.5, 2.0, 3.0, 0.1) == pytest.approx(2.45)
    assert _lattice_root(lambda w: w - 2.5, 2.0, 3.0, 0.1) == pytest.approx(2.5)
    assert _lattice_peak(lambda w: w, 2.0, 3.0, 0.1) == pytest.approx(3.0)
    assert _lattice_peak(lambda w: -(w - 2.537) ** 2, 2.0, 3.0, 0.1) == pytest.approx(2.537, abs=1e-9)


def test_searches_side_by_side_give_the_same_frequencies_and_failures():
    """parallel = 3: the independent searches run in threads at once (the evaluations overlap, measured by a slow
    stand-in engine: more than one in flight), and every frequency and failure is bit for bit the serial one's, the
    failures in FREQUENCY_KEYS order whatever finished first. Not physics: the refinement's bookkeeping."""
    import threading
    import time

    from snake_mj.studies.frequencies import FREQUENCY_KEYS

    lock, state = threading.Lock(), {"now": 0, "most": 0}

    def slow(w: float) -> dict:
        with lock:
            state["now"] += 1
            state["most"] = max(state["most"], state["now"])
        time.sleep(0.002)
        with lock:
            state["now"] -= 1
        return fake(w, (6.0, 7.0))

    pts = [fake(w) for w in GRID]
    serial_fail: dict = {}
    serial = characteristic_frequencies(lambda w: fake(w, (6.0, 7.0)), pts, xtol=1e-4, failures=serial_fail)
    side_fail: dict = {}
    side = characteristic_frequencies(slow, pts, xtol=1e-4, failures=side_fail, parallel=3)
    assert side == serial and side_fail == serial_fail and serial_fail
    assert list(side_fail) == [k for k in FREQUENCY_KEYS if k in side_fail]
    assert state["most"] > 1


def test_the_cluster_failing_during_a_search_stops_it():
    """A ClusterError from the evaluation (the cluster failed, not the point) is raised, not recorded as that
    frequency's failure: the job stops, as a sweep's does."""
    from snake_mj.studies.executor import ClusterError

    def dead(w: float) -> dict:
        raise ClusterError("the dask scheduler went away")

    with pytest.raises(ClusterError, match="went away"):
        characteristic_frequencies(dead, [fake(w) for w in GRID], parallel=2)
    with pytest.raises(ClusterError, match="went away"):
        characteristic_frequencies(dead, [fake(w) for w in GRID])
