"""Geometric gait design (analytic.geometry_design, `snake geometry --optimal`, the report's design subsection).

Physics checked: the fast Magnus integrator is the exact no-slip motion (Eq. 6) at 4th order; the curvature-optimal
loop moves at least as far as the shifted circle (and as every sampled feasible loop) at the same bound, respects
the amplitude bound and the clearance from the singular set (Eq. 7), and is found deterministically; the no-slip
Delta d grows without bound as a loop nears the singular line (why a clearance is part of the bound); the hybrid
model at low omega (no wheel slips) moves the optimum by its no-slip Delta d.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from analytic import geometry as geo
from analytic import geometry_design as design
from analytic.gaits import Gait
from analytic.robot import RobotParams

PI = math.pi
PAPER = RobotParams()


@pytest.fixture(scope="module")
def opt() -> design.OptimalLoop:
    return design.cached_optimal_loop(PAPER)


def test_magnus_motion_is_the_exact_no_slip_motion():
    """magnus_motion (4th-order Magnus on the connection A) against analytic.geometry.no_slip_motion (solve_ivp,
    rtol 1e-11) on the shifted circle and on a turning first-order loop with psi != pi/2: agreement to 1e-8 at the
    search's 128 steps, and the error falls by >= 2^3.5 per halving of the step (4th order)."""
    for x in (design.SHIFTED_CIRCLE, (-0.5, 0.3, 0.3, 0.2, 1.1)):
        g = design.loop_gait(x)
        ex = geo.no_slip_motion(PAPER, g)
        exact = np.array([ex.delta_x_over_l, ex.delta_y_over_l, ex.delta_theta])
        errs = [np.abs(design.magnus_motion(PAPER, g, n) - exact).max() for n in (32, 64, 128)]
        assert errs[2] < 1e-8, errs
        assert errs[0] / errs[1] > 2**3.5, errs
    assert abs(exact[2]) > 1e-3  # the second loop turns: the rotation is checked too


def test_optimum_beats_the_shifted_circle_and_is_a_constrained_local_maximum(opt):
    """At the default bound (the shifted circle's extent 0.3 pi and its clearance) the shifted circle is feasible,
    its Delta d is the paper's 0.52 l (Section 3), and the optimum's exact no-slip Delta d / l is >= its (the
    optimiser could fail this). Local optimality: of 300 random perturbations of size 1e-3 (seeded), none that
    stays feasible moves farther (an unconverged SLSQP run, maxiter = 2, fails this: measured +7.8e-3)."""
    ref = np.array(design.SHIFTED_CIRCLE)
    assert design.loop_extent(ref) <= opt.phi_max + 1e-12
    assert np.min(np.abs(design.relative_det(PAPER, ref, design.N_CHECK))) >= opt.clearance * (1 - 1e-12)
    assert abs(opt.reference_no_slip.delta_d_over_l - 0.52) < 0.01
    assert opt.no_slip.delta_d_over_l >= opt.reference_no_slip.delta_d_over_l
    x0 = np.array(opt.params)
    side = np.sign(design.relative_det(PAPER, x0, 1)[0])
    m = design.magnus_motion(PAPER, opt.gait)
    d0 = math.hypot(m[0], m[1])
    assert abs(d0 - opt.no_slip.delta_d_over_l) < 1e-8
    rng = np.random.default_rng(22)
    feasible = 0
    for _ in range(300):
        x = x0 + 1e-3 * rng.normal(size=5)
        if design.loop_extent(x) > opt.phi_max or np.min(side * design.relative_det(PAPER, x)) < opt.clearance:
            continue
        feasible += 1
        m = design.magnus_motion(PAPER, design.loop_gait(x))
        assert math.hypot(m[0], m[1]) <= d0 + 1e-8, x
    assert feasible >= 10


def test_optimum_respects_the_bound_and_avoids_the_singular_set(opt):
    """The optimum's extent max |phi_j(t)| is within phi_max; det W_b keeps one sign along the loop (4096 samples)
    with |det W_b| / (h + l) >= the clearance (to the constraint's sampling, 1e-4); no singular crossing; its
    Stokes estimate exists (its sweep avoids the singular set) and agrees with the exact Delta theta (Stokes)."""
    assert opt.extent <= opt.phi_max + 1e-9
    rel = design.relative_det(PAPER, opt.params, design.N_CHECK)
    assert np.all(np.sign(rel) == np.sign(rel[0]))
    assert np.min(np.abs(rel)) >= opt.clearance * (1 - 1e-4)
    assert opt.crossings == () and geo.singular_crossings(PAPER, opt.gait) == []
    assert not opt.stokes.crosses_singular
    assert abs(opt.stokes.delta_theta - opt.no_slip.delta_theta) < 1e-9


def test_optimiser_is_deterministic_and_start_independent(opt):
    """A second run from one of the default starts gives the bit-identical loop, Delta d and evaluation count of the
    default run's from that start; and the default starts (four loops on the reference's side) all end at the same
    Delta d / l within 1e-7."""
    start = design.default_starts(design.DEFAULT_PHI_MAX)[1]
    a = design.optimal_loop(PAPER, starts=[start])
    assert a.starts[0] == opt.starts[1]
    dds = [s.delta_d_over_l for s in opt.starts]
    assert all(s.feasible for s in opt.starts) and max(dds) - min(dds) < 1e-7


def test_no_slip_delta_d_diverges_towards_the_singular_line():
    """Why the bound includes a clearance: shifted circles (beta = 0.1 pi) moved along phi2 = -phi1 towards the
    singular line phi1 = phi2 (Eq. 7) move farther and farther per period (exact no-slip Delta d strictly rising
    while the clearance falls), more than fourfold before touching it."""
    clear, dd = [], []
    for c in (0.2, 0.15, 0.12, 0.105, 0.101):
        x = (-c * PI, c * PI, 0.1 * PI, 0.1 * PI, 0.5 * PI)
        clear.append(float(np.min(np.abs(design.relative_det(PAPER, x, design.N_CHECK)))))
        m = design.magnus_motion(PAPER, design.loop_gait(x), 512)
        dd.append(math.hypot(m[0], m[1]))
    assert np.all(np.diff(clear) < 0) and np.all(np.diff(dd) > 0), (clear, dd)
    assert dd[-1] > 4 * dd[0]


def test_hybrid_model_at_low_omega_reproduces_the_optimums_no_slip_delta_d(opt):
    """At omega = 1 rad/s no wheel slips on the optimum's periodic orbit (analytic engine) and its Delta d / l equals
    the exact no-slip one to 1e-6; the subsection's table is those orbits' numbers."""
    from snake_mj.report.geometry_section import design_survival
    from snake_mj.studies.engines import run_periodic

    res = run_periodic("analytic", PAPER, opt.gait.with_omega(1.0))
    assert max(res.metrics.slip_percent) == 0.0
    assert abs(res.metrics.delta_d_over_l - opt.no_slip.delta_d_over_l) < 1e-6
    rows = design_survival(PAPER, opt, (1.0, 4.0))
    assert rows[0]["opt"] == pytest.approx(res.metrics.delta_d_over_l, rel=1e-12)
    ref4 = run_periodic("analytic", PAPER, Gait(-0.2 * PI, 0.2 * PI, 0.1 * PI, 0.1 * PI, 4.0)).metrics
    assert rows[1]["ref"] == pytest.approx(ref4.delta_d_over_l, rel=1e-9)
    assert rows[1]["opt_slip"] > 0.0  # at omega = 4 friction is in play


def test_cli_optimal_json_and_bad_values(opt, capsys):
    """`snake geometry --optimal --json` prints the optimum's parameters and Delta d as the module computes them;
    bad --phi-max / --clearance values, or either without --optimal, exit 2 naming the flag."""
    from snake_mj.cli.main import main

    assert main(["geometry", "--optimal", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["delta_d_over_l"] == pytest.approx(opt.no_slip.delta_d_over_l, rel=1e-12)
    assert [out["optimal"]["params"][k] for k in design.PARAMS] == pytest.approx(list(opt.params), rel=1e-12)
    assert out["optimal"]["phi_max"] == pytest.approx(0.3 * PI) and out["optimal"]["crosses_singular"] is False
    for argv, flag in ((["--optimal", "--phi-max", "nan"], "--phi-max"), (["--optimal", "--phi-max", "4"], "--phi-max"),
                       (["--optimal", "--clearance", "-1"], "--clearance"), (["--phi-max", "1"], "--phi-max")):
        assert main(["geometry", *argv, "--json"]) == 2
        assert flag in capsys.readouterr().err


def test_report_subsection_numbers_come_from_the_computation(opt, tmp_path):
    """design_blocks without orbits: the subsection's heading, the design figure, the optimum's parameters and
    Delta d as computed, both circle and ellipse crossings in the caption with Eq. 8 holding / failing; the survival
    sentence names the worst frequency of the rows it is given."""
    from snake_mj.report.geometry_section import _markdown, design_blocks, survival_sentence

    (tmp_path / "figures").mkdir()
    md = _markdown(design_blocks(tmp_path, PAPER, hybrid=False), tmp_path)
    assert "### Geometric gait design" in md and "figures/geometry_design.png" in md
    assert (tmp_path / "figures" / "geometry_design.png").stat().st_size > 10_000
    assert f"{opt.no_slip.delta_d_over_l:.4f}" in md and f"psi = {opt.params[4]:.4f}" in md
    assert "circle at phi1 = phi2" in md and "Eq. 8 holds" in md and "Eq. 8 fails" in md
    rows = [{"omega": 1.0, "opt": opt.no_slip.delta_d_over_l, "opt_slip": 0.0,
             "ref": opt.reference_no_slip.delta_d_over_l, "ref_slip": 0.0},
            {"omega": 5.0, "opt": 0.1, "opt_slip": 90.0, "ref": 0.3, "ref_slip": 80.0}]
    txt = survival_sentence(opt, rows)
    assert "worst is omega = 5 rad/s" in txt and "falls behind it at 5" in txt
