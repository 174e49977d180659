"""The two drivers of the hybrid model - analytic.hybrid.simulate (reference, scipy's solve_ivp) and
analytic.fast_kernel.simulate_fast (compiled) - run the same physics (analytic.physics) and must give
the same motion: the same stick/slip event sequence, the same event times and end state, the same
Delta d over the last period. Each HybridOptions field must mean the same in both, and every failure
of the compiled driver must surface as a HybridSimulationError carrying time, state and mode.

Measured agreement on the cases below (this machine): Delta d/l over the last period <= 6e-11, end
state <= 2e-11, event times <= 8e-10 T (a grazing event of N5-wave-6-lag1.2); most cases ~1e-13.
Known disagreements would be xfail, each with its cause (KNOWN_BAD; none at present).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from analytic import RobotParams, fast_kernel, physics, preset_gait
from analytic.fast_kernel import (
    CAPACITY,
    CHATTERING,
    NO_CONSISTENT_MODE,
    NON_FINITE,
    STATUS_TEXT,
    STEP_TOO_SMALL,
    simulate_fast,
    simulate_kernel,
)
from analytic.gaits import FourierGait, wave_gait
from analytic.hybrid import HybridOptions, HybridSimulationError, initial_state, simulate
from analytic.metrics import coulomb_violation
from analytic.robot import ChainParams, LinkParams

PI = math.pi
PAPER = RobotParams()


def _uneven(n_links: int, seed: int) -> ChainParams:
    rng = np.random.default_rng(seed)
    return ChainParams(tuple(LinkParams(rng.uniform(0.07, 0.13), rng.uniform(0.1, 0.25), rng.uniform(0.1, 0.4),
                                        axle=rng.uniform(-0.02, 0.02)) for _ in range(n_links)))


CASES = {  # name: (robot, gait)
    # the paper's robot and presets, across the regimes of Fig. 9 (no slip, wheel 0 slipping, reversal, all slip)
    "sc-2.0": (PAPER, preset_gait("shifted-circle", 2.0)),
    "sc-2.7": (PAPER, preset_gait("shifted-circle", 2.7)),     # a second, short slip interval of wheel 0
    "sc-3.6": (PAPER, preset_gait("shifted-circle", 3.6)),
    "sc-5.0": (PAPER, preset_gait("shifted-circle", 5.0)),
    "sc-6.6": (PAPER, preset_gait("shifted-circle", 6.6)),
    "sc-8.0": (PAPER, preset_gait("shifted-circle", 8.0)),
    "sc-9.3": (PAPER, preset_gait("shifted-circle", 9.3)),
    "sc-10": (PAPER, preset_gait("shifted-circle", 10.0)),     # double events (two wheels switch at once)
    "el-3.0": (PAPER, preset_gait("ellipse", 3.0)),
    "el-4.41": (PAPER, preset_gait("ellipse", 4.41)),          # short force excursions
    "el-4.8": (PAPER, preset_gait("ellipse", 4.8)),
    "el-5.2": (PAPER, preset_gait("ellipse", 5.2)),
    "amp-sc": (PAPER, preset_gait("amplitude-shifted-circle", 4.0, beta=0.2 * PI)),
    "amp-el": (PAPER, preset_gait("amplitude-ellipse", 4.0, beta=0.25 * PI)),
    # friction, eta and masses
    "mu0.1-sc-3.0": (RobotParams.with_mu(0.1), preset_gait("shifted-circle", 3.0)),
    "mu0.5-sc-9.0": (RobotParams.with_mu(0.5), preset_gait("shifted-circle", 9.0)),
    "mixmu-el-4.5": (RobotParams(mu0=0.3, mu1=0.1, mu2=0.45), preset_gait("ellipse", 4.5)),
    "eta0.5-sc-6": (RobotParams(h=0.05, m0=0.085), preset_gait("shifted-circle", 6.0)),
    "eta1.5-sc-6": (RobotParams(h=0.15, m0=0.255), preset_gait("shifted-circle", 6.0)),
    "eta1.5-el-4": (RobotParams(h=0.15), preset_gait("ellipse", 4.0)),
    "uneven-m-sc-7": (RobotParams(m0=0.3, m1=0.1, m2=0.2), preset_gait("shifted-circle", 7.0)),
    "uneven-m-el-4.6": (RobotParams(m0=0.1, m1=0.25, m2=0.15, mu1=0.3), preset_gait("ellipse", 4.6)),
    # chains of 2, 4, 5 links under travelling waves (omega, beta, lag), uniform and uneven
    "N2-wave-12": (ChainParams((LinkParams(0.1, 0.2, 0.1), LinkParams(0.08, 0.12, 0.1, axle=0.02))),
                   wave_gait(1, 0.7, 0.0, 12.0)),
    "N2-wave-15": (ChainParams((LinkParams(0.12, 0.25, 0.05), LinkParams(0.08, 0.1, 0.15))),
                   wave_gait(1, 0.6, 0.0, 15.0)),
    "N4-wave-3": (ChainParams.uniform(4), wave_gait(3, 0.5, 1.0, 3.0)),
    "N4-wave-5": (ChainParams.uniform(4), wave_gait(3, 0.5, 1.0, 5.0)),
    "N4-wave-8-b0.3": (ChainParams.uniform(4), wave_gait(3, 0.3, 0.6, 8.0)),
    "N4-wave-4-b0.8": (ChainParams.uniform(4, mu=0.3), wave_gait(3, 0.8, 1.3, 4.0)),
    "N4-uneven-6": (_uneven(4, 1), wave_gait(3, 0.5, 0.9, 6.0)),
    "N5-wave-4": (ChainParams.uniform(5), wave_gait(4, 0.4, 0.8, 4.0)),
    "N5-wave-6-lag1.2": (ChainParams.uniform(5, mu=0.25), wave_gait(4, 0.45, 1.2, 6.0)),
    "N5-uneven-5": (_uneven(5, 2), wave_gait(4, 0.4, 0.7, 5.0)),
    # Fourier gaits with 2 harmonics
    "N3-fourier2": (PAPER, FourierGait.from_harmonics((-0.3, 0.3), [[0.35, 0.1], [0.35, 0.08]],
                                                      [[0, 0.4], [1.57, -0.3]], 4.0)),
    "N4-fourier2": (ChainParams.uniform(4), FourierGait.from_harmonics((0, 0, 0), [[0.5, 0.15]] * 3,
                                                                       [[0, 0.5], [-1, 0.3], [-2, 0.1]], 5.0)),
}
QUICK = {"sc-2.7", "sc-10", "el-4.41", "N2-wave-12", "N4-wave-5"}
KNOWN_BAD: dict[str, str] = {}  # name -> why the drivers disagree there (none at present)
PERIODS = 3


def _params():
    out = []
    for name in CASES:
        marks = [] if name in QUICK else [pytest.mark.slow]
        if name in KNOWN_BAD:  # not strict: the miss needs a particular step placement (report)
            marks.append(pytest.mark.xfail(strict=False, reason=KNOWN_BAD[name]))
        out.append(pytest.param(name, marks=marks, id=name))
    return out


def _delta_d_last_period(run, robot, T: float) -> float:
    tr = run.trajectory
    i = np.flatnonzero(np.abs(tr.t - (PERIODS - 1) * T) < 1e-12 * T)[0]
    return float(np.hypot(*(tr.q[-1, :2] - tr.q[i, :2]))) / robot.length_scale


def _modes(run):
    return [(e["from"], e["to"]) for e in run.events]


@pytest.mark.parametrize("name", _params())
def test_compiled_driver_equals_reference(name):
    """simulate_fast and simulate from the paper's initial condition over 3 periods: the same stick/slip
    event sequence (every switch, double events included), event times to 1e-8 T, the end state to 1e-9
    (l, l omega units) and Delta d/l over the last period to 1e-9 - the same physics in both."""
    robot, gait = CASES[name]
    T, l, w = gait.period, robot.length_scale, gait.omega
    y0 = initial_state(robot, gait)
    opts = HybridOptions(samples_per_period=4)  # samples at t = kT for Delta d; events are recorded anyway
    ref = simulate(robot, gait, 0.0, PERIODS * T, y0, options=opts)
    fast = simulate_fast(robot, gait, 0.0, PERIODS * T, y0, options=opts)
    assert _modes(fast) == _modes(ref)
    if ref.events:
        np.testing.assert_allclose([e["t"] for e in fast.events], [e["t"] for e in ref.events], rtol=0, atol=1e-8 * T)
    scale = np.array([l, l, 1.0, l * w, l * w, w])
    np.testing.assert_allclose(fast.y_end / scale, ref.y_end / scale, rtol=0, atol=1e-9)
    assert fast.mode_end == ref.mode_end
    assert abs(_delta_d_last_period(fast, robot, T) - _delta_d_last_period(ref, robot, T)) < 1e-9
    np.testing.assert_allclose(fast.slip_time, ref.slip_time, rtol=0, atol=1e-8 * T)


def test_cases_span_the_regimes():
    """The case list is not trivial: >= 30 cases, N = 2..5, at least 25 with stick-slip events and some with
    a switch of two wheels at once (the sticky double events)."""
    assert len(CASES) >= 30
    assert {r.n_links for r, _ in CASES.values()} == {2, 3, 4, 5}
    r, g = CASES["sc-10"]
    run = simulate_fast(r, g, 0.0, PERIODS * g.period, initial_state(r, g), record=False)
    assert any(sum(a != b for a, b in zip(e["from"], e["to"])) >= 2 for e in run.events)
    with_events = sum(bool(simulate_fast(r, g, 0.0, g.period, initial_state(r, g), record=False).events)
                      for r, g in CASES.values())
    assert with_events >= 25


# ---------------------------------------------------------------- options mean the same in both drivers

def _both(robot, gait, t0, t1, y0, mode0=None, **opts):
    o = HybridOptions(**opts)
    return (simulate(robot, gait, t0, t1, y0, mode0, options=o, record=False),
            simulate_fast(robot, gait, t0, t1, y0, mode0, options=o, record=False))


def test_a_stage_value_past_zero_that_the_retaken_step_denies_does_not_hide_the_zero_after_it():
    """Four-link wave gait at 3 rad/s, steps up to T/64: at t = T/6 wheels 0 and 2 start slipping, and
    wheel 2's slip stops 0.0035 s later, inside the third step after the switch. That step's first stage
    value already says g < 0 (a low-order value); the step re-taken to that point says g > 0, and the
    zero comes later. The compiled driver used to scan on from the stage value, so no later bracket could
    start and the slip went on the wrong way for the rest of the run (37 events against the reference's
    69 over three periods). Both drivers now stop the slip at the same instant, and the run keeps to
    the friction law."""
    robot, gait = ChainParams.uniform(4), wave_gait(3, 0.5, 1.0, 3.0)
    y0, opts = initial_state(robot, gait), HybridOptions(samples_per_period=4)
    ref = simulate(robot, gait, 0.0, 0.5, y0, options=opts)
    fast = simulate_fast(robot, gait, 0.0, 0.5, y0, options=opts)
    stop = [e for e in ref.events if e["from"] == (1, 0, -1, 0) and e["to"] == (1, 0, 0, 0)]
    assert len(stop) == 1 and 0.336 < stop[0]["t"] < 0.338
    assert _modes(fast) == _modes(ref)
    np.testing.assert_allclose([e["t"] for e in fast.events], [e["t"] for e in ref.events], rtol=0, atol=1e-9)
    assert coulomb_violation(fast.trajectory, robot, gait.omega) < 1e-9


def test_interior_checks_catch_a_short_force_excursion_in_both_drivers():
    """Shifted circle just above 2.69 rad/s: wheel 0 gets a second, short slip interval each period (0.011 T
    at 2.69), its force touching the Coulomb bound only briefly. With steps up to T/32 and no interior checks
    the reference steps over some of these excursions (fewer events; its recorded trajectory breaks Coulomb
    by >1e-4) at one frequency of the grid at least; with interior checks (reference: 3 dense-output points,
    compiled: stage points) both drivers see every one, the same events, and obey Coulomb to 1e-9.

    Why T/32: the checks see every excursion longer than their largest gap, h/4 for the reference's points and
    0.27 h for the stage points (between c = 1/3 and 0.6), so 0.0084 T here. At T/8 neither is sure to (the
    compiled driver missed the first excursion there; until issue 21 its recorded runs clipped their steps to
    T/256 and hid that)."""
    robot = PAPER
    missed = []
    for omega in (2.69, 2.70, 2.71):
        gait = preset_gait("shifted-circle", omega)
        T, y0 = gait.period, initial_state(robot, gait)
        checked = HybridOptions(interior_checks=3, max_step=1 / 32)
        blind = simulate(robot, gait, 0, 2 * T, y0, options=HybridOptions(interior_checks=0, max_step=1 / 32))
        ref = simulate(robot, gait, 0, 2 * T, y0, options=checked)
        fast = simulate_fast(robot, gait, 0, 2 * T, y0, options=checked)
        assert len(ref.events) == 8 and _modes(fast) == _modes(ref)
        np.testing.assert_allclose([e["t"] for e in fast.events], [e["t"] for e in ref.events], atol=1e-9 * T)
        np.testing.assert_allclose(fast.y_end, ref.y_end, atol=1e-9)
        for run in (ref, fast):
            assert coulomb_violation(run.trajectory, robot, omega) < 1e-9
        if len(blind.events) < len(ref.events):
            assert coulomb_violation(blind.trajectory, robot, omega) > 1e-4
            missed.append(omega)
    assert missed, "no short excursion hidden between step ends on this grid"


def test_without_interior_checks_both_drivers_step_over_the_same_excursions():
    """interior_checks = 0 means the step-end sign test only, in both drivers: with T/8 steps (every segment
    starting from first_step in both) they see the same events and end in the same state."""
    gait = preset_gait("shifted-circle", 2.7)
    ref, fast = _both(PAPER, gait, 0, 3 * gait.period, initial_state(PAPER, gait), interior_checks=0,
                      max_step=1 / 8)
    assert len(ref.events) >= 6 and _modes(fast) == _modes(ref)
    np.testing.assert_allclose(fast.y_end, ref.y_end, atol=1e-9)


def test_restart_after_a_period_agrees():
    """A run continued from the end state and mode of a previous period (what the periodic solvers do):
    4-link wave gait with an offset, period 2 from period 1's end - both drivers give the same events."""
    robot, gait = ChainParams.uniform(4), wave_gait(3, 0.5, 1.0, 5.0, alphas=[0.3, 0.0, 0.0])
    T = gait.period
    first = simulate(robot, gait, 0, T, initial_state(robot, gait), record=False)
    ref, fast = _both(robot, gait, T, 2 * T, first.y_end, first.mode_end)
    assert _modes(fast) == _modes(ref)
    np.testing.assert_allclose(fast.y_end, ref.y_end, atol=1e-9)


@pytest.mark.parametrize("change", [dict(max_step=1 / 4), dict(max_step=1.0), dict(first_step=1e-2, max_step=1 / 4),
                                    dict(first_step=1e-6, max_step=1 / 4)],
                         ids=["max_step-1/4", "max_step-1", "first_step-1e-2", "first_step-1e-6"])
def test_step_options_change_both_drivers_alike(change):
    """max_step and first_step steer the compiled driver's DOP853 as they steer solve_ivp: at a loose rtol
    (1e-6, so that the steps matter) changing them moves the end state by ~1e-8 in both drivers, by the
    same amount to 1e-12, while the two drivers agree to ~1e-13 at each setting."""
    gait = preset_gait("shifted-circle", 2.0)  # no slip: the steps alone decide the error
    T, y0 = gait.period, initial_state(PAPER, gait)
    base = _both(PAPER, gait, 0, 2 * T, y0, rtol=1e-6, atol=1e-9)
    new = _both(PAPER, gait, 0, 2 * T, y0, rtol=1e-6, atol=1e-9, **change)
    shift_ref, shift_fast = new[0].y_end - base[0].y_end, new[1].y_end - base[1].y_end
    assert np.max(np.abs(shift_ref)) > 1e-9
    np.testing.assert_allclose(shift_fast, shift_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(new[1].y_end, new[0].y_end, rtol=0, atol=1e-12)


def test_consistency_tol_is_the_same_threshold_in_both_drivers():
    """consistency_tol is the largest violation a selected mode may have, in both. (i) A start spinning at
    6e4 rad/s, where every candidate mode breaks Coulomb within the look-ahead by 0.068 (relative): with
    consistency_tol 0.05 both drivers refuse it at t0 in the same mode, with 0.1 both accept it. (ii) At an
    event: with 1e-15 the ellipse at 3 rad/s (first event's mode violation ~4e-14, round-off) fails in both
    drivers at the same time and mode, or - where round-off leaves it at 0 - in neither."""
    gait = preset_gait("shifted-circle", 5.0)
    y = np.array([0.0, 0.0, 0.0, 0.0, 0.3, 6e4])
    errs = []
    for sim in (simulate, simulate_fast):
        with pytest.raises(HybridSimulationError, match="no (Coulomb-)?consistent( initial)? mode") as info:
            sim(PAPER, gait, 0.0, 1e-3, y, options=HybridOptions(consistency_tol=0.05), record=False)
        errs.append(info.value)
        sim(PAPER, gait, 0.0, 1e-7, y, options=HybridOptions(consistency_tol=0.1), record=False)
    assert errs[0].t == errs[1].t == 0.0 and errs[0].mode == errs[1].mode

    gait = preset_gait("ellipse", 3.0)
    y0, T = initial_state(PAPER, gait), gait.period
    outcome = []
    for sim in (simulate, simulate_fast):
        try:
            run = sim(PAPER, gait, 0, 2 * T, y0, options=HybridOptions(consistency_tol=1e-15), record=False)
            outcome.append(("ok", _modes(run)))
        except HybridSimulationError as err:
            assert "no Coulomb-consistent mode" in str(err)
            outcome.append(("failed", round(err.t / T, 8), err.mode))
    assert outcome[0] == outcome[1]


@pytest.mark.parametrize("name", ["sc-10", "el-4.41", "N4-wave-5"])
def test_no_events_allowed_stops_both_as_chattering(name):
    """max_events_per_period = 0: both drivers allow the first switch and stop at the second as chattering,
    at the same time and mode."""
    robot, gait = CASES[name]
    y0 = initial_state(robot, gait)
    errs = []
    for sim in (simulate, simulate_fast):
        with pytest.raises(HybridSimulationError, match="chattering") as info:
            sim(robot, gait, 0, 2 * gait.period, y0, options=HybridOptions(max_events_per_period=0), record=False)
        errs.append(info.value)
    first = simulate(robot, gait, 0, 2 * gait.period, y0, record=False).events
    assert errs[0].t == pytest.approx(first[1]["t"], abs=1e-9 * gait.period)
    assert errs[1].t == pytest.approx(errs[0].t, abs=1e-9 * gait.period) and errs[1].mode == errs[0].mode


# ---------------------------------------------------------------- failure statuses of the compiled driver

def _check_error(err: HybridSimulationError, n_links: int) -> None:
    assert isinstance(err.t, float) and math.isfinite(err.t)
    assert err.y.shape == (6,) and len(err.mode) == n_links
    assert f"t = {err.t:.12g} s" in str(err) and str(err.mode) in str(err)


def test_status_step_too_small():
    """STEP_TOO_SMALL: at t0 = 1e14 s the float spacing of t exceeds the first step, in both drivers: the
    compiled one raises 'step size too small' as the reference raises scipy's, at t0 with the start mode."""
    gait = preset_gait("shifted-circle", 5.0)
    t0 = 1e14
    with pytest.raises(HybridSimulationError, match="step size too small") as fast:
        simulate_fast(PAPER, gait, t0, t0 + gait.period, initial_state(PAPER, gait))
    with pytest.raises(HybridSimulationError, match="integrator failed") as ref:
        simulate(PAPER, gait, t0, t0 + gait.period, initial_state(PAPER, gait))
    assert STATUS_TEXT[STEP_TOO_SMALL] in str(fast.value)
    _check_error(fast.value, 3)
    assert fast.value.t == ref.value.t == t0 and fast.value.mode == ref.value.mode


def test_status_no_consistent_mode_at_start_and_after_event():
    """NO_CONSISTENT_MODE: (i) a start from which no mode is Coulomb-consistent (a huge body rotation rate:
    the look-ahead of every candidate breaks the law) - both drivers refuse at t0; (ii) after an event, with
    consistency_tol below the selected mode's violation (test above)."""
    gait = preset_gait("shifted-circle", 5.0)
    y = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1e30])
    with pytest.raises(HybridSimulationError, match="no Coulomb-consistent mode") as fast:
        simulate_fast(PAPER, gait, 0.0, gait.period, y)
    with pytest.raises(HybridSimulationError, match="no consistent initial mode") as ref:
        simulate(PAPER, gait, 0.0, gait.period, y)
    _check_error(fast.value, 3)
    assert fast.value.t == ref.value.t == 0.0 and fast.value.mode == ref.value.mode


def test_status_chattering():
    """CHATTERING through simulate_fast: the event limit (also above) gives the mapped error with t, y, mode."""
    gait = preset_gait("shifted-circle", 10.0)
    with pytest.raises(HybridSimulationError, match="chattering") as info:
        simulate_fast(PAPER, gait, 0.0, gait.period, initial_state(PAPER, gait),
                      options=HybridOptions(max_events_per_period=0))
    assert STATUS_TEXT[CHATTERING] in str(info.value)
    _check_error(info.value, 3)
    assert info.value.t > 0


def _kernel_args(robot, gait, t1, y0, cap_rec, cap_ev, grid):
    N = robot.n_links
    geo, gp = physics.pack_chain(robot), physics.pack_gait(gait)
    m0 = np.zeros(N, np.int64)
    m0[0] = physics.NO_MODE
    return (geo, gp, HybridOptions().as_array(), 0.0, t1, y0, m0, grid, np.empty(cap_rec), np.empty((cap_rec, 6)),
            np.empty((cap_rec, N), np.int64), np.empty(cap_ev), np.empty((cap_ev, 2, N), np.int64), np.empty(cap_ev),
            0.0, physics.make_work(geo))


def test_status_capacity_from_small_record_buffers(monkeypatch):
    """CAPACITY: simulate_fast sizes its record buffers for every sample and two per allowed event, so the
    status is unreachable through it; the kernel given smaller buffers reports it (and stops, not writes past
    them), and simulate_fast maps it like any failure when it does occur."""
    gait = preset_gait("shifted-circle", 10.0)
    T, y0 = gait.period, initial_state(PAPER, gait)
    grid = np.linspace(0, T, 9)
    status, t_stop, *_ = simulate_kernel(*_kernel_args(PAPER, gait, T, y0, 5, 10, grid))
    assert status == CAPACITY and 0 <= t_stop < T
    real = fast_kernel.simulate_kernel

    def small_buffers(geo, gp, opt, t0, t1, y0, mode0, grid, rec_t, rec_y, rec_m, *rest):
        return real(geo, gp, opt, t0, t1, y0, mode0, grid, rec_t[:5], rec_y[:5], rec_m[:5], *rest)

    monkeypatch.setattr(fast_kernel, "simulate_kernel", small_buffers)
    with pytest.raises(HybridSimulationError, match="record buffer overflow") as info:
        simulate_fast(PAPER, gait, 0.0, T, y0)
    _check_error(info.value, 3)


def test_status_non_finite_is_mapped(monkeypatch):
    """NON_FINITE (a NaN right-hand side or velocity): not reachable from validated inputs in my attempts
    (start states are screened by mode selection, which treats a singular mode as infinitely inconsistent),
    so the kernel's status is injected and simulate_fast must turn it into HybridSimulationError with the
    kernel's t, state and mode, never return it."""
    gait = preset_gait("shifted-circle", 5.0)
    y_bad = np.array([0.1, 0.2, 0.3, np.nan, 0.0, 0.0])

    def kernel_reports_nan(geo, gp, opt, t0, t1, y0, *rest):
        return NON_FINITE, 0.75, y_bad, np.array([0, 1, -1]), 0, 0, np.zeros(3), 1e-3

    monkeypatch.setattr(fast_kernel, "simulate_kernel", kernel_reports_nan)
    with pytest.raises(HybridSimulationError, match="non-finite") as info:
        simulate_fast(PAPER, gait, 0.0, gait.period, initial_state(PAPER, gait))
    assert info.value.t == 0.75 and info.value.mode == (0, 1, -1)
    assert np.array_equal(info.value.y, y_bad, equal_nan=True)
    assert set(STATUS_TEXT) == {STEP_TOO_SMALL, NON_FINITE, NO_CONSISTENT_MODE, CHATTERING, CAPACITY}


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning",
                            "ignore:invalid value encountered:RuntimeWarning")
def test_overflowing_position_is_an_error_in_both():
    """'Never returns NaN': a start at the largest float position moving outwards overflows x within the
    period; both drivers must raise HybridSimulationError rather than return an infinite state."""
    gait = preset_gait("shifted-circle", 5.0)
    y = np.r_[np.finfo(float).max, 0.0, 0.0, initial_state(PAPER, gait)[3:]] + [0, 0, 0, 1e297, 0, 0]
    with pytest.raises(HybridSimulationError, match="non-finite"):
        simulate(PAPER, gait, 0.0, gait.period, y, record=False)
    with pytest.raises(HybridSimulationError):
        simulate_fast(PAPER, gait, 0.0, gait.period, y, record=False)


# ---------------------------------------------------------------- the physics uncompiled (NUMBA_DISABLE_JIT=1)

_SCRIPT = r"""
import json, math, sys
import analytic.fast_kernel as fk
from analytic import physics, preset_gait, RobotParams
from analytic.fast_kernel import simulate_fast
from analytic.gaits import wave_gait
from analytic.hybrid import initial_state, simulate
from analytic.robot import ChainParams
robot, gait = {"sc-3.6": (RobotParams(), preset_gait("shifted-circle", 3.6)),
               "N4-wave-5": (ChainParams.uniform(4), wave_gait(3, 0.5, 1.0, 5.0))}[sys.argv[1]]
out = {"evaluate": type(physics.evaluate).__name__, "kernel": type(fk.simulate_kernel).__name__}
for sim in (simulate, simulate_fast):
    run = sim(robot, gait, 0.0, gait.period, initial_state(robot, gait), record=False)
    out[sim.__name__] = {"dd": math.hypot(*run.y_end[:2]) / robot.length_scale, "y": list(run.y_end),
                         "events": [[e["from"], e["to"]] for e in run.events]}
print(json.dumps(out))
"""


@pytest.mark.parametrize("name", ["sc-3.6", pytest.param("N4-wave-5", marks=pytest.mark.slow)])
def test_same_physics_uncompiled(name):
    """With NUMBA_DISABLE_JIT=1 every @njit function is plain Python (the CI job that runs the physics
    uncompiled): in a subprocess both drivers, now pure Python, give the same event sequence, end state and
    Delta d over one period as the compiled ones in this process, to 1e-12 (measured: bit for bit)."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    proc = subprocess.run([sys.executable, "-c", _SCRIPT, name], env=env, capture_output=True, text=True,
                          timeout=120, cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert proc.returncode == 0, proc.stderr
    plain = json.loads(proc.stdout.strip().splitlines()[-1])
    assert plain["evaluate"] == "function" and plain["kernel"] == "function"
    if type(fast_kernel.simulate_kernel).__name__ == "function":  # pragma: no cover - numba absent here
        pytest.skip("numba is not compiling in this process; nothing to compare against")
    robot, gait = CASES[name]
    for sim in (simulate, simulate_fast):
        run = sim(robot, gait, 0.0, gait.period, initial_state(robot, gait), record=False)
        p = plain[sim.__name__]
        assert run.events and [[list(a), list(b)] for a, b in _modes(run)] == p["events"]
        assert math.hypot(*run.y_end[:2]) / robot.length_scale == pytest.approx(p["dd"], abs=1e-12)
        np.testing.assert_allclose(run.y_end, p["y"], rtol=0, atol=1e-12)


def test_the_cache_check_sees_compiled_kernels():
    """analytic.jit.kernels_cached (how `snake report` knows to say it is compiling, ~1 min, instead of a silent
    first stage): true once the compiled driver has been loaded or compiled, false for a module never compiled."""
    from analytic.fast_kernel import warm
    from analytic.jit import HAVE_NUMBA, kernels_cached

    warm()
    assert kernels_cached("fast_kernel") == HAVE_NUMBA
    assert not kernels_cached("no_such_module") or not HAVE_NUMBA


@pytest.mark.parametrize("name", ["sc-2.7", "sc-10", "el-4.41", "N4-wave-5"])
def test_recording_leaves_the_steps_as_they_are(name):
    """Recording a run reads its samples off the steps' dense output and changes nothing else, in both
    drivers: the same end state bit for bit and the same events as the unrecorded run. The fixed-point
    solver relies on it (its recorded period is its last unrecorded map). Fails on a driver that clips its
    steps to the sample grid (the compiled one did until issue 21: end states differed by ~1e-12)."""
    robot, gait = CASES[name]
    T, y0 = gait.period, initial_state(robot, gait)
    for sim in (simulate_fast, simulate):
        rec = sim(robot, gait, 0.0, T, y0, record=True)
        bare = sim(robot, gait, 0.0, T, y0, record=False)
        assert np.array_equal(rec.y_end, bare.y_end), sim.__name__
        assert rec.mode_end == bare.mode_end and rec.events == bare.events
        np.testing.assert_array_equal(rec.slip_time, bare.slip_time)


@pytest.mark.parametrize("name", ["sc-3.6", "el-4.8", "N4-wave-5"])
def test_recorded_samples_agree_between_the_drivers(name):
    """The compiled driver's recorded samples (the 7th-order DOP853 interpolant inside its steps) against the
    reference driver's (solve_ivp's DOP853 dense output): the same sample times and body states to 1e-10 (l and
    l omega units), and the same lateral forces to 1e-9 of mu m g - the samples the metrics are taken from."""
    robot, gait = CASES[name]
    T, l, w = gait.period, robot.length_scale, gait.omega
    y0 = initial_state(robot, gait)
    fast = simulate_fast(robot, gait, 0.0, T, y0).trajectory
    ref = simulate(robot, gait, 0.0, T, y0).trajectory
    assert len(fast.t) == len(ref.t)
    np.testing.assert_allclose(fast.t, ref.t, rtol=0, atol=1e-9 * T)
    scale = np.r_[l, l, 1.0, np.ones(fast.q.shape[1] - 3)]
    np.testing.assert_allclose(fast.q / scale, ref.q / scale, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast.qd / (scale * w), ref.qd / (scale * w), rtol=0, atol=1e-10)
    bound = 9.81 * max(lk.mu * lk.mass for lk in robot.links)
    np.testing.assert_allclose(fast.lam, ref.lam, rtol=0, atol=1e-9 * bound)


def test_dense_output_tableau_is_scipys():
    """The compiled driver's dense-output coefficients (three extra stages and the interpolant's D) are scipy's
    DOP853 ones, digit for digit, as are the step's: the two drivers interpolate with the same polynomial."""
    coeffs = pytest.importorskip("scipy.integrate._ivp.dop853_coefficients")
    from analytic import dop853_tableau as tab

    n = tab.N_STAGES
    np.testing.assert_array_equal(tab.A, coeffs.A[:n, :n])
    np.testing.assert_array_equal(tab.B, coeffs.B)
    np.testing.assert_array_equal(tab.C, coeffs.C[:n])
    np.testing.assert_array_equal(tab.A_EXTRA, coeffs.A[n + 1:])
    np.testing.assert_array_equal(tab.C_EXTRA, coeffs.C[n + 1:])
    np.testing.assert_array_equal(tab.D, coeffs.D)
    assert tab.INTERPOLATOR_POWER == coeffs.INTERPOLATOR_POWER
