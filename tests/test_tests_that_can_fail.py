"""Companions of tests that held by construction (issue 19, item 8: "tests that can fail").

Each test below replaces or completes an assertion that followed from the code's form or from a degenerate input
rather than from physics; its docstring names the test it completes and the bug it would catch, and where cheap the
test carries its own control: the plausible bug applied, and the check seen to fail.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic import metrics as metrics_module
from analytic.dynamics import dynamic_terms, mode_system
from analytic.metrics import cycle_metrics
from analytic.trajectory import Trajectory

# ---------------------------------------------------------------- Eq. 21 on a turning, crabbing path


def _arc_trajectory(theta0: float, turn: float, crab: float, radius: float, n: int = 2001, T: float = 2.0):
    """A body on a circle of ``radius`` whose heading theta(t) = theta0 + turn (t / T)^2 turns non-uniformly while
    its velocity points at theta + crab: r(t) = R (sin(theta + crab), -cos(theta + crab)) has rdot = R thetadot
    (cos(theta + crab), sin(theta + crab)). Closed forms over the period: Delta r is the chord, of length
    2 R sin(turn / 2) along theta0 + crab + turn / 2; the mean heading (Eq. 21) is theta0 + turn / 3."""
    t = np.linspace(0.0, T, n)
    th = theta0 + turn * (t / T) ** 2
    thd = 2 * turn * t / T**2
    q, qd = np.zeros((n, 5)), np.zeros((n, 5))
    q[:, 0], q[:, 1], q[:, 2] = radius * np.sin(th + crab), -radius * np.cos(th + crab), th
    qd[:, 0], qd[:, 1], qd[:, 2] = radius * thd * np.cos(th + crab), radius * thd * np.sin(th + crab), thd
    z3 = np.zeros((n, 3))
    return Trajectory(t, q, qd, z3, z3, np.zeros((n, 3), bool), T)


@pytest.mark.parametrize("crab", [0.25, -0.6], ids=["crab-left", "crab-right"])
def test_metrics_of_a_turning_crabbing_path_are_the_closed_forms(crab, monkeypatch):
    """Eq. 21 on a path whose heading turns non-uniformly and whose velocity is not along the heading: Delta d is
    the chord 2 R sin(Phi / 2), Delta theta = Phi, the mean heading theta0 + Phi / 3 (the time average of theta,
    not its end points' mean), so gamma = |crab + Phi / 6| (unsigned), d_p = Delta d cos(gamma), kappa =
    l Phi / Delta d, mean speed Delta d / T.

    Completes test_periodic_metrics.py::test_metrics_on_a_known_trajectory, whose straight path along a constant
    heading makes its kappa = 0 and Delta theta = 0 hold for any formula proportional to Delta theta, and its
    gamma = 0 for any way of averaging a constant theta. This one fails for a mean heading taken at the start or as
    the end points' mean (the control below: gamma off by 0.15 rad), for kappa written Delta d / (l Delta theta),
    for a signed gamma, or for d_p projected on the start heading."""
    theta0, turn, R, T, l = 0.4, 0.9, 0.3, 2.0, 0.1
    tr = _arc_trajectory(theta0, turn, crab, R, T=T)
    m = cycle_metrics(tr, 0.0, l=l)
    chord = 2 * R * math.sin(turn / 2)
    angle = crab + turn / 6  # chord direction minus mean heading
    assert m.delta_d_over_l == pytest.approx(chord / l, rel=1e-12)
    assert m.delta_theta == pytest.approx(turn, rel=1e-12)
    # trapezoids on a quadratic theta: the mean heading is off by turn / (6 n^2) ~ 4e-8 rad
    assert m.gamma == pytest.approx(abs(angle), abs=1e-6)
    assert m.d_p_over_l == pytest.approx(chord * math.cos(angle) / l, rel=1e-6)
    assert m.kappa == pytest.approx(l * turn / chord, rel=1e-12)
    assert m.mean_speed == pytest.approx(chord / T, rel=1e-12)
    # control: with the end points' mean heading (a plausible bug) gamma misses by turn / 6 = 0.15 rad
    monkeypatch.setattr(metrics_module, "mean_heading", lambda w: float(0.5 * (w.q[0, 2] + w.q[-1, 2])))
    wrong = cycle_metrics(tr, 0.0, l=l)
    assert abs(wrong.gamma - abs(angle)) > 0.1


# ---------------------------------------------------------------- det A of every stick-slip mode


def _det_by_elimination(terms, mode) -> float:
    """det A of a mode's (n + N) system (Eq. 14 + 20) by block elimination, from M and W alone: the joint-torque
    columns hold -I in the shape rows only and a slipping wheel's row is e_(lambda_i), so both drop out (each with
    sign +1), leaving [[M_bb, -W_S^T], [W_S, 0]] with W_S the sticking wheels' rows on the body velocity; its Schur
    complement gives det(M_bb) det(W_S M_bb^-1 W_S^T) - a Gram determinant, > 0 unless the stick set is singular."""
    Mbb = terms.M[:3, :3]
    stick = [i for i, s in enumerate(mode) if s == 0]
    if not stick:
        return float(np.linalg.det(Mbb))
    Ws = terms.W[stick, :3]
    return float(np.linalg.det(Mbb) * np.linalg.det(Ws @ np.linalg.solve(Mbb, Ws.T)))


def test_det_of_every_mode_system_is_the_gram_determinant_of_its_stick_set():
    """Every one of the 27 stick-slip systems (analytic.dynamics.mode_system) has det A = det(M_bb) det(W_S M_bb^-1
    W_S^T) > 0 (Eq. 17, det A = det(W_b)^2, is its all-stick case), at random states of an uneven robot and at a
    singular shape phi1 = phi2, where the all-stick system alone loses rank and every mode with a slipping wheel stays
    regular (Section 4: slip removes a constraint row).

    Completes test_dynamics.py::test_det_A_is_det_Wb_squared, whose slip-mode branch asserted only |det A| > 0, true
    of almost any matrix of floats. This one fails for a body row with the friction force's sign flipped (W_b^T for
    -W_b^T: det changes sign for one or three sticking wheels - the control below, where |det A| > 0 still holds) or
    for a sticking row written with the wrong wheel's W."""
    r = RobotParams(h=0.07, m0=0.2, m1=0.1, m2=0.3, mu0=0.3, mu1=0.1, mu2=0.25)
    rng = np.random.default_rng(19)
    states = [(rng.normal(size=5), rng.normal(size=5)) for _ in range(3)]
    states.append((np.array([0.1, -0.2, 0.3, 0.7, 0.7]), rng.normal(size=5)))  # phi1 = phi2: det W_b = 0 (Eq. 7)
    caught = False
    for k, (q, qd) in enumerate(states):
        terms = dynamic_terms(q, qd, r)
        scale = abs(np.linalg.det(terms.M[:3, :3])) * np.max(np.abs(terms.W[:, :3])) ** 6 + 1e-300
        for mode in itertools.product((0, 1, -1), repeat=3):
            A, _ = mode_system(terms, np.zeros(2), r, mode)
            det, want = np.linalg.det(A), _det_by_elimination(terms, mode)
            assert det == pytest.approx(want, rel=1e-9, abs=1e-12 * scale), (k, mode)
            if k == 3 and mode == (0, 0, 0):
                assert abs(det) < 1e-12 * scale  # the singular all-stick system
            else:
                assert want > 0, (k, mode)
            # control: the friction force on the body with the wrong sign
            bad = A.copy()
            bad[0:3, 5:] *= -1
            assert abs(np.linalg.det(bad)) > 0 or (k == 3 and mode == (0, 0, 0))  # the old check passes...
            caught |= not math.isclose(np.linalg.det(bad), want, rel_tol=1e-6)  # ... the new one does not
    assert caught


# ---------------------------------------------------------------- the smooth engine's reported dissipation


def test_smooth_engines_reported_dissipation_is_the_joints_work_per_period():
    """On a periodic orbit the kinetic energy returns to its value after a period, so what friction dissipates is
    what the joints put in: info["dissipated_per_period"] (from Lambda . v) equals the integral over the period of
    tau . phidot (from Eq. 14's shape rows), each by trapezoids over the recorded period (their own error: 0.2 %
    measured at 261 samples; tolerance 1 %).

    Completes test_smooth_friction.py::test_periodic_orbit_is_dissipative_and_near_the_hybrid_one, whose
    max_friction_power <= 0 < dissipated_per_period and Lambda v <= 0 hold by the laws' form (lambda = -mu N s /
    sqrt(1 + s^2) with s of v's sign), the same by-construction check issue 19 item 8 named in a sibling test. This
    one fails for a dissipation reported from forces other than those applied (Lambda recorded doubled: the
    reported figure doubles and misses by 100 %, measured by wrapping analytic.smooth.smooth_samples), a trapezoid
    without its factor 1/2, or a measured window that is not one period of the orbit."""
    from analytic.smooth import smooth_periodic

    res = smooth_periodic(RobotParams(), preset_gait("shifted-circle", 3.6))
    assert res.converged
    tr = res.trajectory
    assert tr.t[-1] - tr.t[0] == pytest.approx(tr.period, rel=1e-12)
    joints = np.einsum("ij,ij->i", tr.tau, tr.qd[:, 3:])
    work = float(np.sum(0.5 * (joints[1:] + joints[:-1]) * np.diff(tr.t)))
    assert work > 0.0
    assert res.info["dissipated_per_period"] == pytest.approx(work, rel=1e-2)
