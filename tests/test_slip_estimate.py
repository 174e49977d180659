"""The soft engines' slip estimate (analytic.slip_estimate): synthetic signals with known edges, then MuJoCo's runs
held interval by interval against the hybrid model's exact slip intervals (Eq. 18-20), and the null path.

Measured (mujoco 4.0.1, default model; scripts/measure_slip.py): on 15 three-link points (the paper's gaits, the
amplitude gaits, other masses, mu and eta) every wheel within 0.3 points of the hybrid model's exact slip % (the
old motion count: up to 10.6 points low); each interval's edges within 1e-3 of the period. Tolerances here are a few
times that.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.gaits import wave_gait
from analytic.robot import ChainParams
from analytic.slip_estimate import MATERIAL_PERCENT, estimate_slip, exact_intervals

T, S = 1.0, 2001  # one period, 2000 steps
t = np.linspace(0.0, T, S)
dt = T / (S - 1)
CREEP = 1e-3  # the synthetic contacts' creep at the cone [m/s]


def _stick(usage: np.ndarray) -> np.ndarray:
    """A sticking wheel's creep: proportional to its friction usage."""
    return CREEP * usage


def _wheel(intervals, usage_stick=0.6, speed=0.05, reversal_at=None):
    """(v, at_cone, usage) of one wheel that slips on ``intervals`` ([a, b) fractions of the period) and sticks
    elsewhere; a slip's |v| rises from the creep quadratically (a tangential onset) and falls linearly to zero
    at its end; ``reversal_at``: inside the first interval, v passes through zero there (the force leaves the
    cone for the 4 steps around it) and slips on the other way."""
    usage = np.full(S, usage_stick)
    v = _stick(usage)
    cone = np.zeros(S, bool)
    for a, b in intervals:
        m = (t >= a) & (t < b)
        s = (t[m] - a) / (b - a)
        mag = CREEP + speed * np.minimum(4 * s**2, 1.0) * np.minimum(1.0, 8 * (1 - s))
        v[m], usage[m], cone[m] = mag, 1.0, True
    if reversal_at is not None:
        a, b = intervals[0]
        m = (t >= a) & (t < b)
        sign = np.where(t < reversal_at, 1.0, -1.0)
        ramp = np.clip(np.abs(t - reversal_at) / (20 * dt), 0.0, 1.0)
        v[m] = (v * sign * ramp)[m]
        off = m & (np.abs(t - reversal_at) < 2 * dt)
        cone[off], usage[off] = False, np.abs(v[off]) / CREEP
    return v, cone, usage


def _estimate(*wheels, **kw):
    v, c, u = (np.stack(x, axis=1) for x in zip(*wheels))
    return estimate_slip(t, v, c, u, guard=40, reversal_steps=10, **kw)


def test_synthetic_edges_onset_reversal_and_two_slips_a_period():
    """Known edges: a wheel slipping once with a reversal inside its interval (one interval, not two), a wheel
    slipping twice a period, one sticking all along; each interval's edges to one step and each share exact."""
    e = _estimate(_wheel([(0.2, 0.6)], reversal_at=0.4), _wheel([(0.1, 0.25), (0.6, 0.75)]), _wheel([]))
    (one,), two, none = e.intervals
    assert one.reversals == 1 and one.confirmed
    assert one.start == pytest.approx(0.2, abs=dt) and one.end == pytest.approx(0.6, abs=dt)
    assert [(round(iv.start, 3), round(iv.end, 3)) for iv in two] == [(0.1, 0.25), (0.6, 0.75)]
    assert none == []
    assert e.percent == pytest.approx([40.0, 30.0, 0.0], abs=100 * dt)
    assert e.unresolved == [None, None, None]


def test_reversal_gap_is_not_an_edge_but_a_stick_is():
    """The same sign change across a gap of 4 steps is a reversal (bridged); a gap longer than reversal_steps
    between two slips of opposite sign is a stick, and both intervals keep their own edges."""
    v, c, u = _wheel([(0.2, 0.3), (0.32, 0.4)])
    v[(t >= 0.32) & (t < 0.4)] *= -1
    e = _estimate((v, c, u))
    assert [iv.reversals for iv in e.intervals[0]] == [0, 0] and len(e.intervals[0]) == 2
    assert e.percent[0] == pytest.approx(18.0, abs=100 * dt)


def test_interval_across_the_period_boundary_is_one():
    """A slip from 0.9 T to 0.1 T of the next period is one interval of 0.2 T (the window is one period of an
    orbit: its end joins its start)."""
    v, c, u = _wheel([(0.0, 0.1), (0.9, 1.0 + dt)])
    e = _estimate((v, c, u))
    (iv,) = e.intervals[0]
    assert iv.start == pytest.approx(0.9, abs=dt) and iv.end == pytest.approx(1.1, abs=dt)
    assert e.percent[0] == pytest.approx(20.0, abs=100 * dt)



def test_interval_from_the_first_sample_starts_at_zero():
    """A slip on [0, 0.1 T) that does not wrap starts at 0 in the estimate and in exact_intervals (the circular
    runs rotated it to [T, 1.1 T): one period late, after the later intervals)."""
    v, c, u = _wheel([(0.0, 0.1), (0.5, 0.6)])
    e = _estimate((v, c, u))
    assert [(round(iv.start, 3), round(iv.end, 3)) for iv in e.intervals[0]] == [(0.0, 0.1), (0.5, 0.6)]
    flags = c[:, None]
    assert [(round(a, 3), round(b, 3)) for a, b in exact_intervals(t, flags)[0]] == [(0.0, 0.1), (0.5, 0.6)]


def test_a_reversal_at_the_periods_end_is_bridged_for_a_wheel_slipping_all_period():
    """A wheel at the cone all period but for a reversal's 3-step gap at the period's end (v negative before it,
    positive after it, at the start) slips the whole period: 100 %, one interval with that reversal (the lone group's
    gap at the end was not bridged: 99.85 %)."""
    v = np.where(t < 0.5, 0.05, -0.05)
    c = np.ones(S, bool)
    c[S - 4:S - 1] = False
    u = np.where(c, 1.0, 0.5)
    e = _estimate((v, c, u), default_creep=CREEP)
    (iv,) = e.intervals[0]
    assert iv.reversals == 1 and e.percent[0] == pytest.approx(100.0, abs=1e-9)

def test_at_the_cone_without_motion_is_unresolved_with_the_numbers():
    """A wheel at the cone for 10 % of the period whose |v| never clears twice the creep of a sticking wheel: null,
    and the reason gives the share at the cone, the peak speed and the floor; at the cone for less than
    MATERIAL_PERCENT without motion: 0 (sticks, within that many points). The other wheel is counted as usual."""
    slow = _wheel([(0.3, 0.4)], speed=0.5 * CREEP)
    brief = _wheel([(0.5, 0.5 + 0.5 * MATERIAL_PERCENT / 100)], speed=0.0)
    e = _estimate(slow, brief, _wheel([(0.1, 0.2)]), speed_unit=0.01)
    assert e.percent[0] is None and e.percent[1] == 0.0 and e.percent[2] == pytest.approx(10.0, abs=0.1)
    why = e.unresolved[0]
    assert "10.0 % of the period" in why and "0.15 l omega" in why and "0.2 l omega" in why
    assert e.unresolved[1:] == [None, None]
    assert e.floor == pytest.approx(2 * CREEP, rel=1e-9)


def test_floor_follows_the_contacts_creep():
    """The floor is twice the creep measured on the sticking wheels, not a constant: three times stiffer creep
    (a softer contact) gives three times the floor, and turns a slip at 2.5x the creep into an unresolved one."""
    v, c, u = _wheel([(0.3, 0.5)], speed=1.5 * CREEP)
    e1 = _estimate((v, c, u))
    soft = np.where(c, v, 3 * v)
    e3 = _estimate((soft, c, u))
    assert e3.creep == pytest.approx(3 * e1.creep, rel=1e-9) and e3.floor == pytest.approx(3 * e1.floor, rel=1e-9)
    assert e1.percent[0] == pytest.approx(20.0, abs=0.1) and e3.percent[0] is None


def test_no_sticking_sample_means_no_floor():
    """Every wheel at the cone all period: no creep can be read, so nothing is confirmed by motion unless a
    default creep is given."""
    v, c, u = np.full((S, 1), 0.1), np.ones((S, 1), bool), np.ones((S, 1))
    e = estimate_slip(t, v, c, u, guard=40, reversal_steps=10)
    assert e.creep is None and e.percent == [None] and "unmeasured" in e.unresolved[0]
    e = estimate_slip(t, v, c, u, guard=40, reversal_steps=10, default_creep=1e-3)
    assert e.percent == pytest.approx([100.0])


def test_bad_shapes_are_refused():
    """Mismatched arrays: a ValueError naming the shapes, not a wrong number."""
    with pytest.raises(ValueError, match="need t"):
        estimate_slip(t, np.zeros((S, 2)), np.zeros((S, 3), bool), np.zeros((S, 2)), guard=1, reversal_steps=1)


def test_exact_intervals_from_hybrid_flags():
    """The hybrid model's intervals from its mode flags: event times sampled twice do not split an interval, and
    one that wraps the period is one."""
    tt = np.array([0.0, 0.1, 0.2, 0.4, 0.4, 0.7, 0.9, 1.0])
    f = np.array([[1], [0], [1], [0], [1], [0], [1], [1]], bool)
    assert exact_intervals(tt, f) == [[(0.2, 0.7), (0.9, 1.1)]]


# -- MuJoCo against the hybrid model, interval by interval -----------------------------------------------------

def _runs(robot, gait):
    from snake_mj.mujoco_engine.sim import periodic
    from snake_mj.studies.engines import run_periodic

    ra = run_periodic("analytic", robot, gait, method="fixed-point" if robot.n_links == 3 else "transient")
    rm = periodic(robot, gait, start="hybrid", min_periods=2)
    assert ra.converged and rm.converged
    return ra, rm


def _check_intervals(robot, ra, rm, edge_tol: float) -> None:
    """For every wheel MuJoCo resolves, every exact slip interval has one MuJoCo interval (what its slip % counts)
    with both edges within edge_tol of the period, and MuJoCo counts no interval the hybrid model lacks."""
    from analytic.slip_estimate import trajectory_slip

    ta = ra.trajectory.window(ra.trajectory.t[-1] - ra.trajectory.period, ra.trajectory.t[-1])
    tm = rm.trajectory
    est, _ = trajectory_slip(tm, robot.mus, robot.length_scale, rm.omega)
    period = tm.period
    ex = exact_intervals(ta.t, ta.slipping)
    for i, (want, got) in enumerate(zip(ex, est.intervals)):
        if est.percent[i] is None:
            continue
        a0, m0 = ta.t[0], tm.t[0]
        w = sorted(((s - a0) / period % 1.0, (e - s) / period) for s, e in want)
        g = sorted(((iv.start - m0) / period % 1.0, iv.duration / period) for iv in got)
        assert len(w) == len(g), f"wheel {i}: exact {w}, MuJoCo {g}"
        for (sw, dw), (sg, dg) in zip(w, g):
            if dw < 1.0 - 1e-9:  # a wheel slipping all period has no edges
                assert abs((sg - sw + 0.5) % 1.0 - 0.5) < edge_tol, f"wheel {i}: onset {sg:.4f} vs {sw:.4f}"
                assert abs(sg + dg - sw - dw) < 2 * edge_tol, f"wheel {i}: end {sg + dg:.4f} vs {sw + dw:.4f}"


@pytest.mark.parametrize("gait,omega,what", [
    ("shifted-circle", 3.6, "wheel 0: an onset, a reversal inside its slip interval, a stop"),
    ("ellipse", 4.8, "every wheel slips twice a period"),
])
def test_mujoco_intervals_match_the_hybrid_models(gait, omega, what):
    """MuJoCo's slip intervals, edge by edge, are the hybrid model's within 2e-3 of the period (measured <= 7e-4),
    and its slip_percent within 0.3 points of the exact one (measured <= 0.16; the old motion count was up to 4.5
    points low here), every wheel resolved."""
    robot = RobotParams()
    ra, rm = _runs(robot, preset_gait(gait, omega))
    _check_intervals(robot, ra, rm, 2e-3)
    np.testing.assert_allclose(rm.metrics.slip_percent, ra.metrics.slip_percent, atol=0.3, err_msg=what)
    assert rm.info["slip_unresolved"] == [None] * 3


THREE_LINK = [  # (robot, gait, omega): the report's gaits and other masses, mu and eta, each with slip
    (RobotParams(), "shifted-circle", 10.0), (RobotParams(), "ellipse", 4.0),
    (RobotParams(m0=0.3), "shifted-circle", 5.0), (RobotParams(m1=0.1, m2=0.1), "ellipse", 4.8),
    (RobotParams.with_mu(0.3), "shifted-circle", 6.0), (RobotParams.with_mu(0.1), "ellipse", 4.0),
    (RobotParams(h=0.08), "shifted-circle", 6.0), (RobotParams(h=0.13), "ellipse", 4.8),
]


@pytest.mark.slow
@pytest.mark.parametrize("robot,gait,omega", THREE_LINK)
def test_mujoco_slip_within_half_a_point_on_three_link_robots(robot, gait, omega):
    """Other robots (masses, mu, eta) and gaits: every wheel resolved and within 0.5 points of the hybrid model's
    exact slip % (measured <= 0.22; issue 32 asks 1.5), its intervals' edges within 3e-3 of the period (measured
    <= 2.2e-3: the heavy middle link's wheel 2 at 5 rad/s)."""
    ra, rm = _runs(robot, preset_gait(gait, omega))
    assert None not in rm.metrics.slip_percent, rm.info["slip_unresolved"]
    np.testing.assert_allclose(rm.metrics.slip_percent, ra.metrics.slip_percent, atol=0.5)  # the bound: 1.5
    _check_intervals(robot, ra, rm, 3e-3)


@pytest.mark.slow
@pytest.mark.parametrize("name,beta", [("amplitude-ellipse", 1.5708), ("amplitude-ellipse", 0.5),
                                       ("amplitude-shifted-circle", 1.5708)])
def test_mujoco_slip_on_the_amplitude_gaits(name, beta):
    """The amplitude gaits at omega = 0.3: within 1.5 points of the hybrid model (measured <= 0.01)."""
    robot = RobotParams()
    ra, rm = _runs(robot, preset_gait(name, 0.3, beta))
    assert None not in rm.metrics.slip_percent
    np.testing.assert_allclose(rm.metrics.slip_percent, ra.metrics.slip_percent, atol=1.5)


@pytest.mark.parametrize("omega", [4.0, pytest.param(5.0, marks=pytest.mark.slow)])
def test_no_wheel_slips_below_the_circle_gaits_onset(omega):
    """Below the circle gait's onset (5.58 rad/s) the hybrid model sticks; MuJoCo's friction reaches the cone (12.8 %
    of the period at 4 rad/s) with no wheel moving faster than creep: no wheel is reported slipping, each is 0
    (< 0.5) or null with the reason, and the force count stays apart in slip_percent_force."""
    from snake_mj.studies.engines import run_periodic

    out = run_periodic("mujoco", RobotParams(), preset_gait("circle", omega), start="hybrid").as_json()
    for s, why in zip(out["slip_percent"], out["slip_unresolved"]):
        assert (s is None and "friction at the cone" in why) or (s < 0.5 and why is None)
    assert max(out["slip_percent_force"]) > 5.0


def test_chain_too_slow_for_the_creep_is_null_with_its_reason():
    """The four-link wave (0.3, 1.2, 3): the hybrid model's wheels slip 50 / 0.6 / 57 / 3.9 % at <= 2e-4 l omega,
    under MuJoCo's creep (9e-4): every wheel at the cone a material share is null with the numbers, never 0."""
    robot = ChainParams.uniform(4)
    ra, rm = _runs(robot, wave_gait(3, 0.3, 1.2, 3.0))
    out = rm.as_json()
    for s, why, exact, cone in zip(out["slip_percent"], out["slip_unresolved"], ra.metrics.slip_percent,
                                   out["slip_percent_force"]):
        if s is None:
            assert f"{cone:.1f} % of the period" in why and "l omega" in why
        else:
            assert abs(s - exact) <= 3.0
        assert not (s == 0.0 and exact > 5.0)
    assert out["slip_percent"][0] is None and out["slip_percent"][2] is None


@pytest.mark.slow
@pytest.mark.parametrize("links,beta,lag,omega", [(5, 0.5, 0.5 * math.pi, 3.0), (5, 0.5, 0.5 * math.pi, 4.0),
                                                  (4, 0.8, 0.5 * math.pi, 6.0), (4, 0.3, 1.2, 6.0)])
def test_chains_within_3_points_or_null(links, beta, lag, omega):
    """Chains: each wheel within 3 points of the hybrid model's exact slip % or null with its reason, never a bare 0
    where the hybrid model slips > 5 % (measured: the five-link waves and the four-link (0.8, pi/2, 6) resolve,
    within 2.4 points; the four-link (0.3, 1.2, 6) is null throughout)."""
    robot = ChainParams.uniform(links)
    ra, rm = _runs(robot, wave_gait(links - 1, beta, lag, omega))
    out = rm.as_json()
    for s, why, exact in zip(out["slip_percent"], out["slip_unresolved"], ra.metrics.slip_percent):
        assert (s is None and why) or (abs(s - exact) <= 3.0 and why is None)
    if (links, lag) == (5, 0.5 * math.pi):
        assert sum(s is not None for s in out["slip_percent"]) >= 2  # a resolved chain is counted, not nulled


# -- the null path through rows, comparisons and sweeps ----------------------------------------------------------

def _result(slip, why):
    return {"delta_d_over_l": 0.5, "delta_theta": 0.0, "slip_percent": slip, "d_p_over_l": 0.5, "gamma": 0.1,
            "kappa": 0.0, "mean_speed": 0.1, "periods": 2, "converged": True, "wall_s": 0.0, "method": "transient",
            "stable": None, "floquet": None, "slip_unresolved": why}


def _text_row(res):
    from snake_mj.studies.sweep import result_row

    row = result_row(3.0, res, "", "omega", len(res["slip_percent"]), ("slip_unresolved",))
    return {k: "" if v is None else str(v) for k, v in row.items()}


def test_sweep_row_keeps_an_unresolved_wheel_empty_with_its_reason():
    """A CSV row: an unresolved wheel's slip cell is empty and valid exactly where slip_unresolved gives the reason;
    empty without a reason, or a number beside one, is a corrupt row (recomputed), never read as 0."""
    from snake_mj.studies.store import check_row

    row = _text_row(_result([None, 10.0], ["friction at the cone 12.8 % ...", None]))
    assert row["slip_percent_0"] == "" and check_row(row, "omega") == ""
    assert "empty in a converged row" in check_row(dict(row, slip_unresolved='[null, null]'), "omega")
    assert "unresolved" in check_row(dict(row, slip_percent_0="0.0"), "omega")
    assert "reasons or nulls" in check_row(dict(row, slip_unresolved='["why"]'), "omega")


def test_comparison_skips_unresolved_wheels_and_counts_them():
    """compare.difference holds each engine's own slip % and leaves an unresolved wheel out (None), never as 0;
    the summary's slip_percent_abs_max is over the compared wheels and slip_unresolved counts the others."""
    from snake_mj.studies.compare import difference, summarize

    a = dict(_result([65.6, 9.0], None), error="")
    m = dict(_result([None, 10.0], ["why", None]), error="", delta_d_over_l=0.51)
    d = difference(a, m)
    assert d["slip_percent"] == [None, pytest.approx(1.0)]
    s = summarize([{"omega": 3.0, "analytic": a, "mujoco": m, "difference": d}], None)
    assert s["slip_percent_abs_max"] == pytest.approx(1.0) and s["slip_unresolved"] == 1


def test_mujoco_sweeps_carry_the_reason_column(tmp_path):
    """A MuJoCo sweep's file has the slip_unresolved column (a soft engine's null slip % keeps its reason); an
    engine with exact slip does not."""
    from snake_mj.studies.sweep import run_sweep

    class Fake:
        def __init__(self, engine):
            self.engine = engine

        def identity(self):
            return {"engine": self.engine}

        def __call__(self, w):
            return _result([None, 5.0, 0.0], ["why", None, None])

    run_sweep(Fake("mujoco"), [1.0], tmp_path / "m.csv", progress=False)
    header = (tmp_path / "m.csv").read_text().splitlines()[0].split(",")
    assert header[-1] == "slip_unresolved"
    rows = run_sweep(Fake("mujoco"), [1.0], tmp_path / "m.csv", progress=False)  # read back: valid, reused
    assert rows[0]["slip_percent_0"] == "" and "why" in rows[0]["slip_unresolved"]


def test_mujoco_cache_identity_carries_the_slip_estimates_version():
    """Cached MuJoCo results are keyed by the estimate's version (engine_identity, in every MuJoCo sweep's, map's,
    ladder's and arbiter's identity), so rows cached under another slip definition are recomputed."""
    import analytic.slip_estimate as se
    from snake_mj.studies.engines import PeriodicPoint, engine_identity

    assert engine_identity("mujoco")["slip_version"] == se.SLIP_VERSION
    point = PeriodicPoint("mujoco", RobotParams(), preset_gait("shifted-circle", 3.6))
    assert point.identity()["slip_version"] == se.SLIP_VERSION
    assert "slip_version" not in PeriodicPoint("analytic", RobotParams(), preset_gait("shifted-circle", 3.6)).identity()
