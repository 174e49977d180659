"""The smooth-friction engine (analytic.smooth): its laws, its body dynamics against the hybrid model's, the
dissipation, the convergence to the hybrid model as v_s -> 0, and the CLI flags (`--engine smooth`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analytic import physics
from analytic.gaits import preset_gait, wave_gait
from analytic.robot import ChainParams, RobotParams
from analytic.smooth import (
    DEFAULT_CORNERING_STIFFNESS,
    DEFAULT_SLIP_VELOCITY,
    LAWS,
    SmoothDynamics,
    SmoothOptions,
    friction_law,
    smooth_periodic,
)
from snake_mj.cli.args import FRICTION_LAWS, SMOOTH_DEFAULTS
from snake_mj.cli.main import main
from snake_mj.studies.engines import PeriodicPoint, run_periodic
from snake_mj.studies.smooth_convergence import crossing_velocity, loglog_slope

BOUND = 0.2 * 0.17 * 9.81  # mu N of the paper's wheels


def _law(law: str, v: float, vlong: float = 0.3, vs: float = 1e-4, C: float = 20.0) -> tuple[float, float]:
    return friction_law(SmoothOptions(law=law, slip_velocity=vs, cornering_stiffness=C).law_array(), BOUND, v, vlong)


@pytest.mark.parametrize("v", [1e-2, -3e-2, 0.5, -1.0])
def test_coulomb_law_is_coulomb_far_above_the_slip_velocity(v):
    """|v| >> v_s: lambda = -mu N sgn(v) (Eq. 19) to the law's relative error v_s^2 / (2 v^2)."""
    vs = 1e-4
    lam, s = _law("coulomb", v, vs=vs)
    assert s == pytest.approx(v / vs)
    assert lam == pytest.approx(-BOUND * math.copysign(1.0, v), rel=0.6 * (vs / v) ** 2)
    assert abs(lam) < BOUND  # never beyond the Coulomb bound (Eq. 18)


@pytest.mark.parametrize("v", [1e-7, -2e-7, 5e-8])
def test_coulomb_law_is_viscous_far_below_the_slip_velocity(v):
    """|v| << v_s: lambda = -(mu N / v_s) v, a linear viscous law (relative error (v / v_s)^2 / 2)."""
    vs = 1e-4
    lam, _ = _law("coulomb", v, vs=vs)
    assert lam == pytest.approx(-BOUND / vs * v, rel=(v / vs) ** 2)


def test_slip_angle_law_slope_and_saturation():
    """Slip-angle law: lambda = -C alpha for small slip angles alpha = atan(v / |v_long|) (the cornering
    stiffness), |lambda| -> mu N at large ones (saturation, Eq. 18's bound never exceeded)."""
    C, vl = 20.0, 0.3
    v = 1e-6
    lam, _ = _law("slip-angle", v, vlong=vl, vs=1e-9, C=C)
    assert lam == pytest.approx(-C * math.atan(v / vl), rel=1e-6)
    lam, _ = _law("slip-angle", 0.3, vlong=vl, vs=1e-9, C=1e6)  # alpha = pi / 4, C alpha >> mu N
    assert lam == pytest.approx(-BOUND, rel=1e-9)
    assert abs(_law("slip-angle", 10.0, vlong=vl, C=C)[0]) < BOUND
    # a wheel that does not roll: the floor v_s keeps the law finite, alpha = atan(v / v_s)
    lam, s = _law("slip-angle", 1e-3, vlong=0.0, vs=1e-3, C=C)
    assert s == pytest.approx(C * math.pi / 4 / BOUND)


@pytest.mark.parametrize("law", LAWS)
def test_power_balance_on_the_periodic_orbit(law):
    """dT/dt = tau . phidot + Lambda . v along the smooth engine's periodic orbit (ellipse, 4.8 rad/s), integrated
    by trapezoids over its 269 samples: T from analytic.dynamics.kinetic_energy (the kinetic energy, not the
    engine's M), tau and Lambda as the engine records them. So the recorded friction force is the one that did the
    work, and the joints put in what friction takes out (a positive dissipation). It replaces a check that each law
    dissipates at random states, which held by the laws' form (issue 19 item 8); this one fails for a force
    recorded otherwise than applied: with Lambda doubled the balance misses by 26 % of the work (measured), the
    tolerance is 0.1 %, the trapezoids' own error 0.02 %."""
    from analytic.dynamics import kinetic_energy

    robot = RobotParams()
    tr = smooth_periodic(robot, preset_gait("ellipse", 4.8), SmoothOptions(law=law, slip_velocity=1e-3)).trajectory
    ke = np.array([kinetic_energy(q, qd, robot) for q, qd in zip(tr.q, tr.qd)])
    friction = np.einsum("ij,ij->i", tr.lam, tr.slip_velocity)
    power = np.einsum("ij,ij->i", tr.tau, tr.qd[:, 3:]) + friction
    dt = np.diff(tr.t)
    work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * dt)])
    scale = np.sum(np.abs(power[1:]) * dt)
    assert np.max(np.abs((ke - ke[0]) - work)) < 1e-3 * scale
    assert np.all(friction <= 0.0) and -np.sum(0.5 * (friction[1:] + friction[:-1]) * dt) > 1e-3 * scale


@pytest.mark.parametrize("robot, gait", [
    (RobotParams(), preset_gait("shifted-circle", 3.6)),
    (ChainParams.uniform(5), wave_gait(4, 0.5, 1.5708, 4.0)),
])
def test_smooth_rhs_equals_the_all_slipping_hybrid_mode(robot, gait):
    """Where every |v_i| >> v_s the smooth body dynamics is the hybrid model's slipping mode sgn(v)
    (physics.evaluate: Eq. 14 + 20 with lambda_i = -mu_i N_i sgn v_i): accelerations and joint torques."""
    rng = np.random.default_rng(7)
    dyn = SmoothDynamics(robot, gait, SmoothOptions(slip_velocity=1e-12))
    out = physics.output_buffer(dyn.geo)
    work = physics.make_work(dyn.geo)
    checked = 0
    for _ in range(20):
        t = rng.uniform(0, gait.period)
        y = np.r_[rng.normal(size=3), rng.normal(scale=0.4, size=3)]
        e = dyn.evaluate(t, y)
        if np.min(np.abs(e["v"])) < 1e-3:
            continue
        mode = np.sign(e["v"]).astype(np.int64)
        assert physics.evaluate(dyn.geo, dyn.gp, t, y, mode, out, work)
        N = robot.n_links
        np.testing.assert_allclose(e["qdd"], out[0, :3], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(e["lam"], out[1, :N], rtol=1e-12)
        np.testing.assert_allclose(e["tau"], out[4, :N - 1], rtol=1e-9, atol=1e-12)
        checked += 1
    assert checked >= 10


def test_periodic_orbit_is_dissipative_and_near_the_hybrid_one():
    """One periodic orbit at the default v_s (shifted circle, 3.6 rad/s): converged, friction power <= 0 on
    every sample with positive work done against friction, Delta d within 1 % of the hybrid model's."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 3.6)
    res = smooth_periodic(robot, gait)
    assert res.converged and res.engine == "smooth"
    assert res.info["max_friction_power"] <= 0.0 < res.info["dissipated_per_period"]
    assert np.all(res.trajectory.lam * res.trajectory.slip_velocity <= 0.0)
    hyb = run_periodic("analytic", robot, gait)
    assert abs(res.metrics.delta_d_over_l / hyb.metrics.delta_d_over_l - 1) < 0.01


@pytest.mark.slow
def test_error_against_the_hybrid_model_falls_with_the_slip_velocity():
    """Ellipse at 4.8 rad/s: as v_s falls 1e-3 -> 1e-4 -> 1e-5 m/s, |Delta d error| and the slip % error fall
    at every step, Delta d about linearly in v_s; and the largest Floquet multiplier of the smooth orbit is
    the hybrid model's at the shifted circle's omega = 10 (the free direction of wheel 0's slip)."""
    robot, gait = RobotParams(), preset_gait("ellipse", 4.8)
    hyb = run_periodic("analytic", robot, gait).metrics
    errs, slip_errs, vss = [], [], (1e-3, 1e-4, 1e-5)
    for vs in vss:
        m = smooth_periodic(robot, gait, slip_velocity=vs).metrics
        errs.append(abs(m.delta_d_over_l / hyb.delta_d_over_l - 1))
        slip_errs.append(np.max(np.abs(np.array(m.slip_percent) - hyb.slip_percent)))
    assert errs[0] > errs[1] > errs[2] and slip_errs[0] > slip_errs[1] > slip_errs[2]
    assert 0.8 < loglog_slope(vss, errs) < 1.3
    g10 = preset_gait("shifted-circle", 10.0)
    mu_h = max(abs(np.array(run_periodic("analytic", robot, g10).info["floquet"], dtype=float)))
    mu_s = max(abs(complex(*m) if isinstance(m, list) else m)
               for m in smooth_periodic(robot, g10, slip_velocity=1e-5).info["floquet"])
    assert mu_s == pytest.approx(mu_h, abs=2e-3)


@pytest.mark.slow
def test_slip_angle_law_tends_to_coulomb_as_the_cornering_stiffness_grows():
    """Slip-angle law, C -> infinity: the saturated linear law becomes Coulomb's, so Delta d approaches the
    hybrid model's (shifted circle, 3.6 rad/s), the error falling with C."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 3.6)
    d0 = run_periodic("analytic", robot, gait).metrics.delta_d_over_l
    errs = [abs(smooth_periodic(robot, gait, law="slip-angle", cornering_stiffness=C, slip_velocity=1e-5)
                .metrics.delta_d_over_l / d0 - 1) for C in (200.0, 2000.0, 20000.0)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-3


def test_loglog_helpers():
    """The study's rate is the log-log slope; the 1 % crossing is interpolated, or extrapolated and flagged."""
    xs = [1e-3, 1e-4, 1e-5]
    ys = [2e-2, 2e-3, 2e-4]
    assert loglog_slope(xs, ys) == pytest.approx(1.0)
    x, extrap = crossing_velocity(xs, ys, 0.01)
    assert x == pytest.approx(5e-4) and not extrap
    x, extrap = crossing_velocity(xs, [y / 100 for y in ys], 0.01)
    assert x == pytest.approx(5e-2) and extrap


def test_options_refuse_bad_values_naming_them():
    for kw, name in [({"slip_velocity": 0.0}, "slip_velocity"), ({"slip_velocity": math.nan}, "slip_velocity"),
                     ({"cornering_stiffness": -1.0}, "cornering_stiffness"), ({"law": "viscous"}, "law"),
                     ({"method": "shooting"}, "method"), ({"max_periods": 1}, "max_periods"),
                     ({"integrator": "RK45"}, "integrator")]:
        with pytest.raises(ValueError, match=name):
            SmoothOptions(**kw)


def test_cli_constants_match_the_engine():
    """args.py writes out the laws and defaults (so the parser does not import numba): they must be the engine's."""
    assert FRICTION_LAWS == LAWS
    assert SMOOTH_DEFAULTS == {"slip_velocity": DEFAULT_SLIP_VELOCITY,
                               "cornering_stiffness": DEFAULT_CORNERING_STIFFNESS}


def test_options_enter_the_sweep_identity():
    """Two sweeps of the smooth engine at different v_s cannot share a results file."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 3.6)
    a = PeriodicPoint("smooth", robot, gait, options=(("law", "coulomb"), ("slip_velocity", 1e-4)))
    b = PeriodicPoint("smooth", robot, gait, options=(("law", "coulomb"), ("slip_velocity", 1e-5)))
    assert a.identity() != b.identity()


@pytest.mark.parametrize("cmd", ["periodic", "sweep"])
@pytest.mark.parametrize("flags, names", [
    (["--engine", "smooth", "--slip-velocity", "0"], "--slip-velocity"),
    (["--engine", "smooth", "--slip-velocity=-1e-4"], "--slip-velocity"),
    (["--engine", "smooth", "--slip-velocity", "nan"], "--slip-velocity"),
    (["--engine", "smooth", "--friction-law", "slip-angle", "--cornering-stiffness", "0"], "--cornering-stiffness"),
    (["--engine", "smooth", "--cornering-stiffness", "20"], "--cornering-stiffness"),
    (["--engine", "analytic", "--slip-velocity", "1e-4"], "--slip-velocity"),
    (["--friction-law", "slip-angle"], "--friction-law"),
])
def test_cli_bad_smooth_values_exit_2(cmd, flags, names, tmp_path, capsys):
    """Bad or misplaced smooth-engine flags exit with status 2 and name the flag; nothing is written."""
    where = ["--omega", "3.6"] if cmd == "periodic" else ["--omega-min", "3", "--omega-max", "3",
                                                          "--out", str(tmp_path / "s.csv")]
    assert main([cmd, *where, *flags]) == 2
    assert names in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_cli_unknown_friction_law_exits_2(capsys):
    assert main(["periodic", "--engine", "smooth", "--omega", "3.6", "--friction-law", "viscous"]) == 2
    assert "--friction-law" in capsys.readouterr().err


def test_cli_periodic_smooth_json(capsys):
    """`snake periodic --engine smooth --json` prints the periodic --json object of the smooth engine."""
    import json

    assert main(["periodic", "--engine", "smooth", "--omega", "3.6", "--slip-velocity", "1e-3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["engine"] == "smooth" and out["converged"] and out["method"].startswith("smooth-")
    assert len(out["slip_percent"]) == 3


def test_convergence_study_figure_and_paragraph(tmp_path):
    """The study's function, its figure and its paragraph on a two-point grid: the Delta d error falls from
    v_s = 1e-3 to 1e-4 m/s (shifted circle, 3.6 rad/s), the JSON form holds the numbers the paragraph quotes."""
    import json

    from snake_mj.report.smooth_section import convergence_figure, smooth_paragraph
    from snake_mj.studies.smooth_convergence import smooth_convergence

    st = smooth_convergence(slip_velocities=(1e-3, 1e-4), cases=(("shifted-circle", 3.6),))
    c = st.cases[0]
    assert abs(c.points[1].rel_error) < abs(c.points[0].rel_error) and c.rate > 0
    d = json.loads(json.dumps(st.as_dict(), allow_nan=False))
    assert convergence_figure(d, tmp_path / "f.png").stat().st_size > 1000
    text = smooth_paragraph(st)
    assert f"{c.hybrid_delta_d_over_l:.4f}" in text and f"{c.points[1].delta_d_over_l:.4f}" in text
    assert "falls with v_s in 1 of 1" in text


@pytest.mark.slow
def test_compare_against_the_smooth_engine(tmp_path):
    """`snake compare --against smooth`: the hybrid model against the smooth-friction engine on the ellipse (two
    points): agreement.json names the engines, the smooth sweep file carries its law and slip velocity in its
    identity, and Delta d agrees to the default v_s's measured error (well under 1 %)."""
    import json

    from snake_mj.cli.main import main

    out = tmp_path / "cmp"
    code = main(["compare", "--gait", "ellipse", "--against", "smooth", "--omega-min", "4.4", "--omega-max", "4.8",
                 "--omega-step", "0.4", "--jobs", "1", "--out", str(out)])
    res = json.loads((out / "agreement.json").read_text())
    assert code == 0 and res["engines"] == ["analytic", "smooth"]
    assert res["summary"]["compared"] == 2 and res["summary"]["delta_d_rel_max"] < 0.01
    ident = json.loads((out / "smooth.csv.meta.json").read_text())
    assert ["law", "coulomb"] in ident["options"] and any(o[0] == "slip_velocity" for o in ident["options"])
    assert main(["compare", "--gait", "ellipse", "--against", "nothing", "--out", str(out)]) == 2


@pytest.mark.slow
def test_convergence_study_on_workers_equals_the_serial_one():
    """The smooth convergence study run on two dask workers gives the serial study's numbers (the same orbits, only
    elsewhere: another process's round-off moves a Newton fixed point within the engine's tolerance, tol = 1e-7 on
    the section state; measured 2e-11 relative in Delta d), and a point's result lands in its own case."""
    from snake_mj.studies.smooth_convergence import smooth_convergence

    kw = dict(slip_velocities=(1e-3, 1e-4), cases=(("shifted-circle", 3.6), ("ellipse", 4.8)))
    a = smooth_convergence(jobs=1, **kw).as_dict()
    b = smooth_convergence(jobs=2, **kw).as_dict()
    for ca, cb in zip(a["cases"], b["cases"]):
        assert ca["gait"] == cb["gait"]
        assert [p["delta_d_over_l"] for p in cb["points"]] == pytest.approx(
            [p["delta_d_over_l"] for p in ca["points"]], rel=1e-8)
        assert cb["rate"] == pytest.approx(ca["rate"], rel=1e-6)
