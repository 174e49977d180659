"""Periodic orbits as fixed points of the Poincare map P (body-frame velocity at t = kT), their
Floquet multipliers, the compiled kernel against the reference integrator, optimal frequencies."""

import functools
import math

import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.hybrid import ALL_STICK, HybridOptions, initial_state, simulate
from analytic.optimize import objective_value, optimal_frequency
from analytic.periodic import body_frame_velocity, periodic_solution
from analytic.poincare import (
    admissible_section,
    coulomb_violation,
    floquet_multipliers,
    periodic_fixed_point,
    poincare_map,
    state_from_section,
)
from snake_mj.report.plotting import plot_floquet
from snake_mj.studies.sweep import frange

ROBOT = RobotParams()


@functools.cache
def tight_transient(gait: str, omega: float):
    """The transient method run to 1e-11, so that its own error is far below the 1e-8 compared."""
    return periodic_solution(ROBOT, preset_gait(gait, omega), tol=1e-11)


@functools.cache
def fixed_point(gait: str, omega: float, kernel: str = "auto"):
    return periodic_fixed_point(ROBOT, preset_gait(gait, omega), kernel=kernel)


def section_state_of(res) -> np.ndarray:
    tr = res.trajectory
    return body_frame_velocity(np.r_[tr.q[-1, :3], tr.qd[-1, :3]], ROBOT, res.omega)


@pytest.mark.parametrize("gait,omega,method", [("shifted-circle", 3.6, "exact-all-stick"),
                                               ("shifted-circle", 7.0, "fixed-point-newton"),
                                               ("shifted-circle", 10.0, "fixed-point-newton"),
                                               ("ellipse", 4.8, "fixed-point-newton")])
def test_fixed_point_equals_transient(gait, omega, method):
    """P(xi*) = xi* is the orbit the transient converges to: the section state and every metric of
    its period agree with the transient method to 1e-8 (omega = 3.6: all wheels stick at the
    section, so the state there is forced by the shape; 7, 10, 4.8: a wheel slips there)."""
    fp, tr = fixed_point(gait, omega), tight_transient(gait, omega)
    assert fp.converged and fp.info["method"] == method and fp.info["residual"] < 1e-8
    np.testing.assert_allclose(fp.info["section_state"], section_state_of(tr), atol=1e-8)
    np.testing.assert_allclose(section_state_of(fp), fp.info["section_state"], atol=1e-8)  # it repeats
    a, b = fp.metrics, tr.metrics
    for k in ("delta_d_over_l", "delta_theta", "d_p_over_l", "gamma", "mean_speed"):
        assert getattr(a, k) == pytest.approx(getattr(b, k), abs=1e-8), k
    np.testing.assert_allclose(a.slip_percent, b.slip_percent, atol=1e-6)
    assert fp.periods < tr.periods * 2  # far fewer period integrations than 1e-11 by transient
    assert fp.trajectory.t[0] == 0 and fp.trajectory.t[-1] == pytest.approx(2 * math.pi / omega, abs=1e-12)


def test_reference_numbers():
    """The paper's Section 5 numbers: Delta d = 0.54 l (omega 3.6), 0.37 l (omega 10), 4.6 l (ellipse 4.8)."""
    assert fixed_point("shifted-circle", 3.6).metrics.delta_d_over_l == pytest.approx(0.53569, abs=1e-5)
    assert fixed_point("shifted-circle", 10.0).metrics.delta_d_over_l == pytest.approx(0.37360, abs=1e-5)
    assert fixed_point("ellipse", 4.8).metrics.delta_d_over_l == pytest.approx(4.6044, abs=1e-4)


def test_fast_kernel_matches_reference_integrator():
    """The compiled period map is the reference integrator's (hybrid.simulate) to integration
    accuracy: same end state, same mode, same events, same forces and torques along the period."""
    g = preset_gait("ellipse", 4.8)  # 10 events per period, all three wheels slipping at times
    y0 = initial_state(ROBOT, g)
    fast = poincare_map(ROBOT, g, body_frame_velocity(y0, ROBOT, g.omega), None, kernel="fast", record=True)
    ref = poincare_map(ROBOT, g, body_frame_velocity(y0, ROBOT, g.omega), None, kernel="reference", record=True)
    assert fast.mode == ref.mode
    np.testing.assert_allclose(fast.xi, ref.xi, atol=1e-9)
    assert [(e["from"], e["to"]) for e in fast.run.events] == [(e["from"], e["to"]) for e in ref.run.events]
    np.testing.assert_allclose([e["t"] for e in fast.run.events], [e["t"] for e in ref.run.events], atol=1e-9)
    a, b = fast.run.trajectory, ref.run.trajectory
    assert a.t.shape == b.t.shape
    np.testing.assert_allclose(a.t, b.t, atol=1e-9)
    for k, scale in (("q", 1.0), ("qd", 1.0), ("lam", ROBOT.friction_bounds.max()), ("tau", 1e-2)):
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), atol=1e-7 * scale, err_msg=k)


def test_fixed_point_same_with_reference_kernel():
    """The pure-numpy path (the checked reference) finds the same orbit as the compiled kernel."""
    a, b = fixed_point("shifted-circle", 7.0), fixed_point("shifted-circle", 7.0, "reference")
    assert b.info["kernel"] == "reference" and a.info["kernel"] == "fast"
    np.testing.assert_allclose(a.info["section_state"], b.info["section_state"], atol=1e-9)
    assert a.metrics.delta_d_over_l == pytest.approx(b.metrics.delta_d_over_l, abs=1e-9)


def test_floquet_of_slipping_orbit_match_full_period_map():
    """omega = 10: wheel 0 slips all period and wheels 1, 2 stick at the section, so one direction
    of xi is free. Its multiplier must equal the ratio of perturbations one period apart in the
    full 6-dim state run by the reference integrator (hybrid.simulate), events included."""
    fp = fixed_point("shifted-circle", 10.0)
    assert fp.info["section_mode"] == [1, 0, 0]
    mu = fp.info["floquet"]
    assert mu[1:] == [0.0, 0.0]  # the two directions pinned by the sticking wheels
    g = preset_gait("shifted-circle", 10.0)
    xi = np.array(fp.info["section_state"])
    _, N = admissible_section(ROBOT, g, (1, 0, 0))
    eps = 1e-4
    ends = []
    for s in (1.0, -1.0):
        y0 = state_from_section(xi + s * eps * N[:, 0], ROBOT, g.omega)
        a = 0.3  # rotate and translate the start: the map lives on the body-frame velocity
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        y0 = np.r_[0.2, -0.1, a, R @ y0[3:5], y0[5]]
        run = simulate(ROBOT, g, 0.0, g.period, y0, (1, 0, 0), record=False)
        ends.append(body_frame_velocity(run.y_end, ROBOT, g.omega))
    d_out = (ends[0] - ends[1]) / (2 * eps)
    np.testing.assert_allclose(d_out, mu[0] * N[:, 0], atol=1e-5)  # it stays on the admissible line
    assert 0.3 < mu[0] < 0.6 and fp.info["stable"] is True
    # and it is the rate at which the paper's transient approaches the orbit
    y, mode, steps = initial_state(ROBOT, g), None, []
    for k in range(10):
        run = simulate(ROBOT, g, k * g.period, (k + 1) * g.period, y, mode, record=False)
        steps.append(body_frame_velocity(run.y_end, ROBOT, g.omega) - body_frame_velocity(y, ROBOT, g.omega))
        y, mode = run.y_end, run.mode_end
    assert np.linalg.norm(steps[-1]) / np.linalg.norm(steps[-2]) == pytest.approx(mu[0], abs=1e-3)


@pytest.mark.parametrize("gait,omega", [("shifted-circle", 2.0), ("shifted-circle", 3.6), ("ellipse", 3.4)])
def test_orbit_sticking_at_section_has_zero_multipliers(gait, omega):
    """All wheels stick at the section (a no-slip orbit at omega = 2, or slip only inside the
    period): the state there is forced by the shape (Eq. 6), so dP = 0 and all multipliers are 0."""
    fp = fixed_point(gait, omega)
    assert fp.info["method"] == "exact-all-stick" and fp.info["section_mode"] == list(ALL_STICK)
    assert fp.info["floquet"] == [0.0, 0.0, 0.0] and fp.info["stable"] is True
    assert fp.info["residual"] < 1e-12
    # P is constant: any start that sticks at the section gives the same next section state
    g = preset_gait(gait, omega)
    xi_k = admissible_section(ROBOT, g, ALL_STICK)[0]
    xi_other = poincare_map(ROBOT, g, xi_k + 0.3, ALL_STICK).xi  # projected onto v_i = 0 first
    np.testing.assert_allclose(xi_other, fp.info["section_state"], atol=1e-9)


def test_orbit_with_a_stick_phase_has_zero_multiplier():
    """Ellipse omega = 4.2: wheel 2 slips at the section, but all wheels stick for a while inside
    the period; that all-stick phase forgets the perturbation, so the free multiplier is 0 too."""
    fp = fixed_point("ellipse", 4.2)
    assert fp.info["section_mode"] == [0, 0, 1]
    tr = fp.trajectory
    assert np.any(~tr.slipping.any(axis=1)[:-1] & (np.diff(tr.t) > 0))  # an all-stick interval
    assert abs(fp.info["floquet"][0]) < 1e-6
    mu = floquet_multipliers(ROBOT, preset_gait("ellipse", 4.2), np.array(fp.info["section_state"]), (0, 0, 1))
    assert np.max(np.abs(mu)) < 1e-6


def test_json_carries_floquet_and_stable():
    """PeriodicResult.as_json() gets "floquet" (reals, or [re, im]) and "stable" from info."""
    out = fixed_point("shifted-circle", 10.0).as_json()
    assert out["stable"] is True and len(out["floquet"]) == 3
    assert all(isinstance(m, float) or (isinstance(m, list) and len(m) == 2) for m in out["floquet"])


def test_fixed_point_trajectory_obeys_coulomb():
    """The measured period from the fixed point obeys Eq. 18-19 at every sample: |lambda_i| <= mu_i N_i
    for sticking wheels, and slipping wheels slip along sgn v_i (the kernel misses no event)."""
    for gait, omega in (("shifted-circle", 2.7), ("ellipse", 4.41)):
        fp = fixed_point(gait, omega)
        assert coulomb_violation(fp.trajectory, ROBOT, omega) < 1e-8


def test_bad_inputs_refused():
    g = preset_gait("shifted-circle", 5.0)
    with pytest.raises(ValueError, match="tol"):
        periodic_fixed_point(ROBOT, g, tol=0.0)
    with pytest.raises(ValueError, match="xi"):
        poincare_map(ROBOT, g, np.array([1.0, math.nan, 0.0]))
    with pytest.raises(ValueError, match="kernel"):
        periodic_fixed_point(ROBOT, g, kernel="gpu")


def test_plot_floquet_draws_each_multiplier():
    """The sweep panel: one point per multiplier magnitude, from list or JSON-text rows."""
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    plot_floquet(ax, [{"omega": 7.0, "floquet": [0.5, [0.0, -0.3], 0.0]}, {"omega": 8.0, "floquet": "[0.25]"},
                      {"omega": 9.0, "floquet": ""}])
    x, y = ax.lines[0].get_data()
    np.testing.assert_allclose(x, [7, 7, 7, 8])
    np.testing.assert_allclose(y, [0.5, 0.3, 0.0, 0.25])
    plt.close(fig)


def test_optimal_frequency_is_the_grid_maximum():
    """The optimum of Delta d (shifted circle, Fig. 9b) beats every point of a fine grid around it
    and lies within one grid step of the grid's best point."""
    g = preset_gait("shifted-circle", 3.0)
    opt = optimal_frequency(ROBOT, g, "delta_d", 2.0, 10.0)
    assert not opt["at_boundary"] and opt["bracket"][0] <= opt["omega"] <= opt["bracket"][1]
    fine = np.arange(opt["omega"] - 0.2, opt["omega"] + 0.2 + 1e-9, 0.01)
    vals = [objective_value(ROBOT, g, float(w)) for w in fine]
    assert opt["value"] >= max(vals) - 1e-9
    assert abs(fine[int(np.argmax(vals))] - opt["omega"]) <= 0.01
    assert opt["value"] == pytest.approx(objective_value(ROBOT, g, opt["omega"]), abs=1e-12)


def test_mean_speed_optimum_at_range_end_is_flagged():
    """Ellipse mean speed grows with omega on 3..5.2 (Section 5.2): the maximum is the range end."""
    opt = optimal_frequency(ROBOT, preset_gait("ellipse", 3.0), "mean_speed", 3.0, 5.2, n_coarse=9)
    assert opt["at_boundary"] and opt["omega"] == 5.2


@pytest.mark.slow
@pytest.mark.parametrize("gait,lo,hi", [("shifted-circle", 9.3, 10.0), ("ellipse", 3.0, 5.2)])
def test_newton_converges_on_dense_sweeps(gait, lo, hi):
    """Every point of the paper's gap-ridden ranges (Figs. 9, 11; step 0.01) is found by the
    exact or the Newton path (no fallback to plain iteration), is stable, and obeys Coulomb."""
    for w in frange(lo, hi, 0.01):
        fp = periodic_fixed_point(ROBOT, preset_gait(gait, w))
        assert fp.converged and fp.info["method"] in ("fixed-point-newton", "exact-all-stick"), (w, fp.info)
        assert fp.info["stable"] is True, (w, fp.info["floquet"])
        assert coulomb_violation(fp.trajectory, ROBOT, w) < 1e-8, w


@pytest.mark.slow
def test_fixed_point_sweep_matches_transient_sweep():
    """Over the 81-point sweep the two methods agree on Delta d except where the transient's
    reference integration breaks Coulomb's law (a missed event, flagged by coulomb_violation)."""
    for w in frange(2.0, 10.0, 0.1):
        g = preset_gait("shifted-circle", w)
        a, b = periodic_fixed_point(ROBOT, g), periodic_solution(ROBOT, g)
        if coulomb_violation(b.trajectory, ROBOT, w) > 1e-6:
            continue
        assert a.metrics.delta_d_over_l == pytest.approx(b.metrics.delta_d_over_l, abs=1e-6), w


@pytest.mark.slow
@pytest.mark.parametrize("gait,omega", [("shifted-circle", 6.6), ("shifted-circle", 9.7), ("ellipse", 5.1)])
def test_no_coexisting_orbits_from_random_starts(gait, omega):
    """Coexistence check (issue 5): from 12 random section states (seeded), with the sticking or
    slipping mode a consistent start selects, every start reaches the same periodic orbit."""
    from analytic.poincare import find_orbits

    g = preset_gait(gait, omega)
    rng = np.random.default_rng(2026)
    xi_kin = body_frame_velocity(initial_state(ROBOT, g), ROBOT, omega)
    starts = [(xi_kin + rng.normal(scale=0.5, size=3), None) for _ in range(12)]
    orbits = find_orbits(ROBOT, g, starts)
    assert len(orbits) == 1, [o.info["section_state"] for o in orbits]


def test_circle_at_8_55_one_orbit_whatever_the_driver_and_the_step():
    """Circle gait at 8.55 rad/s (wheels 0 and 1 slipping all period, wheel 2 a third of it). The compiled
    driver used to miss a slip stop of wheel 2 there (a stage value past zero that the re-taken step
    denied ended its scan: fast_kernel._crossing). Newton then failed on steps up to T/64, and only the
    fallback on recorded maps (steps <= T/256) found an orbit, 2.3e-8 off in Delta d/l and 2 % off in its
    largest multiplier. Now the fixed point with the compiled driver, with the reference driver, and with
    steps up to T/256 is one orbit: Delta d/l to 1e-11, Floquet multipliers to 1e-7, and the compiled
    driver's Newton converges on its first try. The transient method (the paper's way) reaches it too."""
    robot, gait = RobotParams(), preset_gait("circle", 8.55)
    runs = [periodic_fixed_point(robot, gait), periodic_fixed_point(robot, gait, kernel="reference"),
            periodic_fixed_point(robot, gait, options=HybridOptions(max_step=1 / 256))]
    for res in runs:
        assert res.converged and res.info["method"] == "fixed-point-newton"
        assert res.info["residual"] < res.info["tol"]
        assert abs(res.metrics.delta_d_over_l - runs[0].metrics.delta_d_over_l) < 1e-11
        np.testing.assert_allclose(np.array(res.info["floquet"], dtype=float),
                                   np.array(runs[0].info["floquet"], dtype=float), rtol=0, atol=1e-7)
    assert runs[0].info["kernel"] == "fast" and runs[0].info["map_evaluations"] < 40  # no fallback needed
    ref = periodic_solution(robot, gait)
    assert ref.converged
    assert abs(runs[0].metrics.delta_d_over_l - ref.metrics.delta_d_over_l) < 1e-6
