"""The time-stepping engine (analytic.timestep): Moreau-Jean steps with Coulomb's law solved exactly.

What is checked: the box QP against brute-force enumeration (its KKT conditions are Coulomb's law at velocity
level); Coulomb consistency of every recorded step; the no-slip limit (large mu) equal to Eq. 6's kinematic
motion; first-order convergence to the hybrid model; a run through the circle gait's singular configurations
(Eq. 8) without spurious slip, and the defect of the midpoint constraint there; SE(2) invariance; coupled
normal forces; the CLI contract; and (slow, CI) the converged engine against the hybrid model on two gaits.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from analytic import timestep_kernel as tk
from analytic.gaits import preset_gait, wave_gait
from analytic.kinematics import kinematic_period_motion
from analytic.robot import ChainParams, LoadGeometry, RobotParams
from analytic.timestep import TimestepOptions, TimeStepper, ladder, observed_order, timestep_periodic
from snake_mj.studies.engines import run_periodic

#: The hybrid model's Delta d / l (tolerance-converged: rtol 1e-10 .. 1e-13 agree to 1e-10).
HYBRID_ELLIPSE_48 = 4.6044457576
CIRCLE_NO_SLIP = 5.1543250998


def _qp(G, u, b, st=None, L=None):
    n = len(u)
    L = np.zeros(n) if L is None else L.copy()
    st = np.zeros(n, np.int64) if st is None else st.copy()
    A, idx, g, p, z = np.zeros((n, n)), np.zeros(n, np.int64), np.zeros(n), np.zeros(n), np.zeros(n)
    it = tk.box_qp(G, u, b, n, L, st, 1000, A, idx, g, p, z)
    return it, L, st, g


def _brute_force(G, u, b):
    """Every assignment of -b / free / +b: the free part by least squares; the best feasible KKT point."""
    n = len(u)
    best = None
    for assign in itertools.product((-1, 0, 1), repeat=n):
        L = np.array([a * bi for a, bi in zip(assign, b)], dtype=float)
        free = [i for i in range(n) if assign[i] == 0]
        fixed = [i for i in range(n) if assign[i] != 0]
        if free:
            rhs = -(u[free] + G[np.ix_(free, fixed)] @ L[fixed]) if fixed else -u[free]
            sol, *_ = np.linalg.lstsq(G[np.ix_(free, free)], rhs, rcond=1e-12)
            L[free] = sol
            if np.max(np.abs(G[np.ix_(free, free)] @ sol - rhs)) > 1e-9:
                continue
        if np.any(np.abs(L) > b * (1 + 1e-9)):
            continue
        f = 0.5 * L @ G @ L + u @ L
        if best is None or f < best[0] - 1e-12:
            best = (f, L)
    return best


@pytest.mark.parametrize("seed", range(12))
def test_box_qp_matches_brute_force_enumeration(seed):
    """The active-set QP returns the exact minimiser of 1/2 L^T G L + u^T L over the box, for positive definite
    and singular G alike (rank 3 of n wheels: more than three wheels at rest, or a kinematic singularity), and
    its KKT conditions hold: u+ = G L + u is 0 where |L_i| < b_i and opposes L_i where L_i = +-b_i (Coulomb)."""
    rng = np.random.default_rng(seed)
    n = 3 + seed % 4
    rank = 3 if seed % 2 else n
    A = rng.normal(size=(n, rank))
    if seed % 3 == 0 and rank == n:
        A[:, -1] = A[:, 0] * 1e-7  # nearly singular
    G = A @ A.T
    u = rng.normal(size=n) * 2.0
    b = rng.uniform(0.2, 1.5, size=n)
    it, L, st, g = _qp(G, u, b)
    assert it > 0
    f = 0.5 * L @ G @ L + u @ L
    fb, Lb = _brute_force(G, u, b)
    assert f == pytest.approx(fb, abs=1e-9 * (1 + abs(fb)))
    np.testing.assert_allclose(G @ L + u, G @ Lb + u, atol=1e-7)  # u+ is unique even where L is not
    np.testing.assert_allclose(g, G @ L + u, atol=1e-12)
    scale = np.abs(u).max() + np.abs(G).max() * b.max()
    for i in range(n):
        assert abs(L[i]) <= b[i] * (1 + 1e-14)
        if st[i] == 0:
            assert abs(g[i]) < 1e-10 * scale
        else:
            assert L[i] == st[i] * b[i] and st[i] * g[i] <= 1e-10 * scale


def test_box_qp_warm_start_gives_the_same_velocities():
    """A warm start (any feasible active set) changes the path, not the post-step velocities u+."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        A = rng.normal(size=(5, 3))
        G, u, b = A @ A.T, rng.normal(size=5), rng.uniform(0.1, 1.0, 5)
        _, _, _, g0 = _qp(G, u, b)
        st = rng.integers(-1, 2, size=5).astype(np.int64)
        _, _, _, g1 = _qp(G, u, b, st=st, L=rng.uniform(-1, 1, 5))
        np.testing.assert_allclose(g0, g1, atol=1e-9)


def _stepper(robot, gait, n, **kw):
    opts = TimestepOptions(steps_per_period=n, **kw)
    return TimeStepper(robot, gait, opts)


@pytest.mark.parametrize("case", ["sc-10", "ellipse-4.8", "N4-wave"])
def test_every_step_is_coulomb_consistent(case):
    """Every step obeys Coulomb's law exactly: |lambda_i| <= mu_i N_i; a wheel below the creep floor is inside
    or at the bound; a wheel that moves has lambda_i = -mu_i N_i sgn(u+_i) (the bound, opposing its velocity)."""
    robot, gait = {"sc-10": (RobotParams(), preset_gait("shifted-circle", 10.0)),
                   "ellipse-4.8": (RobotParams(), preset_gait("ellipse", 4.8)),
                   "N4-wave": (ChainParams.uniform(4), wave_gait(3, 0.3, 1.2, 6.0))}[case]
    st = _stepper(robot, gait, 2048)
    traj, _, _ = st.record(np.array([0.1, 0.0, 0.0]), 2048)
    bound = robot.friction_bounds
    lam, u = traj.lam[:-1], traj.slip_velocity[:-1]
    assert np.all(np.abs(lam) <= bound * (1 + 1e-12))
    moving = traj.slipping[:-1]
    assert moving.any()
    np.testing.assert_allclose(lam[moving], (-np.sign(u) * bound)[moving], rtol=1e-12)
    floor = st.options.creep_floor * robot.length_scale * gait.omega
    assert np.all(np.abs(u[~moving]) <= floor)


def test_no_slip_limit_is_the_kinematic_motion_of_eq6():
    """With mu large every wheel sticks throughout, and the time stepper's net motion per period converges to
    the integrated Eq. 6 (no-slip kinematics) at first order or better."""
    robot = RobotParams.with_mu(50.0)
    gait = preset_gait("shifted-circle", 3.6)
    exact = kinematic_period_motion(robot, gait)
    dd = math.hypot(exact[0], exact[1]) / robot.l
    errs = []
    for n in (1024, 4096):
        res = timestep_periodic(robot, gait, steps_per_period=n)
        assert res.converged and max(res.metrics.slip_percent) == 0.0
        errs.append(abs(res.metrics.delta_d_over_l - dd))
        assert res.metrics.delta_theta == pytest.approx(exact[2], abs=10.0 / n)
    assert errs[1] < 1e-4 * dd and errs[1] < errs[0] / 3.0


def test_converges_at_first_order_to_the_hybrid_model():
    """Delta d of the time stepper's periodic orbit converges to the hybrid model's as h -> 0, at first order
    (the ellipse at omega = 4.8: every wheel slips and sticks; error ratio ~4 per 4x steps; 2.5 allows the
    phase scatter of events on the grid); slip % within 0.1 points at n = 32768."""
    errs = []
    for n in (4096, 16384):
        res = timestep_periodic(RobotParams(), preset_gait("ellipse", 4.8), steps_per_period=n)
        errs.append(abs(res.metrics.delta_d_over_l - HYBRID_ELLIPSE_48))
    assert errs[0] / errs[1] > 2.5
    assert errs[1] / HYBRID_ELLIPSE_48 < 1e-4
    assert res.metrics.slip_percent == pytest.approx((64.914, 55.494, 56.410), abs=0.1)


def test_converges_at_first_order_on_a_four_link_chain():
    """A chain with more than three wheels (G of rank 3, indeterminate impulse splits): Delta d still converges at
    first order to the hybrid model's (4-link wave 0.3, 1.2, omega 6), and slip % to within 0.2 points of its
    slip as motion (the time stepper's definition; the hybrid model's sticking wheels have v_i = 0)."""
    robot, gait = ChainParams.uniform(4), wave_gait(3, 0.3, 1.2, 6.0)
    hyb = run_periodic("analytic", robot, gait)
    errs = []
    for n in (4096, 16384):
        res = timestep_periodic(robot, gait, steps_per_period=n)
        errs.append(abs(res.metrics.delta_d_over_l - hyb.metrics.delta_d_over_l))
    assert errs[0] / errs[1] > 2.5 and errs[1] < 3e-6 * hyb.metrics.delta_d_over_l
    assert res.metrics.slip_percent == pytest.approx(hyb.metrics.slip_percent, abs=0.2)


def test_passes_the_circle_gaits_singular_configurations_without_slip():
    """The circle gait below its slip onset crosses det W_b = 0 twice a period with Eq. 8 holding: the rigid
    answer is the exact no-slip motion, no wheel slipping. With the post-step constraint at the step's end
    (q_s, qdot_s at one time level) the time stepper reproduces it; with W at the midpoint and qdot_s at the
    end (the textbook midpoint scheme) the time levels break Eq. 8's cancellation and a wheel slips spuriously
    for ~7 % of the period at n = 16384, decaying only like h^(1/3) (measured)."""
    gait = preset_gait("circle", 4.0)
    res = timestep_periodic(RobotParams(), gait, steps_per_period=16384)
    assert res.converged and max(res.metrics.slip_percent) == 0.0
    assert res.metrics.delta_d_over_l == pytest.approx(CIRCLE_NO_SLIP, rel=1e-6)
    assert res.info["refined_steps"] > 0  # the steps near the crossing were refined
    mid = timestep_periodic(RobotParams(), gait, steps_per_period=16384, constraint_at_end=False)
    assert mid.metrics.slip_percent[0] > 3.0


def test_se2_invariance_of_the_period_map():
    """A start rotated and translated in the plane gives the same body-frame motion (SE(2) symmetry)."""
    robot, gait = RobotParams(), preset_gait("ellipse", 4.8)
    st = _stepper(robot, gait, 1024)
    y0 = st.section_state(np.array([0.3, 0.05, -0.2]))
    y1, _, _, _ = st._run(y0.copy(), 1024, False)
    th = 0.7
    c, s = math.cos(th), math.sin(th)
    z0 = np.array([0.3, -0.2, th, c * y0[3] - s * y0[4], s * y0[3] + c * y0[4], y0[5]])
    st2 = _stepper(robot, gait, 1024)
    z1, _, _, _ = st2._run(z0, 1024, False)
    d1 = y1[:2] - y0[:2]
    d2 = np.array([[c, s], [-s, c]]) @ (z1[:2] - z0[:2])
    np.testing.assert_allclose(d2, d1, atol=1e-12)
    assert z1[2] - z0[2] == pytest.approx(y1[2] - y0[2], abs=1e-12)


def test_coupled_normal_forces_agree_with_the_hybrid_model():
    """With a LoadGeometry the bounds mu_i S_i(qddot_b) follow the accelerations (a fixed point per step): the
    time stepper's orbit matches the hybrid model's coupled one (and differs from the uncoupled one)."""
    robot = RobotParams(load=LoadGeometry(com_height=0.04, track=0.02))
    gait = preset_gait("shifted-circle", 10.0)
    hyb = run_periodic("analytic", robot, gait)
    res = timestep_periodic(robot, gait, steps_per_period=16384)
    plain = run_periodic("analytic", RobotParams(), gait)
    assert res.converged
    err = abs(res.metrics.delta_d_over_l - hyb.metrics.delta_d_over_l)
    assert err < 2e-3 * hyb.metrics.delta_d_over_l
    assert err < 0.3 * abs(hyb.metrics.delta_d_over_l - plain.metrics.delta_d_over_l)
    assert res.trajectory.normal is not None and np.ptp(res.trajectory.normal[:, 1]) > 0.01


def test_ladder_and_observed_order():
    """The --converge ladder roughly doubles with a jitter, and the observed order of an exact c/n sequence
    is 1 (of c/n^2, 2); a sequence whose differences do not shrink has no order."""
    ns = [ladder(1000, k) for k in range(5)]
    assert ns[0] == 1000 and all(1.7 < b / a < 2.4 for a, b in zip(ns, ns[1:]))
    assert observed_order(ns[:3], [1 + 3.0 / n for n in ns[:3]]) == pytest.approx(1.0, abs=1e-6)
    assert observed_order(ns[:3], [1 + 3.0 / n ** 2 for n in ns[:3]]) == pytest.approx(2.0, abs=1e-6)
    assert observed_order(ns[:3], [1.0, 1.1, 1.0]) is None


def test_options_are_validated():
    """Bad settings are refused with the field named, never silently used."""
    for kw, name in (({"steps_per_period": 4}, "steps_per_period"), ({"refine": 0}, "refine"),
                     ({"tol": -1.0}, "tol"), ({"singular_band": float("nan")}, "singular_band"),
                     ({"steps_per_period": 1 << 20}, "max_steps_per_period"), ({"converge": 1}, "converge")):
        with pytest.raises(ValueError, match=name):
            TimestepOptions(**kw)


def test_cli_periodic_json(capsys):
    """`snake periodic --engine timestep --json` prints the common keys plus steps_per_period; with --converge the
    error estimate, observed order and levels."""
    from snake_mj.cli.main import main

    assert main(["periodic", "--engine", "timestep", "--gait", "ellipse", "--omega", "4.8", "--steps-per-period",
                 "512", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["engine"] == "timestep" and out["steps_per_period"] == 512 and len(out["slip_percent"]) == 3
    assert out["method"] == "timestep"


@pytest.mark.parametrize("argv, flag", [
    (["--engine", "analytic", "--steps-per-period", "100"], "--steps-per-period"),
    (["--engine", "smooth", "--converge"], "--converge"),
    (["--engine", "timestep", "--converge-rtol", "1e-3"], "--converge-rtol"),
    (["--engine", "timestep", "--steps-per-period", "3"], "--steps-per-period"),
    (["--engine", "timestep", "--converge", "--converge-rtol", "0"], "--converge-rtol"),
    (["--engine", "timestep", "--method", "transient"], "transient"),
])
def test_cli_refuses_misplaced_or_bad_flags(argv, flag, capsys):
    """A time-stepping flag with another engine, or a bad value, exits 2 naming it."""
    from snake_mj.cli.main import main

    assert main(["periodic", "--omega", "3.6"] + argv) == 2
    assert flag in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("gait, omega", [("shifted-circle", 3.6), ("ellipse", 4.8)])
def test_converged_time_stepper_cross_validates_the_hybrid_model(gait, omega):
    """CI's cross-validation: the converged time stepper (--converge, Richardson on the jittered ladder) agrees
    with the hybrid model to 2e-4 relative in Delta d and 0.5 points in slip %, and the hybrid value lies
    within a few of the time stepper's own error estimates."""
    robot, g = RobotParams(), preset_gait(gait, omega)
    hyb = run_periodic("analytic", robot, g)
    res = timestep_periodic(robot, g, converge=True)
    assert res.converged, res.info.get("reason")
    d = res.metrics.delta_d_over_l - hyb.metrics.delta_d_over_l
    assert abs(d) < 2e-4 * hyb.metrics.delta_d_over_l
    assert abs(d) < 5 * res.info["delta_d_error"] + 1e-6
    assert res.metrics.slip_percent == pytest.approx(hyb.metrics.slip_percent, abs=0.5)


def test_arbiter_verdict_rule_reads_the_numbers():
    """The three-method verdict: agreement within 3 error bars (or 1e-5 relative) and 0.5 slip points says the
    hybrid model is right; a larger gap says the rigid methods disagree (a defect to find), never the reverse."""
    from snake_mj.studies.arbiter import verdict

    def case(dt, slip_t, err=1e-6):
        return {"hybrid": {"compiled": {"delta_d_over_l": 1.0, "slip_percent": [10.0, 0.0, 0.0]}},
                "timestep": {"delta_d_over_l": 1.0 + dt, "slip_percent": slip_t, "delta_d_error": err,
                             "slip_percent_common": [s - 1.0 for s in slip_t], "converged": True},
                "mujoco": {"delta_d_over_l": 0.99, "slip_percent": [9.0, 0.0, 0.0],
                           "slip_percent_force": [12.0, 0.0, 0.0], "common_floor": 3e-3}}

    assert verdict(case(2e-6, [10.1, 0.0, 0.0])).startswith("the hybrid model is right")
    assert verdict(case(1e-4, [10.1, 0.0, 0.0])).startswith("the rigid methods disagree")
    assert verdict(case(0.0, [11.0, 0.0, 0.0])).startswith("the rigid methods disagree")


def test_a_point_that_does_not_converge_is_reported_not_converged():
    """A ladder none of whose levels finds its fixed point (3 periods a level on the circle gait at omega = 6,
    whose multiplier is 0.885) gives converged = False with the reason and the last period's metrics - never an
    extrapolation from nothing, never a silent result."""
    res = timestep_periodic(RobotParams(), preset_gait("circle", 6.0), converge=True, steps_per_period=1024,
                            max_steps_per_period=2048, max_periods=3, transient_periods=0)
    assert not res.converged
    assert "no level of the ladder found a periodic orbit" in res.info["reason"]
    assert res.info["failed_levels"] and math.isfinite(res.metrics.delta_d_over_l)
    assert res.as_json()["delta_d_error"] is None


def test_mujoco_slip_floor_is_measured_and_its_force_count_is_named():
    """MuJoCo's slip floor is twice the creep measured on its sticking wheels in the run (slip_creep), not a
    constant; its force count is slip_percent_force and its motion count slip_percent_common. On the circle gait
    below its onset the force count shows slip where no wheel moves (the rigid answer: no slip): slip % reports no
    wheel slipping (each 0 or null with slip_unresolved's reason)."""
    from analytic.metrics import COMMON_SLIP_FLOOR

    out = run_periodic("mujoco", RobotParams(), preset_gait("circle", 4.0), start="hybrid").as_json()
    assert out["slip_floor"] == pytest.approx(2 * out["slip_creep"], rel=1e-12)
    assert out["slip_floor"] != COMMON_SLIP_FLOOR and len(out["slip_percent_force"]) == 3
    assert out["slip_percent_force"][0] > 5.0 and out["slip_percent_common"] == [0.0, 0.0, 0.0]
    assert all(s is None and why or s == 0.0 and why is None
               for s, why in zip(out["slip_percent"], out["slip_unresolved"]))
