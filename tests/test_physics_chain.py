"""The N-link hybrid physics (analytic.physics) checked from first principles.

* the three-link case against the old closed form (tests/three_link_closed_form.py, commit 7541276);
* M and B against finite differences of the Lagrangian T = 1/2 sum m_i |rdot_i|^2 + I_i psidot_i^2,
  built only from analytic.kinematics' link centres and headings, for N = 2 .. 5 uneven chains;
* W and Wdot qdot against finite differences of the wheel positions projected on u_i;
* which stick sets are admissible (k <= 3 independent rows), kinematic singularities of a stick set,
  uniqueness of the Coulomb-consistent mode for N wheels at rest;
* SE(2) invariance, the energy balance, a symmetry that forces zero net rotation, the N = 2 chain.
Seeds are fixed; nothing here depends on the order the tests run in.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from analytic import RobotParams, physics, preset_gait
from analytic.body_dynamics import BodyDynamics
from analytic.dynamics import dynamic_terms, kinetic_energy
from analytic.fast_kernel import simulate_fast
from analytic.gaits import FourierGait, wave_gait
from analytic.hybrid import HybridOptions, initial_state, simulate
from analytic.kinematics import (
    body_constraint_singular_values,
    lateral_directions,
    link_centres,
    link_headings,
    wheel_positions,
)
from analytic.periodic import body_frame_velocity
from analytic.robot import ChainParams, LinkParams, spatial_order
from tests.three_link_closed_form import ThreeLinkClosedForm

ALL_MODES_3 = list(itertools.product((0, 1, -1), repeat=3))


def _d4(f, e):
    """Fourth-order central difference of f at 0 (truncation ~e^4, roundoff ~eps/e)."""
    return (-f(2 * e) + 8 * f(e) - 8 * f(-e) + f(-2 * e)) / (12 * e)


def uneven_chain(n_links: int, seed: int) -> ChainParams:
    """A chain with different half-lengths, masses, explicit inertias, Coulomb coefficients and
    wheel axles off the link centres (so that centres, wheels and rods all differ)."""
    rng = np.random.default_rng(seed)
    links = []
    for _ in range(n_links):
        L = rng.uniform(0.06, 0.14)
        links.append(LinkParams(L, rng.uniform(0.08, 0.3), rng.uniform(0.1, 0.5),
                                inertia=rng.uniform(2e-4, 1.5e-3), axle=rng.uniform(-0.6, 0.6) * L))
    return ChainParams(tuple(links))


# ---------------------------------------------------------------- (a) three links: the old closed form

ROBOTS_3 = {
    "paper": RobotParams(),
    "eta0.5-uneven-mu": RobotParams(h=0.05, m0=0.3, m1=0.1, m2=0.2, mu0=0.1, mu1=0.5, mu2=0.3),
    "eta1.5": RobotParams(h=0.15, m0=0.255, mu0=0.4, mu1=0.15, mu2=0.25),
    "light-body": RobotParams(h=0.08, l=0.12, m0=0.05, m1=0.4, m2=0.17, mu0=0.5, mu1=0.5, mu2=0.1),
}


@pytest.mark.parametrize("name", list(ROBOTS_3))
def test_three_link_physics_equals_old_closed_form_in_all_27_modes(name):
    """physics.evaluate (M, B, W from the kinetic energy, KKT solve) reproduces the old three-link
    closed form: body accelerations, wheel forces, slip velocities and slip accelerations in every
    stick/slip mode at random states and times, to 1e-12 relative (what the rewrite promised)."""
    r = ROBOTS_3[name]
    rng = np.random.default_rng(sum(map(ord, name)))
    floors = (1.0, float(r.friction_bounds.max()), r.l, 1.0)  # units of qddot_b, Lambda, v, vdot
    for gait in (preset_gait("ellipse", 4.3), preset_gait("shifted-circle", 7.1)):
        geo, gp = physics.pack_chain(r), physics.pack_gait(gait)
        work, out = physics.make_work(geo), physics.output_buffer(geo)
        old = ThreeLinkClosedForm(r, gait)
        for mode in ALL_MODES_3:
            for _ in range(3):
                t = rng.uniform(0.0, 2.0)
                y = rng.normal(size=6) * [1.0, 1.0, 3.0, 0.5, 0.5, 5.0]
                assert physics.evaluate(geo, gp, t, y, np.array(mode, np.int64), out, work), mode
                new = (out[0, :3], out[1, :3], out[2, :3], out[3, :3])
                for label, a, b, floor in zip(("qddot_b", "Lambda", "v", "vdot"), new, old.evaluate(t, y, mode),
                                              floors):
                    err = np.max(np.abs(a - b))
                    assert err <= 1e-12 * (np.max(np.abs(b)) + floor), (label, mode, err)
            # The joint torques are new (the old form had none): Eq. 14's shape rows, checked via energy below.


@pytest.mark.parametrize("name", list(ROBOTS_3))
def test_three_link_constraint_rows_equal_old_closed_form(name):
    """BodyDynamics.constraint_rows (W_b, W_s qdot_s, M_bb) equals the old closed form's."""
    r = ROBOTS_3[name]
    rng = np.random.default_rng(7 + len(name))
    gait = preset_gait("shifted-circle", 5.0)
    new, old = BodyDynamics(r, gait), ThreeLinkClosedForm(r, gait)
    for _ in range(10):
        t, y = rng.uniform(0, 2), rng.normal(size=6)
        for a, b in zip(new.constraint_rows(t, y), old.constraint_rows(t, y)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-14 * (1 + np.max(np.abs(b))))


# ---------------------------------------------------------------- (b) M and B from the Lagrangian

def test_chain_geometry_is_the_documented_chain():
    """The kinematics the Lagrangian below is built from describes a chain: consecutive links (head to
    tail) meet at their ends, heading(j+1-th) = heading(j-th) + phi_j, the wheel sits `axle` ahead of
    its link's centre, and link 0 is the body frame (x, y, theta). Without this the finite-difference
    checks would only compare the code with itself."""
    rng = np.random.default_rng(5)
    for n_links in (2, 3, 4, 5, 8):
        ch = uneven_chain(n_links, seed=n_links)
        order = spatial_order(n_links)
        L, ax = ch.half_lengths, ch.axles
        for _ in range(3):
            q = rng.normal(size=n_links + 2)
            r, psi, w = link_centres(q, ch), link_headings(q, ch), wheel_positions(q, ch)
            e = np.stack([np.cos(psi), np.sin(psi)], axis=1)
            np.testing.assert_allclose(r[0], q[:2], atol=1e-15)
            assert psi[0] == pytest.approx(q[2], abs=1e-15)
            for s in range(n_links - 1):
                a, b = order[s], order[s + 1]  # a is ahead of b
                np.testing.assert_allclose(r[a] - L[a] * e[a], r[b] + L[b] * e[b], atol=1e-14)
                assert psi[b] - psi[a] == pytest.approx(q[3 + s], abs=1e-14)
            np.testing.assert_allclose(w, r + ax[:, None] * e, atol=1e-15)


def kinetic_energy_from_positions(q, qd, robot) -> float:
    """T = 1/2 sum_i (m_i |rdot_i|^2 + I_i psidot_i^2), the velocities differentiated numerically
    from the link centres and headings of analytic.kinematics along q + s qdot."""
    rdot = _d4(lambda s: link_centres(q + s * qd, robot), 1e-3)
    psid = _d4(lambda s: link_headings(q + s * qd, robot), 1e-3)
    return 0.5 * float(np.sum(robot.masses * np.sum(rdot**2, axis=1)) + np.sum(robot.inertias * psid**2))


def mass_matrix_from_lagrangian(q, robot):
    """M_ij = d^2 T / d qdot_i d qdot_j by polarisation (T is quadratic in qdot)."""
    n = len(q)
    E = np.eye(n)
    M = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            M[i, j] = M[j, i] = (kinetic_energy_from_positions(q, E[i] + E[j], robot)
                                 - kinetic_energy_from_positions(q, E[i] - E[j], robot)) / 2
    return M


def bias_from_lagrangian(q, qd, robot):
    """B = d/dt(dT/dqdot) - dT/dq at qddot = 0: (dM/dq . qdot) qdot - 1/2 qdot^T dM/dq qdot."""
    n = len(q)
    dM = np.empty((n, n, n))
    for k in range(n):
        dM[k] = _d4(lambda s, k=k: mass_matrix_from_lagrangian(q + s * np.eye(n)[k], robot), 1e-3)
    Mdot = np.einsum("lij,l->ij", dM, qd)
    return Mdot @ qd - 0.5 * np.einsum("kij,i,j->k", dM, qd, qd)


@pytest.mark.parametrize("n_links", [2, 3, 4, 5])
def test_mass_and_bias_from_the_lagrangian(n_links):
    """M(q) and B(q, qdot) of dynamic_terms (physics.chain_terms) are the Euler-Lagrange terms of the
    kinetic energy of N rigid links, for uneven lengths, masses, inertias and axles (the axle must not
    enter M: T is the links' energy, not the wheels')."""
    ch = uneven_chain(n_links, seed=100 + n_links)
    rng = np.random.default_rng(n_links)
    n = n_links + 2
    for _ in range(2):
        q, qd = rng.normal(size=n), rng.normal(size=n)
        terms = dynamic_terms(q, qd, ch)
        M_fd = mass_matrix_from_lagrangian(q, ch)
        np.testing.assert_allclose(terms.M, M_fd, rtol=0, atol=1e-11 * np.max(np.abs(M_fd)))
        np.testing.assert_allclose(terms.M, terms.M.T, rtol=0, atol=0)
        assert np.all(np.linalg.eigvalsh(terms.M) > 0)
        B_fd = bias_from_lagrangian(q, qd, ch)
        unit = np.max(np.abs(M_fd)) * (qd @ qd)  # B ~ M qdot^2; the nested differences leave ~1e-11 of it
        np.testing.assert_allclose(terms.B, B_fd, rtol=0, atol=1e-9 * unit)


# ---------------------------------------------------------------- (c) W and Wdot qdot from the wheels

def lateral_velocity_from_positions(q, qd, robot):
    """v_i = u_i . d/dt w_i, the wheel velocity (numerical, along q + s qdot) across its link."""
    wdot = _d4(lambda s: wheel_positions(q + s * qd, robot), 1e-3)
    return np.einsum("ij,ij->i", lateral_directions(q, robot), wdot)


@pytest.mark.parametrize("n_links", [2, 3, 4, 5])
def test_constraint_rows_from_wheel_positions(n_links):
    """W (Eq. 4) is the Jacobian of the wheel contact points projected on u_i, and Wdot qdot (Eq. 15)
    the rate of change of v_i = W(q) qdot along q + s qdot (qddot = 0), both from finite differences of
    analytic.kinematics.wheel_positions, for chains with axles off the link centres."""
    ch = uneven_chain(n_links, seed=200 + n_links)
    rng = np.random.default_rng(50 + n_links)
    n = n_links + 2
    for _ in range(3):
        q, qd = rng.normal(size=n), rng.normal(size=n)
        terms = dynamic_terms(q, qd, ch)
        W_fd = np.stack([lateral_velocity_from_positions(q, e, ch) for e in np.eye(n)], axis=1)
        np.testing.assert_allclose(terms.W, W_fd, rtol=0, atol=1e-11)
        np.testing.assert_allclose(terms.v, lateral_velocity_from_positions(q, qd, ch), rtol=0, atol=1e-11)
        wdq_fd = _d4(lambda s, q=q, qd=qd: lateral_velocity_from_positions(q + s * qd, qd, ch), 1e-3)
        np.testing.assert_allclose(terms.Wdot_qdot, wdq_fd, rtol=0, atol=2e-8 * (1 + np.max(np.abs(wdq_fd))))


# ---------------------------------------------------------------- (d) admissible stick sets

def _kernel(robot, gait):
    geo, gp = physics.pack_chain(robot), physics.pack_gait(gait)
    return geo, gp, physics.make_work(geo), physics.output_buffer(geo)


def _rest_gait(n_joints: int, rng, omega: float = 4.0) -> FourierGait:
    """A 2-harmonic cosine gait: every phi_j has zero rate at t = 0, so with the body at rest every wheel
    is at rest there (the case where more than three wheels could be asked to stick)."""
    return FourierGait(tuple(rng.normal(size=n_joints) * 0.5), tuple((0.0, 0.0) for _ in range(n_joints)),
                       tuple(map(tuple, rng.normal(size=(n_joints, 2)) * 0.4)), omega)


def _projection_by_lstsq(geo, gp, t, y, mode, work):
    """project_to_sticking written with numpy: the least kinetic-energy change of qdot_b (M_bb-orthogonal)
    that zeroes the sticking wheels' lateral velocities, through numpy's lstsq (least norm where the
    rows are dependent)."""
    physics.terms(geo, gp, t, y, work)
    vec, W, M = work[0], work[2], work[3]
    n = geo.shape[0] + 2
    stick = [i for i, c in enumerate(mode) if c == 0]
    Ws, r = W[stick, :3], W[stick, :n] @ vec[physics.ROW_QD, :n]
    MinvWt = np.linalg.solve(M[:3, :3], Ws.T)
    corr = MinvWt @ np.linalg.lstsq(Ws @ MinvWt, r, rcond=None)[0]
    out = y.copy()
    out[3:] -= corr
    return out


@pytest.mark.parametrize("n_links", [3, 4, 5])
def test_projection_onto_the_sticking_constraints(n_links):
    """project_to_sticking (its own small solves, no LAPACK, on the hot path of mode selection) moves
    qdot_b so that every sticking wheel's lateral velocity is 0, by the least kinetic-energy change, as
    numpy's lstsq formula does (to round-off, 1e-11 relative), for every stick set of 1-3 wheels at random states; and
    with the same wheel listed twice in effect (two collinear axles: rank-deficient rows) it gives
    numpy's least-norm correction, not NaN."""
    rng = np.random.default_rng(7 + n_links)
    robot = ChainParams.uniform(n_links)
    gait = wave_gait(n_links - 1, 0.6, 1.1, 4.0)
    geo, gp, work, out = _kernel(robot, gait)
    n = n_links + 2
    for _ in range(4):
        t = float(rng.uniform(0, gait.period))
        y = np.concatenate([rng.normal(size=3) * [0.05, 0.05, 1.0], rng.normal(size=3) * 0.3])
        for k in (1, 2, 3):
            for stick in itertools.combinations(range(n_links), k):
                mode = np.array([0 if i in stick else 1 for i in range(n_links)], np.int64)
                got = physics.project_to_sticking(geo, gp, t, y, mode, work)
                want = _projection_by_lstsq(geo, gp, t, y, mode, work)
                np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-12)  # round-off of two solvers
                physics.terms(geo, gp, t, got, work)
                v = work[2][list(stick), :n] @ work[0][physics.ROW_QD, :n]
                assert np.max(np.abs(v)) < 1e-12
    # Rank-deficient rows: a straight chain (all phi = 0) has every axle perpendicular to one line, so
    # the lateral rows of wheels 0, 1, 2 span only two directions of (xdot, ydot, thetadot).
    straight = FourierGait((0.0,) * (n_links - 1), tuple((0.0,) for _ in range(n_links - 1)),
                           tuple((0.0,) for _ in range(n_links - 1)), 4.0)
    geo, gp, work, out = _kernel(robot, straight)
    y = np.array([0.0, 0.0, 0.3, 0.2, -0.1, 0.7])
    mode = np.array([0, 0, 0] + [1] * (n_links - 3), np.int64)
    got = physics.project_to_sticking(geo, gp, 0.0, y, mode, work)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, _projection_by_lstsq(geo, gp, 0.0, y, mode, work), rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("n_links", [4, 5])
def test_more_than_three_sticking_wheels_are_never_admissible(n_links):
    """With N = 4, 5 wheels: evaluate() refuses every mode with more than 3 sticking wheels (4 rows on
    3 body velocities: statically indeterminate), accepts every generic set of <= 3, and select_mode,
    offered all wheels at rest with a friction so high that sticking is always within bounds, still
    returns at most 3 sticking wheels, Coulomb-consistent."""
    rng = np.random.default_rng(n_links)
    opts = HybridOptions()
    for trial in range(3):
        ch = uneven_chain(n_links, seed=300 + trial)
        gait = _rest_gait(n_links - 1, rng)
        geo, gp, work, out = _kernel(ch, gait)
        y = np.r_[rng.normal(size=3), 0.0, 0.0, 0.0]
        for mode in itertools.product((0, 1, -1), repeat=n_links):
            k = mode.count(0)
            ok = physics.evaluate(geo, gp, 0.1, y, np.array(mode, np.int64), out, work)
            assert ok == (k <= physics.MAX_STICK), mode
        sticky = ChainParams(tuple(LinkParams(k.half_length, k.mass, 5.0, k.inertia, k.axle) for k in ch.links))
        for rob in (ch, sticky):
            geo, gp, work, out = _kernel(rob, gait)
            assert np.all(np.abs(BodyDynamics(rob, gait).evaluate(0.0, y, (1,) * n_links)[2]) < 1e-15)  # all rest
            prev = np.zeros(n_links, np.int64)
            prev[0] = physics.NO_MODE
            mode, bad = physics.select_mode(geo, gp, opts.as_array(), 0.0, y, prev, out, work, 1.0)
            assert list(mode).count(0) <= 3 and bad <= opts.consistency_tol, (mode, bad)
            # and never a sticking set with dependent rows
            stick = [i for i in range(n_links) if mode[i] == 0]
            if stick:
                q = np.r_[y[:3], gait.shape(0.0)[0]]
                assert body_constraint_singular_values(q, rob, stick).min() > 1e-6


@pytest.mark.parametrize("n_links", [3, 4, 5])
def test_consistent_mode_is_unique_and_selected(n_links):
    """With every wheel at rest, exactly one admissible stick/slip assignment is Coulomb-consistent
    (sticking forces within mu_i N_i, wheels leaving rest accelerate along their slip): the friction law
    is a convex dissipation, so the accelerations are unique. select_mode finds that one."""
    rng = np.random.default_rng(40 + n_links)
    opt = HybridOptions().as_array()
    for trial in range(5):
        ch = uneven_chain(n_links, seed=400 + 10 * n_links + trial)
        gait = _rest_gait(n_links - 1, rng)
        geo, gp, work, out = _kernel(ch, gait)
        y = np.r_[rng.normal(size=3), 0.0, 0.0, 0.0]
        rest = np.ones(n_links, np.bool_)
        consistent = [m for m in itertools.product((0, 1, -1), repeat=n_links)
                      if physics.violation(geo, gp, opt, 0.0, y, np.array(m, np.int64), rest, out, work) <= 0.0]
        assert len(consistent) == 1, consistent
        prev = np.zeros(n_links, np.int64)
        prev[0] = physics.NO_MODE
        mode, bad = physics.select_mode(geo, gp, opt, 0.0, y, prev, out, work, 1.0)
        assert tuple(int(c) for c in mode) == consistent[0] and bad == 0.0


def test_stick_set_loses_rank_where_its_axle_lines_meet():
    """Kinematic singularities for any N: a stick set is singular where its rows of W_b (on the body
    velocity) lose rank, i.e. where the sticking wheels' axle lines meet in one point (or are parallel):
    the body can turn about that point with none of them slipping.
    (i) Straight 4-chain: all axles parallel, every 3-set has rank 2: evaluate() refuses it; 2-sets stay
        independent and are accepted. (ii) Uniform 4-chain bent into an arc (equal joint angles): every
        link is a chord of one circle, so all axle lines pass through its centre: every 3-set loses rank
        (body_constraint_singular_values ~1e-16) - evaluate() refuses it or returns forces beyond any
        Coulomb bound (it only detects an exactly zero pivot), and select_mode, with all wheels at rest
        there, picks no such set. (iii) A generic bent shape is regular. (iv) An uneven chain: the
        root of det W_b of a 3-set found numerically is a rank loss of that set only."""
    ch = ChainParams.uniform(4)
    gait = wave_gait(3, 0.5, 0.0, 3.0)  # lag 0: phi_j(t) = 0.5 sin(3 t) for all j - straight at t = 0
    geo, gp, work, out = _kernel(ch, gait)
    y = np.array([0.1, -0.2, 0.3, 0.05, 0.0, 0.2])
    sets3, sets2 = list(itertools.combinations(range(4), 3)), list(itertools.combinations(range(4), 2))

    def mode_of(S):
        mode = np.ones(4, np.int64)
        mode[list(S)] = 0
        return mode

    q_straight = np.r_[y[:3], gait.shape(0.0)[0]]
    for S in sets3:
        assert not physics.evaluate(geo, gp, 0.0, y, mode_of(S), out, work), S
        assert body_constraint_singular_values(q_straight, ch, S).min() < 1e-14
    for S in sets2:
        assert physics.evaluate(geo, gp, 0.0, y, mode_of(S), out, work), S
        assert body_constraint_singular_values(q_straight, ch, S).min() > 0.3

    t_arc = 0.5
    q_arc = np.r_[y[:3], gait.shape(t_arc)[0]]
    bound = ch.friction_bounds.max()
    for S in sets3:
        assert body_constraint_singular_values(q_arc, ch, S).min() < 1e-14
        ok = physics.evaluate(geo, gp, t_arc, y, mode_of(S), out, work)
        assert not ok or np.abs(out[1, :4]).max() > 1e6 * bound, S
    for S in sets2:
        assert body_constraint_singular_values(q_arc, ch, S).min() > 0.1
    y_rest = np.r_[y[:3], 0.0, 0.0, 0.0]
    arc_gait = FourierGait((0.5,) * 3, ((0.0,),) * 3, ((0.3,),) * 3, 3.0)  # arc at t = 0 with phidot = 0
    geo, gp, work, out = _kernel(ch, arc_gait)
    prev = np.zeros(4, np.int64)
    prev[0] = physics.NO_MODE
    mode, bad = physics.select_mode(geo, gp, HybridOptions().as_array(), 0.0, y_rest, prev, out, work, 1.0)
    assert list(mode).count(0) <= 2 and bad == 0.0, mode

    geo, gp, work, out = _kernel(ch, wave_gait(3, 0.5, 1.0, 3.0))
    for S in sets3:  # generic shape: phi = 0.5 sin(1.5 - j)
        assert physics.evaluate(geo, gp, 0.5, y, mode_of(S), out, work)
        assert np.abs(out[1, :4]).max() < 100 * bound

    S = [0, 1, 3]
    ch = uneven_chain(4, seed=9)

    def shape(p):
        return np.array([0, 0, 0.3, p, 0.9, -0.4])

    def det(p):
        return np.linalg.det(dynamic_terms(shape(p), np.zeros(6), ch).W[S, :3])

    grid = np.linspace(-3.0, 3.0, 121)
    vals = [det(p) for p in grid]
    roots = [brentq(det, a, b, xtol=1e-15) for a, b, fa, fb in zip(grid, grid[1:], vals, vals[1:]) if fa * fb < 0]
    assert roots
    for p in roots:
        sv = body_constraint_singular_values(shape(p), ch, S)
        assert sv.min() < 1e-12 * sv.max()
        others = [T for T in sets3 if list(T) != S]
        assert min(body_constraint_singular_values(shape(p), ch, T).min() for T in others) > 1e-4
        assert body_constraint_singular_values(shape(p + 0.3), ch, S).min() > 1e-3


# ---------------------------------------------------------------- (e) SE(2) invariance, energy balance

CHAIN4 = ChainParams.uniform(4)
WAVE4 = wave_gait(3, 0.5, 1.0, 5.0)


def test_se2_invariance_four_links():
    """A rotated and translated start of a 4-link chain gives the rotated and translated motion, with
    the same stick/slip events (gauge symmetry of the Lagrangian, the constraints and Coulomb's law)."""
    T = WAVE4.period
    y0 = initial_state(CHAIN4, WAVE4)
    a, dx, dy = 0.7, 0.3, -0.2
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    y0r = np.r_[R @ y0[:2] + [dx, dy], y0[2] + a, R @ y0[3:5], y0[5]]
    e1 = simulate(CHAIN4, WAVE4, 0, 2 * T, y0, record=False)
    e2 = simulate(CHAIN4, WAVE4, 0, 2 * T, y0r, record=False)
    assert len(e1.events) > 5
    assert [e["to"] for e in e1.events] == [e["to"] for e in e2.events]
    np.testing.assert_allclose([e["t"] for e in e2.events], [e["t"] for e in e1.events], atol=1e-9 * T)
    np.testing.assert_allclose(e2.y_end[:2], R @ e1.y_end[:2] + [dx, dy], atol=1e-10)
    assert e2.y_end[2] == pytest.approx(e1.y_end[2] + a, abs=1e-10)
    np.testing.assert_allclose(e2.y_end[3:5], R @ e1.y_end[3:5], atol=1e-9)
    assert e2.y_end[5] == pytest.approx(e1.y_end[5], abs=1e-9)


def test_energy_balance_four_links():
    """dT/dt = tau . phidot + Lambda . v along an N = 4 wave-gait run (joint power plus friction power),
    integrated over a period with stick-slip events; friction never adds energy (Lambda_i v_i <= 0)."""
    T = WAVE4.period
    run = simulate_fast(CHAIN4, WAVE4, 0.0, T, initial_state(CHAIN4, WAVE4),
                        options=HybridOptions(samples_per_period=3000))
    tr = run.trajectory
    assert len(run.events) > 5 and tr.slipping.any()
    ke = np.array([kinetic_energy(q, qd, CHAIN4) for q, qd in zip(tr.q, tr.qd)])
    friction = np.einsum("ij,ij->i", tr.lam, tr.slip_velocity)
    power = np.einsum("ij,ij->i", tr.tau, tr.qd[:, 3:]) + friction
    work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(tr.t))])
    scale = np.sum(np.abs(power[1:]) * np.diff(tr.t))
    assert np.max(np.abs((ke - ke[0]) - work)) < 1e-5 * scale
    assert np.all(friction <= 1e-9 * CHAIN4.friction_bounds.max() * CHAIN4.l * WAVE4.omega)
    assert -np.sum(friction[1:] * np.diff(tr.t)) > 0.05 * scale  # friction does real work here


# ---------------------------------------------------------------- (f) zero net rotation by symmetry

def _steady_period(robot, gait, max_periods: int = 120):
    """Run periods (compiled driver) until the body-frame section state repeats to 1e-11; returns
    (Delta theta of that period, the body-frame velocities at t = kT and kT + T/2)."""
    T = gait.period
    y, mode, prev = initial_state(robot, gait), None, None
    for k in range(max_periods):
        half = simulate_fast(robot, gait, k * T, (k + 0.5) * T, y, mode, record=False)
        run = simulate_fast(robot, gait, (k + 0.5) * T, (k + 1) * T, half.y_end, half.mode_end, record=False)
        cur = body_frame_velocity(run.y_end, robot, gait.omega)
        if prev is not None and np.max(np.abs(cur - prev)) < 1e-11:
            return run.y_end[2] - y[2], body_frame_velocity(y, robot, gait.omega), \
                body_frame_velocity(half.y_end, robot, gait.omega)
        y, mode, prev = run.y_end, run.mode_end, cur
    pytest.fail(f"no periodic orbit within {max_periods} periods")


SYMMETRIC = {
    "paper-ellipse-4.8": (RobotParams(), preset_gait("ellipse", 4.8)),
    "uniform4-wave": (CHAIN4, WAVE4),
    "uneven4-wave": (uneven_chain(4, seed=3), wave_gait(3, 0.4, 0.9, 4.0)),
    "uniform5-odd-harmonics": (ChainParams.uniform(5), FourierGait(
        (0.0,) * 4, tuple((0.4 * math.cos(j), 0.0, 0.08) for j in range(4)),
        tuple((-0.4 * math.sin(j), 0.0, 0.03) for j in range(4)), 5.0)),
}


@pytest.mark.parametrize("name", list(SYMMETRIC))
def test_half_period_mirror_gait_has_zero_net_rotation(name):
    """A gait with phi(t + T/2) = -phi(t) (zero offsets, odd harmonics only) is, half a period later, the
    mirror image of itself about the body link's axis. Reflection maps every link to itself (no
    relabelling), so it is a symmetry of the dynamics for ANY chain - uniform or not - and of Coulomb's
    law. The periodic orbit is unique, so its state at T/2 is the mirror of its state at 0
    ((u, v, w) -> (u, -v, -w) in the body frame) and the two half periods rotate by opposite amounts:
    zero net rotation, with slip (the paper's ellipse for N = 3 with the new code, wave gaits N = 4, 5)."""
    robot, gait = SYMMETRIC[name]
    dth, xi0, xi_half = _steady_period(robot, gait)
    assert abs(dth) < 1e-9
    np.testing.assert_allclose(xi_half, xi0 * [1, -1, -1], atol=1e-9)


@pytest.mark.parametrize("robot,gait", [
    (RobotParams(), preset_gait("shifted-circle", 3.6)),  # offsets: phi(t + T/2) != -phi(t)
    (CHAIN4, FourierGait.from_harmonics((0, 0, 0), [[0.5, 0.15]] * 3, [[0, 0.5], [-1, 0.3], [-2, 0.1]], 5.0)),
], ids=["shifted-circle", "second-harmonic"])
def test_gaits_without_the_mirror_symmetry_do_rotate(robot, gait):
    """The control of the symmetry test: with offsets or an even harmonic the half-period mirror is lost
    and the steady orbit turns (by ~0.03 rad a period for the shifted circle at 3.6 rad/s)."""
    dth, _, _ = _steady_period(robot, gait)
    assert abs(dth) > 1e-3


# ---------------------------------------------------------------- (g) two links

def test_two_link_chain_same_code_both_drivers():
    """N = 2 (one joint, two wheels: the constraints leave the body one free direction) runs through the
    same physics: evaluate() solves all 9 modes, both wheels can stick, and the reference and compiled
    drivers give the same events and end state over 3 periods."""
    ch = ChainParams((LinkParams(0.1, 0.2, 0.1), LinkParams(0.08, 0.12, 0.1, axle=0.02)))
    gait = wave_gait(1, 0.7, 0.0, 15.0)
    geo, gp, work, out = _kernel(ch, gait)
    rng = np.random.default_rng(2)
    for mode in itertools.product((0, 1, -1), repeat=2):
        assert physics.evaluate(geo, gp, rng.uniform(), rng.normal(size=6), np.array(mode, np.int64), out, work)
    T = gait.period
    y0 = initial_state(ch, gait)
    np.testing.assert_allclose(dynamic_terms(np.r_[0, 0, 0, gait.shape(0)[0]], np.r_[y0[3:], gait.shape(0)[1]],
                                             ch).v, 0, atol=1e-15)  # the start sticks both wheels
    ref = simulate(ch, gait, 0, 3 * T, y0, record=False)
    fast = simulate_fast(ch, gait, 0, 3 * T, y0, record=False)
    assert len(ref.events) >= 10 and {(0, 0), (1, -1), (0, 1)} <= {e["to"] for e in ref.events}
    assert [(e["from"], e["to"]) for e in ref.events] == [(e["from"], e["to"]) for e in fast.events]
    np.testing.assert_allclose([e["t"] for e in fast.events], [e["t"] for e in ref.events], atol=1e-9 * T)
    np.testing.assert_allclose(fast.y_end, ref.y_end, atol=1e-9 * ch.l * gait.omega)
