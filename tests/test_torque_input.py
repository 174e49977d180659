"""Torque input (Appendix C, Fig. 13) with Coulomb stick-slip: the hybrid model against Appendix C's no-slip
run, against its own power balance and scaling, and against the MuJoCo motor model; `snake torque`'s exit codes.

Appendix C's start: q_b(0) = 0, phi1(0) = -phi2(0) = pi/4, at rest, tau1 = tau2 = 0.05 N m. At the paper's
mu = 0.2 that run does not stick (its forces are 2.7 mu_0 m_0 g at t = 0), so the paper-setting comparison
is one with slip, and the no-slip comparison uses a large mu.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from analytic.dynamics import dynamic_terms, torque_input_accelerations
from analytic.robot import RobotParams
from analytic.torque_hybrid import (
    APPENDIX_C_TAU,
    TorqueInput,
    appendix_c_start,
    kinetic_energy_rate_terms,
    mode_torque_system,
    simulate_torque_hybrid,
)
from analytic.torque_input import simulate_torque_input
from snake_mj.cli.main import main

Q0, QD0 = appendix_c_start()
TAU = TorqueInput.constant(APPENDIX_C_TAU)
#: Large enough that Appendix C's run sticks throughout (its forces reach 0.72 / mu of the bound).
MU_STICK = 5.0


def test_all_sticking_equals_appendix_c_no_slip_run():
    """With every wheel sticking (mu large enough that no bound is reached) the hybrid model is Appendix C's
    constrained dynamics (Eq. 13, 15): same states at every sample as analytic.torque_input, same t_s."""
    robot = RobotParams.with_mu(MU_STICK)
    hyb = simulate_torque_hybrid(robot, TAU, Q0, QD0, 0.8, n_samples=401)
    ref = simulate_torque_input(robot, APPENDIX_C_TAU, Q0, QD0, 0.8, n_samples=401)
    assert hyb.info["events"] == [] and not hyb.slipping.any()
    np.testing.assert_allclose(hyb.t, ref.t, rtol=0, atol=1e-15)
    np.testing.assert_allclose(hyb.q, ref.q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(hyb.qd, ref.qd, rtol=0, atol=1e-9)
    assert hyb.t_singular == pytest.approx(ref.t_singular, abs=1e-9)
    assert ref.t_singular == pytest.approx(0.4925, abs=1e-3)  # the paper's t_s ~ 0.49 s


def test_slip_mode_system_solves_the_equations_of_motion():
    """Each stick-slip mode's solution satisfies Eq. 13 with the sticking rows of Eq. 15 and, for a slipping
    wheel, lambda_i = -mu_i N_i sgn(v_i) (Eq. 20); all-stick reproduces Appendix C's accelerations."""
    robot = RobotParams()
    rng = np.random.default_rng(3)
    q = np.r_[0.1, -0.2, 0.3, rng.uniform(-1, 1, 2)]
    qd = rng.normal(size=5)
    tau = np.array([0.03, -0.02])
    terms = dynamic_terms(q, qd, robot)
    bounds = robot.friction_bounds
    for mode in itertools.product((0, 1, -1), repeat=3):
        A, b = mode_torque_system(terms, tau, bounds, mode)
        z = np.linalg.solve(A, b)
        qdd, lam = z[:5], z[5:]
        resid = terms.M @ qdd + terms.B - np.r_[0, 0, 0, tau] - terms.W.T @ lam
        assert np.abs(resid).max() < 1e-12
        for i, s in enumerate(mode):
            if s == 0:
                assert abs(terms.W[i] @ qdd + terms.Wdot_qdot[i]) < 1e-12
            else:
                assert lam[i] == pytest.approx(-s * bounds[i], rel=1e-14)
        if mode == (0, 0, 0):
            qdd_c, lam_c = torque_input_accelerations(q, qd, tau, robot)
            np.testing.assert_allclose(qdd, qdd_c, atol=1e-12)
            np.testing.assert_allclose(lam, lam_c, atol=1e-12)


@pytest.mark.parametrize("phi", [0.0, 0.4, -1.1])
def test_every_mode_stays_regular_at_the_singular_shape(phi):
    """Appendix C: under torque input the 8 x 8 system never loses rank, also at phi1 = phi2 where det W_b = 0
    (Eq. 7); the same holds for every stick-slip mode, whose system keeps a subset of W's rows."""
    robot = RobotParams()
    terms = dynamic_terms(np.r_[0.0, 0.0, 0.2, phi, phi], np.r_[0.1, 0.0, 0.3, 1.0, -1.0], robot)
    for mode in itertools.product((0, 1, -1), repeat=3):
        A, _ = mode_torque_system(terms, np.zeros(2), robot.friction_bounds, mode)
        assert np.linalg.cond(A) < 1e6, mode


def test_appendix_c_does_not_stick_at_the_paper_mu():
    """Appendix C assumes no slip. Its own run's forces exceed mu_i m_i g from t = 0 at mu = 0.2 (wheel 0:
    2.7 times); the hybrid model slips from the start there. The least mu that sticks is max_t |lambda_0| /
    (m_0 g): just above it the hybrid run has no event, just below it wheel 0 slips."""
    robot = RobotParams()
    ref = simulate_torque_input(robot, APPENDIX_C_TAU, Q0, QD0, 0.8, n_samples=801)
    lam = np.array([torque_input_accelerations(q, qd, np.array(APPENDIX_C_TAU), robot)[1]
                    for q, qd in zip(ref.q, ref.qd)])
    ratio = np.abs(lam) / robot.friction_bounds
    assert ratio[0, 0] > 2.5
    hyb = simulate_torque_hybrid(robot, TAU, Q0, QD0, 0.8)
    assert all(s != 0 for s in hyb.info["start_mode"])
    mu_star = 0.2 * ratio[:, 0].max()
    above = simulate_torque_hybrid(RobotParams.with_mu(1.01 * mu_star), TAU, Q0, QD0, 0.8)
    below = simulate_torque_hybrid(RobotParams.with_mu(0.97 * mu_star), TAU, Q0, QD0, 0.8)
    assert not above.slipping.any()
    assert below.slipping[:, 0].any()


def test_power_balance_with_slip():
    """dT/dt = tau . phidot + sum_i lambda_i v_i (Eq. 13 dotted with qdot; T of Eq. 11): integrated along a
    stick-slip run (mu = 0.5: wheel 0 slips throughout, wheel 2 part of the time), the kinetic energy's change
    equals the work of the torques plus the friction's, and the friction only dissipates (lambda_i v_i <= 0)."""
    robot = RobotParams.with_mu(0.5)
    tr = simulate_torque_hybrid(robot, TAU, Q0, QD0, 0.8, n_samples=16001)
    assert tr.slipping[:, 0].all() and 0 < tr.slip_percent()[2] < 100
    T, p_in, p_fric = kinetic_energy_rate_terms(tr, robot)
    # slipping: lambda_i v_i = -mu_i N_i |v_i| (up to the 1e-12 m/s a wheel starting from rest may start with)
    assert np.all((tr.lam * tr.v)[tr.slipping] <= 1e-11) and np.abs(tr.v[~tr.slipping]).max() < 1e-9
    work = np.concatenate([[0.0], np.cumsum(0.5 * np.diff(tr.t) * (p_in + p_fric)[1:] + 0.5 * np.diff(tr.t)
                                            * (p_in + p_fric)[:-1])])
    scale = np.sum(np.diff(tr.t) * np.abs(p_in[:-1]))
    assert np.abs(T - T[0] - work).max() < 1e-6 * scale
    assert -np.sum(np.diff(tr.t) * p_fric[:-1]) > 0.1 * scale  # slip dissipates a sizeable part of the input


def test_torque_scaling_from_rest():
    """From rest the equations are homogeneous: tau -> c tau with the Coulomb bounds mu_i N_i -> c mu_i N_i maps
    q(t) to q(sqrt(c) t), so t_s scales as tau^(-1/2) - with slip too. Without slip (mu large) the bounds do not
    matter: 0.05 N.mm (as printed in the paper) reaches phi1 = phi2 sqrt(1000) times later, at 15.6 s."""
    base = simulate_torque_hybrid(RobotParams(), TAU, Q0, QD0, 0.8)
    four = simulate_torque_hybrid(RobotParams.with_mu(0.8), TorqueInput.constant((0.2, 0.2)), Q0, QD0, 0.5)
    assert four.t_singular == pytest.approx(base.t_singular / 2.0, rel=1e-8)
    ev_b = [e["t"] for e in base.info["events"]]
    ev_f = [e["t"] for e in four.info["events"]]
    assert len(ev_b) == len(ev_f) > 0
    np.testing.assert_allclose(np.array(ev_f), np.array(ev_b) / 2.0, rtol=1e-7)
    stick = RobotParams.with_mu(MU_STICK)
    t_nm = simulate_torque_hybrid(stick, TAU, Q0, QD0, 0.8).t_singular
    t_nmm = simulate_torque_hybrid(stick, TorqueInput.constant((5e-5, 5e-5)), Q0, QD0, 16.0).t_singular
    assert t_nmm == pytest.approx(t_nm * math.sqrt(1000.0), rel=1e-7)
    assert t_nmm == pytest.approx(15.57, abs=0.01)


@pytest.mark.parametrize("mu", [0.2, 0.7, 10.0])
def test_engines_agree_on_the_singular_time(mu):
    """MuJoCo's motor model and the torque-input hybrid model reach phi1 = phi2 within 1 % of each other: with
    slip from the start (mu = 0.2, the paper's), with wheel 0 slipping part of the run (0.7), without slip (10);
    and they agree on each wheel's slip share within one point."""
    from snake_mj.mujoco_engine.torque import simulate_torque

    robot = RobotParams.with_mu(mu)
    hyb = simulate_torque_hybrid(robot, TAU, Q0, QD0, 0.6)
    mj = simulate_torque(robot, TAU, 0.6)
    assert hyb.t_singular is not None and mj.t_singular is not None
    assert abs(mj.t_singular - hyb.t_singular) < 0.01 * hyb.t_singular
    np.testing.assert_allclose(mj.slip_percent(), hyb.slip_percent(), atol=1.0)
    np.testing.assert_allclose(mj.normal, np.broadcast_to(robot.normal_forces, mj.normal.shape), rtol=1e-6)


def test_motor_model_applies_ctrl_as_the_joint_torque():
    """The motor variant: one actuator per joint, ctrl_j is tau_j in the paper's sign (qfrc_actuator on phi_j),
    no servo left; the gait model keeps its servos."""
    import mujoco

    from snake_mj.mujoco_engine.model import build_model
    from snake_mj.mujoco_engine.torque import TorqueIndex, build_torque_model

    m = build_torque_model(RobotParams())
    assert m.nu == 2 and [m.actuator(i).name for i in range(m.nu)] == ["phi1_motor", "phi2_motor"]
    assert build_model(RobotParams()).nu == 4
    d = mujoco.MjData(m)
    ix = TorqueIndex.of(m)
    d.ctrl[ix.motor] = [0.03, -0.07]
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qfrc_actuator[ix.q_dof[3:]], [0.03, -0.07], rtol=1e-12)


def test_periodic_torques_in_both_engines():
    """Periodic torques tau_j = A sin(omega t + p_j) at mu = 0.2 (A = 0.02 N m, omega = 6 rad/s, p = (0, pi/2)):
    stick-slip with events in the hybrid model; both engines keep |lambda_i| <= mu_i N_i, reach the same max
    |qdot| within 0.1 %, the same body displacement within 1 % of it, slip shares within 1.5 points."""
    from snake_mj.mujoco_engine.torque import simulate_torque

    robot = RobotParams()
    tq = TorqueInput((0.0, 0.0), (0.02, 0.02), (0.0, 0.5 * math.pi), 6.0)
    hyb = simulate_torque_hybrid(robot, tq, Q0, QD0, 3.0, n_samples=3001)
    mj = simulate_torque(robot, tq, 3.0)
    assert len(hyb.info["events"]) > 2
    for tr in (hyb, mj):
        assert np.all(tr.coulomb_ratio() <= 1.0 + 1e-6)
    assert mj.max_speed() == pytest.approx(hyb.max_speed(), rel=1e-3)
    d_h, d_m = (np.hypot(*(tr.q[-1, :2] - tr.q[0, :2])) for tr in (hyb, mj))
    assert d_m == pytest.approx(d_h, rel=0.01)
    np.testing.assert_allclose(mj.slip_percent(), hyb.slip_percent(), atol=1.5)


def test_torque_input_validation():
    """Bad torques raise ValueError naming the parameter."""
    with pytest.raises(ValueError, match="omega"):
        TorqueInput((0.0, 0.0), (0.1, 0.0))
    with pytest.raises(ValueError, match="amplitude"):
        TorqueInput((0.0, 0.0), (0.1,), omega=1.0)
    with pytest.raises(ValueError, match="bias"):
        TorqueInput((math.nan, 0.0))
    with pytest.raises(ValueError, match="t_end"):
        simulate_torque_hybrid(RobotParams(), TAU, Q0, QD0, -1.0)
    with pytest.raises(ValueError, match="joints"):
        simulate_torque_hybrid(RobotParams(), TorqueInput.constant((0.1,)), Q0, QD0, 1.0)


@pytest.mark.parametrize("argv, name", [
    (["--t-end", "-1"], "--t-end"), (["--t-end", "nan"], "--t-end"), (["--amp1", "0.1"], "--omega"),
    (["--amp1", "0.1", "--omega", "0"], "--omega"), (["--tau1", "nan"], "--tau1"), (["--links", "4"], "--links"),
    (["--mu", "-0.2"], "--mu"), (["--dt", "0"], "--dt"), (["--engine", "bogus"], "--engine"),
])
def test_cli_bad_input_exits_2(argv, name, capsys):
    """`snake torque` with bad input exits 2 and names the parameter (README's exit codes)."""
    assert main(["torque", "--engine", "analytic", *argv]) == 2
    assert name in capsys.readouterr().err


def test_cli_json_and_figures(tmp_path, capsys):
    """`snake torque --engine both --json --out DIR` prints t_singular per engine and their agreement, writes
    torque.json and the Fig. 13 panels; the no-slip check says Appendix C's assumption fails at mu = 0.2."""
    code = main(["torque", "--engine", "both", "--t-end", "0.4", "--json", "--out", str(tmp_path)])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["t_singular"]) == {"analytic", "mujoco"}
    assert out["agreement"] is not None and out["agreement"] < 0.01
    assert out["no_slip"]["holds"] is False
    assert (tmp_path / "torque_input.png").stat().st_size > 0
    assert json.loads((tmp_path / "torque.json").read_text())["t_singular"] == out["t_singular"]


def test_mujoco_no_slip_difference_is_first_order_in_dt():
    """Without slip MuJoCo reaches phi1 = phi2 slightly early (-5.8e-4 relative at dt = 2e-4): its sticking wheels
    keep a residual lateral velocity O(dt) (the constraint is imposed with the start-of-step geometry; friction
    deadbeat over each step). Halving dt halves the difference: a discretisation error, not a model difference."""
    from snake_mj.mujoco_engine.torque import TorqueSimOptions, simulate_torque

    robot = RobotParams.with_mu(10.0)
    ref = simulate_torque_hybrid(robot, TAU, Q0, QD0, 0.6).t_singular
    err = [simulate_torque(robot, TAU, 0.6, options=TorqueSimOptions(dt=dt)).t_singular - ref for dt in (2e-4, 1e-4)]
    assert err[0] < 0 and err[1] < 0
    assert 1.7 < err[0] / err[1] < 2.3


def test_four_link_chain_in_both_engines():
    """The torque hybrid model and the motor model are written for N links: a four-link chain under constant
    torques (mu = 0.2; wheels 0 and 2 slip from t = 0 and then stick) ends in the same shape in both engines
    (within 0.01 rad) with the same slip shares (within one point)."""
    from analytic.robot import ChainParams
    from snake_mj.mujoco_engine.torque import simulate_torque

    robot = ChainParams.uniform(4)
    tq = TorqueInput((0.01, -0.01, 0.01))
    q0, qd0 = np.array([0.0, 0.0, 0.0, 0.5, -0.5, 0.5]), np.zeros(6)
    hyb = simulate_torque_hybrid(robot, tq, q0, qd0, 1.0)
    mj = simulate_torque(robot, tq, 1.0, q0, qd0)
    assert hyb.slipping.any() and not hyb.slipping.all()
    np.testing.assert_allclose(mj.q[-1, 2:], hyb.q[-1, 2:], atol=0.01)
    np.testing.assert_allclose(mj.slip_percent(), hyb.slip_percent(), atol=1.0)


def test_a_start_no_mode_can_follow_stops_with_its_violation():
    """The torque-input hybrid model stops where no stick-slip mode is Coulomb-consistent, naming the time, the
    least violation and its mode (issue 19 item 8: a failure path no test reached). From a body spinning at 1e6 rad/s
    every candidate breaks Coulomb's law within its look-ahead (measured: the least violation 0.33 at t = 1.7e-6 s,
    against consistency_tol 1e-6); the Appendix C start at 1e3 rad/s still runs."""
    robot = RobotParams()
    with pytest.raises(RuntimeError, match=r"no Coulomb-consistent stick-slip mode at t = .* the least violation is "
                                           r"[0-9.]+ \(mode \(.*\); consistency_tol 1e-06\)"):
        simulate_torque_hybrid(robot, TAU, np.zeros(5), np.array([0.0, 0.0, 1e6, 0.0, 0.0]), 0.01, n_samples=11)
    simulate_torque_hybrid(robot, TAU, np.zeros(5), np.array([0.0, 0.0, 1e3, 0.0, 0.0]), 0.01, n_samples=11)
