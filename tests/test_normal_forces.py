"""Normal forces coupled to the centre-of-mass accelerations (robot.load, physics.load_split).

The chain stands on a wheel pair per link (track t, centred on the wheel point w_i along u_i), its
centres of mass at height h: the contact loads balance the weight and the moments of gravity and of the
horizontal inertia forces about a ground point (the zero-moment point), and are split as by contacts of
equal stiffness under a rigid chain (the minimum-norm solution). Checked here:
* the static split: it sums to M g, is m_i g for equal masses on centred axles, and follows the plane
  rule for unequal masses (against a numpy least-squares solve of the contact equations);
* the axle loads along a simulated slipping orbit against an independent computation: the same
  equations solved by numpy's least squares, with the centres' accelerations by finite differences of
  the recorded positions;
* the coupled KKT system is solved exactly: slipping wheels' forces are -sgn(v_i) mu_i S_i at the
  solution's own accelerations, and Eq. 14 holds;
* Appendix A's scaling: along a no-slip motion the dynamic part is linear in h and scales as omega^2;
* h -> 0 recovers the paper's orbit; both drivers agree with a load; an axle that unloads raises.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from analytic import RobotParams, physics, preset_gait
from analytic.body_dynamics import BodyDynamics
from analytic.dynamics import dynamic_terms
from analytic.fast_kernel import simulate_fast
from analytic.gaits import wave_gait
from analytic.hybrid import HybridOptions, HybridSimulationError, initial_state, simulate
from analytic.kinematics import lateral_directions, link_centres, wheel_positions
from analytic.metrics import coulomb_violation, normal_force_ratio
from analytic.poincare import periodic_fixed_point
from analytic.robot import ChainParams, LinkParams, LoadGeometry

TRACK = 0.08  # the MuJoCo prototype's wheel pair (snake_mj.mujoco_engine.prototype)


def _loaded(robot, h: float, track: float = TRACK):
    from dataclasses import replace

    return replace(robot, load=LoadGeometry(h, track))


def _uneven(n_links: int, seed: int, h: float = 0.02) -> ChainParams:
    rng = np.random.default_rng(seed)
    links = tuple(LinkParams(rng.uniform(0.07, 0.13), rng.uniform(0.08, 0.3), rng.uniform(0.1, 0.4),
                             axle=rng.uniform(-0.5, 0.5) * 0.07) for _ in range(n_links))
    return ChainParams(links, load=LoadGeometry(h, TRACK))


def zmp_contact_loads(robot, q: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """Independent: the 2N contact loads of the minimum-norm solution of the three balance equations
    sum N_c = M g, sum N_c (X_c, Y_c) = sum m_i (g r_i - h a_i) (numpy lstsq), for link-centre
    accelerations acc (N, 2). Returns (N, 2): each axle's +u_i and -u_i wheel."""
    h, t = robot.load.com_height, robot.load.track
    w, u, r = wheel_positions(q, robot), lateral_directions(q, robot), link_centres(q, robot)
    contacts = np.concatenate([w + 0.5 * t * u, w - 0.5 * t * u])
    A = np.vstack([np.ones(len(contacts)), contacts[:, 0], contacts[:, 1]])
    m, g = robot.masses, robot.g
    f = np.r_[m.sum() * g, (m[:, None] * (g * r - h * acc)).sum(axis=0)]
    n = np.linalg.lstsq(A, f, rcond=None)[0]  # the minimum-norm solution of the underdetermined system
    N = robot.n_links
    return np.stack([n[:N], n[N:]], axis=1)


def _random_shapes(robot, rng, k: int = 6):
    n = robot.n_links + 2
    for _ in range(k):
        q = np.r_[rng.normal(size=2), rng.uniform(-3, 3), rng.uniform(-1.2, 1.2, size=n - 3)]
        yield q


def test_static_split_sums_to_the_weight_and_is_m_g_for_equal_masses():
    """At rest the axle loads carry the whole weight (sum S_i = M g) for any chain and shape; with equal
    masses on centred axles every axle carries its own link's weight m_i g in any shape (the uniform
    load satisfies the moment equations with a flat plane: sum m g r_i = m g sum w_i)."""
    rng = np.random.default_rng(1)
    zero = np.zeros
    for robot in (_loaded(RobotParams(), 0.03), _loaded(ChainParams.uniform(4), 0.05),
                  _loaded(ChainParams.uniform(5, half_length=0.08, mass=0.3), 0.02), _uneven(3, 2), _uneven(5, 3)):
        n = robot.n_links + 2
        for q in _random_shapes(robot, rng):
            S = physics.axle_loads(robot, q, zero(n), zero(n))
            assert S.sum() == pytest.approx(robot.masses.sum() * robot.g, rel=1e-13)
            equal = np.all(robot.masses == robot.masses[0]) and np.all(robot.axles == 0.0)
            if equal:
                np.testing.assert_allclose(S, robot.normal_forces, rtol=1e-12)


@pytest.mark.parametrize("robot", [_loaded(RobotParams(m0=0.3, m1=0.1, m2=0.17), 0.03), _uneven(4, 5),
                                   _loaded(ChainParams.uniform(4).replace_link(1, axle=0.05), 0.04)],
                         ids=["3-unequal-masses", "4-uneven", "4-offset-axle"])
def test_static_split_follows_the_plane_rule(robot):
    """Unequal masses (or an offset axle) under a rigid chain: the static axle loads are the minimum-norm
    (equal-stiffness, plane of deflection) solution of the balance equations - numpy's least squares on the
    2N contacts gives the same - and they differ from m_i g (a consequence of the rigid chain: a heavy
    link's weight is shared by its neighbours' wheels)."""
    rng = np.random.default_rng(7)
    n = robot.n_links + 2
    far = 0.0
    for q in _random_shapes(robot, rng):
        S = physics.axle_loads(robot, q, np.zeros(n), np.zeros(n))
        ref = zmp_contact_loads(robot, q, np.zeros((robot.n_links, 2))).sum(axis=1)
        np.testing.assert_allclose(S, ref, rtol=1e-11, atol=1e-13 * robot.g)
        far = max(far, float(np.max(np.abs(S / robot.normal_forces - 1.0))))
    assert far > 0.05  # not m_i g


def _uniform_samples(traj, T: float, per_period: int):
    """Indices of the recorded uniform grid samples (no event sample), in time order, and the grid step."""
    dt = T / per_period
    k = np.round(traj.t / dt)
    on = np.flatnonzero(np.abs(traj.t - k * dt) < 1e-12 * T)
    _, first = np.unique(traj.t[on], return_index=True)
    idx = on[first]
    return idx, dt


@pytest.mark.parametrize("name,robot,gait", [
    ("sc-10-h0.2l", _loaded(RobotParams(), 0.02), preset_gait("shifted-circle", 10.0)),
    ("el-4.8-h0.4l", _loaded(RobotParams(), 0.04), preset_gait("ellipse", 4.8)),
    ("N4-uneven", _uneven(4, 11, h=0.03), wave_gait(3, 0.5, 1.0, 5.0)),
])
def test_axle_loads_along_an_orbit_equal_an_independent_zmp_solution(name, robot, gait):
    """Trajectory.normal (S_i, from the drivers' KKT solve) at samples of a simulated period with slipping
    wheels equals an independent computation: the balance equations solved by numpy's least squares over
    the 2N contacts, with the link-centre accelerations by fourth-order central differences of the
    recorded positions (stencils inside one mode only). Measured agreement ~1e-9 of m_i g."""
    T = gait.period
    per = 2048
    y0 = initial_state(robot, gait)
    run = simulate_fast(robot, gait, 0.0, T, y0, options=HybridOptions(samples_per_period=per))
    tr = run.trajectory
    assert tr.normal is not None and tr.slipping.any()
    idx, dt = _uniform_samples(tr, T, per)
    r = np.array([link_centres(q, robot) for q in tr.q[idx]])  # (S, N, 2)
    ev = np.array([e["t"] for e in run.events])
    worst, checked = 0.0, 0
    for j in range(2, len(idx) - 2, 7):
        t_lo, t_hi = tr.t[idx[j - 2]], tr.t[idx[j + 2]]
        if np.any((ev > t_lo - 1e-12) & (ev < t_hi + 1e-12)):
            continue  # an event inside the stencil: the acceleration jumps there
        acc = (-r[j + 2] + 16 * r[j + 1] - 30 * r[j] + 16 * r[j - 1] - r[j - 2]) / (12 * dt * dt)
        ref = zmp_contact_loads(robot, tr.q[idx[j]], acc).sum(axis=1)
        worst = max(worst, float(np.max(np.abs(tr.normal[idx[j]] - ref) / robot.normal_forces)))
        checked += 1
    assert checked > 100
    assert worst < 1e-6, worst
    # and the dynamic part is not negligible here: the check can see it
    assert np.max(np.abs(tr.normal / robot.normal_forces - 1.0)) > 0.01 or name == "N4-uneven"


@pytest.mark.parametrize("robot", [_loaded(RobotParams(m0=0.3, m1=0.1, mu1=0.3), 0.03), _uneven(4, 21, h=0.04)],
                         ids=["3-links", "4-links"])
def test_coupled_kkt_system_is_solved_exactly_in_every_mode(robot):
    """physics.evaluate with a LoadGeometry, every stick/slip mode at random states: the axle loads it
    reports are those of its own accelerations (physics.axle_loads at (q, qdot, qddot)), every slipping
    wheel's force is exactly -sgn(v_i) mu_i S_i (the load moved into the KKT matrix, no iteration), the
    reported bound is mu_i S_i, and Eq. 14's body rows hold with those forces."""
    rng = np.random.default_rng(3)
    N = robot.n_links
    gait = preset_gait("shifted-circle", 6.0) if N == 3 else wave_gait(3, 0.5, 1.0, 6.0)
    dyn = BodyDynamics(robot, gait)
    for mode in itertools.product((0, 1, -1), repeat=N):
        if mode.count(0) > physics.MAX_STICK:
            continue
        for _ in range(2):
            t = rng.uniform(0, 1)
            y = rng.normal(size=6) * [1, 1, 3, 0.3, 0.3, 3]
            qdd_b, lam, _, _ = dyn.evaluate(t, y, mode)
            S, bound = dyn.out[6, :N].copy(), dyn.out[5, :N].copy()
            qs, qds, qdds = gait.shape(t)
            q, qd, qdd = np.r_[y[:3], qs], np.r_[y[3:], qds], np.r_[qdd_b, qdds]
            np.testing.assert_allclose(S, physics.axle_loads(robot, q, qd, qdd), rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(bound, robot.mus * S, rtol=1e-15)
            for i in range(N):
                if mode[i] != 0:
                    assert lam[i] == pytest.approx(-mode[i] * robot.mus[i] * S[i], rel=1e-14)
            terms = dynamic_terms(q, qd, robot)
            resid = terms.M[:3] @ qdd + terms.B[:3] - terms.W[:, :3].T @ lam
            assert np.max(np.abs(resid)) < 1e-12 * (1 + np.max(np.abs(terms.B[:3]))), (mode, resid)


def _no_slip_normals(h: float, omega: float) -> np.ndarray:
    robot = _loaded(RobotParams(), h)
    res = periodic_fixed_point(robot, preset_gait("shifted-circle", omega), floquet=False,
                               options=HybridOptions(samples_per_period=64))
    assert res.converged and res.info["method"] == "exact-all-stick" and max(res.metrics.slip_percent) == 0.0
    tr = res.trajectory
    return tr.normal[np.unique(tr.t, return_index=True)[1]]


def test_dynamic_part_is_linear_in_h_and_scales_as_omega_squared_on_a_no_slip_orbit():
    """Appendix A: along the no-slip orbit (shifted circle below onset, all wheels sticking) the velocities
    scale as omega and the accelerations as omega^2 at a fixed phase, and the shape does not depend on the
    normal forces; the balance equations are linear in h a_i, so N_i - m_i g = h omega^2 F_i(phase) for the
    paper's equal masses. Measured at h = 1, 2 cm and omega = 1.2, 2.4 rad/s."""
    mg = RobotParams().normal_forces
    base = (_no_slip_normals(0.01, 1.2) - mg) / (0.01 * 1.2**2)
    assert np.max(np.abs(base)) > 1e-4 * mg.max()  # a dynamic part to scale
    for h, w in ((0.02, 1.2), (0.01, 2.4), (0.02, 2.4)):
        scaled = (_no_slip_normals(h, w) - mg) / (h * w * w)
        np.testing.assert_allclose(scaled, base, rtol=0, atol=1e-9 * np.max(np.abs(base)))


def test_zero_com_height_recovers_the_papers_orbit():
    """h -> 0 with the paper's equal masses and centred axles: the axle loads are m_i g (to round-off), so
    the orbit is the paper's (load=None) one - shifted circle at omega = 10 (every wheel slips, so the
    bounds matter): Delta d / l, Delta theta and slip % agree to 1e-9; with h = 1e-4 l the change is small
    and grows linearly in h (doubling h doubles it, to 5 %)."""
    gait = preset_gait("shifted-circle", 10.0)
    ref = periodic_fixed_point(RobotParams(), gait, floquet=False)
    out = {}
    for h in (0.0, 1e-5, 2e-5):
        res = periodic_fixed_point(_loaded(RobotParams(), h), gait, floquet=False)
        assert res.converged
        out[h] = np.r_[res.metrics.delta_d_over_l, res.metrics.delta_theta, res.metrics.slip_percent]
    a = np.r_[ref.metrics.delta_d_over_l, ref.metrics.delta_theta, ref.metrics.slip_percent]
    np.testing.assert_allclose(out[0.0], a, rtol=0, atol=1e-9)
    d1, d2 = out[1e-5][:2] - a[:2], out[2e-5][:2] - a[:2]
    assert 0 < abs(d1[0]) < 1e-3
    np.testing.assert_allclose(d2, 2 * d1, rtol=0.05)
    assert ref.info["normal_force_ratio"] == [[1.0, 1.0]] * 3


LOADED_CASES = {
    "sc-3.6-h0.2l": (_loaded(RobotParams(), 0.02), preset_gait("shifted-circle", 3.6)),
    "sc-10-h0.4l": (_loaded(RobotParams(), 0.04), preset_gait("shifted-circle", 10.0)),
    "el-4.8-h0.2l-uneven": (_loaded(RobotParams(m0=0.25, m2=0.12, mu1=0.3), 0.02), preset_gait("ellipse", 4.8)),
    "N4-uneven": (_uneven(4, 11, h=0.03), wave_gait(3, 0.5, 1.0, 5.0)),
}


@pytest.mark.parametrize("name", list(LOADED_CASES))
def test_compiled_driver_equals_reference_with_a_load(name):
    """simulate_fast and simulate with coupled normal forces over 2 periods: the same event sequence,
    event times to 1e-8 T, end state to 1e-9 (l, l omega units), the axle loads at the end to 1e-9 m_i g,
    and both trajectories obey the friction law against mu_i N_i(t)."""
    robot, gait = LOADED_CASES[name]
    T, l, w = gait.period, robot.length_scale, gait.omega
    y0 = initial_state(robot, gait)
    opts = HybridOptions(samples_per_period=16)
    ref = simulate(robot, gait, 0.0, 2 * T, y0, options=opts)
    fast = simulate_fast(robot, gait, 0.0, 2 * T, y0, options=opts)
    assert [(e["from"], e["to"]) for e in fast.events] == [(e["from"], e["to"]) for e in ref.events]
    assert ref.events
    np.testing.assert_allclose([e["t"] for e in fast.events], [e["t"] for e in ref.events], rtol=0, atol=1e-8 * T)
    scale = np.array([l, l, 1.0, l * w, l * w, w])
    np.testing.assert_allclose(fast.y_end / scale, ref.y_end / scale, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.trajectory.normal[-1] / robot.normal_forces,
                               ref.trajectory.normal[-1] / robot.normal_forces, rtol=0, atol=1e-9)
    for run in (ref, fast):
        assert coulomb_violation(run.trajectory, robot, w) < 1e-6
        assert run.trajectory.normal.shape == run.trajectory.lam.shape


@pytest.mark.parametrize("sim", [simulate, simulate_fast], ids=["reference", "compiled"])
def test_an_axle_that_unloads_raises(sim):
    """Centres of mass far above a narrow track (h = 3 l, t = 0.2 l) at a fast gait (shifted circle,
    omega = 10): the moment of the inertia forces outgrows the weight's and axle 0's load reaches zero in
    the first period - the chain would tip, which is outside the model. Both drivers stop there, at the
    same instant, with a HybridSimulationError naming the axle and the time, and the load there is
    indeed down to ~0 (located by the axle-load event, not noticed afterwards), and positive before."""
    robot = _loaded(RobotParams(), 0.3, track=0.02)
    gait = preset_gait("shifted-circle", 10.0)
    with pytest.raises(HybridSimulationError, match=r"axle \d unloads") as info:
        sim(robot, gait, 0.0, 2 * gait.period, initial_state(robot, gait))
    err = info.value
    assert 0.0 < err.t < gait.period
    i = int(str(err).split("axle ")[1][0])
    dyn = BodyDynamics(robot, gait)
    dyn.evaluate(err.t, err.y, err.mode)
    assert abs(dyn.out[6, i] / robot.normal_forces[i]) < 1e-6
    before = sim(robot, gait, 0.0, err.t - 1e-4 * gait.period, initial_state(robot, gait)).trajectory
    assert before.normal[:, i].min() > 0.0  # loaded until then: the event found the first zero


def test_periodic_results_report_the_normal_force_ratio():
    """Every analytic periodic result carries info["normal_force_ratio"] ([min, max] of N_i / m_i g per
    axle over the measured period, also in as_json): [1, 1] without a load, the recorded range with one."""
    from analytic.periodic import periodic_solution

    gait = preset_gait("shifted-circle", 3.6)
    robot = _loaded(RobotParams(), 0.02)
    for res in (periodic_fixed_point(robot, gait, floquet=False), periodic_solution(robot, gait)):
        assert res.converged
        ratio = res.info["normal_force_ratio"]
        assert ratio == normal_force_ratio(res.trajectory.window(res.trajectory.t[-1] - gait.period,
                                                                 res.trajectory.t[-1]), robot)
        assert res.as_json()["normal_force_ratio"] == ratio
        assert all(lo < 1.0 < hi for lo, hi in ratio)
    assert periodic_solution(RobotParams(), gait).info["normal_force_ratio"] == [[1.0, 1.0]] * 3
