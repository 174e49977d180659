"""The geometric view of the no-slip snake (analytic.geometry, `snake geometry`, the report section).

Physics checked: the local connection is the project's Eq. 6 in the body frame and SE(2)-invariant; the
curvature D = -dA + [A_1, A_2] matches independent finite differences and transforms covariantly under a
change of body frame (which fixes the sign of the bracket); the chain's two symmetries (front-back reversal
and mirror reflection) act on A, D and the net motion as derived in the docstrings; the rotation is exact by
Stokes' theorem; the translation estimate converges at third order in the gait's amplitude; loops crossing
the singular set (Eq. 7) are flagged and classified by Eq. 8; the minimum-perturbation frame shrinks the
connection and the Stokes error; the hybrid model's slow limit is the no-slip motion.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from analytic import geometry as geo
from analytic.gaits import Gait, preset_gait
from analytic.kinematics import KinematicSingularityError, crossing_condition, det_wb, singular_curves
from analytic.physics import terms_at
from analytic.robot import RobotParams

PI = math.pi
PAPER = RobotParams()
LONG = RobotParams(h=0.15)  # eta = 1.5 (Fig. 2b-c)
RNG = np.random.default_rng(22)
#: Shapes away from the singular set: phi2 - phi1 in [0.4, 1.6], both angles in (-1.4, 1.4).
SHAPES = [np.array([p, p + d]) for p, d in zip(RNG.uniform(-1.4, -0.2, 6), RNG.uniform(0.4, 1.6, 6))]
#: A loop with no symmetry (it turns: Delta theta != 0), away from the singular set.
ASYM = Gait(-0.5, 0.3, 0.3, 0.2, 1.0)


def _motion_vec(ns: geo.NoSlipMotion) -> np.ndarray:
    return np.array([ns.delta_x_over_l, ns.delta_y_over_l, ns.delta_theta])


def test_local_connection_is_eq6_in_the_body_frame_and_se2_invariant():
    """xi = -A(phi) phidot: at any (x, y, theta) the world body velocity of Eq. 6 (W from physics.terms_at),
    rotated into link 0's frame, is -A phidot with A from the shape alone (SE(2) symmetry of the constraints);
    the vectorised connection_field (kinematics.lateral_velocities) equals local_connection (terms_at)."""
    for robot in (PAPER, LONG):
        for phi in SHAPES:
            A = geo.local_connection(robot, phi)
            assert np.allclose(geo.connection_field(robot, phi)[0], A, rtol=1e-13, atol=1e-15)
            for x, y, th in RNG.uniform(-3, 3, (3, 3)):
                phid = RNG.normal(size=2)
                q = np.r_[x, y, th, phi]
                W = terms_at(robot, q, np.zeros(5))[2]
                qdb = -np.linalg.solve(W[:, :3], W[:, 3:] @ phid)
                c, s = math.cos(th), math.sin(th)
                xi = np.array([c * qdb[0] + s * qdb[1], -s * qdb[0] + c * qdb[1], qdb[2]])
                assert np.allclose(xi, -A @ phid, rtol=1e-12, atol=1e-14)
            # the middle wheel sits at link 0's centre: its lateral constraint makes v_y = 0 identically
            assert np.all(A[1] == 0.0)


def test_local_connection_refuses_singular_shapes():
    """det W_b = 0 (Eq. 7): the symmetric line phi1 = phi2 and, for eta = 1.5, the non-symmetric branch
    (kinematics.singular_curves) are refused with a ValueError naming the singularity."""
    with pytest.raises(ValueError, match="singular"):
        geo.local_connection(PAPER, np.array([0.4, 0.4]))
    # Fig. 2c: eta = 1.5, phi1 = 65 deg has the non-symmetric singular shape phi2 ~ 194.5 deg
    p1 = math.radians(65.0)
    p2 = brentq(lambda x: det_wb(p1, x, LONG), math.radians(185.0), math.radians(200.0), xtol=1e-15)
    assert abs(math.degrees(p2) - 194.5) < 0.1
    assert any(np.min(np.hypot(c1 - p1, c2 - np.angle(np.exp(1j * p2)))) < 1e-2 for c1, c2 in singular_curves(1.5))
    with pytest.raises(ValueError, match="singular"):
        geo.local_connection(LONG, np.array([p1, p2]))
    with pytest.raises(ValueError, match="singular"):
        geo.constraint_curvature(PAPER, np.array([0.4, 0.4 + 1e-8]))


def test_curvature_matches_independent_finite_differences():
    """D = -(dA_2/dphi1 - dA_1/dphi2) + [A_1, A_2]: the module's 4th-order differences (step 1e-3) against
    2nd-order central differences of local_connection at step 1e-5 written here; D_y is the bracket alone
    (A_y = 0) and D_theta has no bracket part (the rotation is abelian)."""
    h = 1e-5
    for robot in (PAPER, LONG):
        for phi in SHAPES:
            cur = geo.constraint_curvature(robot, phi)
            e1, e2 = np.array([h, 0.0]), np.array([0.0, h])
            d1A2 = (geo.local_connection(robot, phi + e1)[:, 1] - geo.local_connection(robot, phi - e1)[:, 1]) / (2 * h)
            d2A1 = (geo.local_connection(robot, phi + e2)[:, 0] - geo.local_connection(robot, phi - e2)[:, 0]) / (2 * h)
            A = geo.local_connection(robot, phi)
            a, b = A[:, 0], A[:, 1]
            br = np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], 0.0])
            D = -(d1A2 - d2A1) + br
            scale = np.abs(D).max()
            assert np.allclose(cur.D, D, rtol=0, atol=1e-8 * scale), (cur.D, D)
            assert abs(cur.exterior[1]) < 1e-12 * scale and cur.bracket[2] == 0.0
            assert np.allclose(cur.D, cur.exterior + cur.bracket, rtol=1e-15, atol=0)


def test_curvature_is_covariant_under_a_change_of_body_frame():
    """Gauge covariance: for any frame change h(phi) in SE(2) the connection A' = Ad_{h^-1} A - h^-1 dh has the
    curvature D' = Ad_{h^-1} D. A wrong sign of the bracket or of the exterior part breaks this identity."""

    def h_of(p):
        p1, p2 = p[..., 0], p[..., 1]
        return np.stack([0.03 * np.sin(p1) + 0.01 * p2, -0.02 * np.cos(p1 * p2), 0.4 * np.sin(p1 - 2 * p2)], axis=-1)

    def dh_of(p):  # (..., 3, 2): d h_c / d phi_k
        p1, p2 = p[..., 0], p[..., 1]
        z = np.zeros_like(p1)
        return np.stack([np.stack([0.03 * np.cos(p1), z + 0.01], -1),
                         np.stack([0.02 * p2 * np.sin(p1 * p2), 0.02 * p1 * np.sin(p1 * p2)], -1),
                         np.stack([0.4 * np.cos(p1 - 2 * p2), -0.8 * np.cos(p1 - 2 * p2)], -1)], axis=-2)

    def A_new(p):
        A = geo.connection_field(PAPER, p)[0]
        h, dh = h_of(p), dh_of(p)
        c, s = np.cos(h[..., 2]), np.sin(h[..., 2])
        cols = []
        for k in range(2):
            ad = geo.adjoint_inverse(h, A[..., :, k])
            gh = np.stack([c * dh[..., 0, k] + s * dh[..., 1, k], -s * dh[..., 0, k] + c * dh[..., 1, k],
                           dh[..., 2, k]], axis=-1)
            cols.append(ad - gh)
        return np.stack(cols, axis=-1)

    P = np.array(SHAPES)
    D_new = geo.curvature_of(A_new, P)[0]
    D_body = geo.curvature_field(PAPER, P)[0]
    expect = geo.adjoint_inverse(h_of(P), D_body)
    assert np.allclose(D_new, expect, rtol=0, atol=1e-8 * np.abs(expect).max())
    # the identity is not trivially satisfied: with the bracket's sign flipped it fails
    D_flip = geo.curvature_of(A_new, P)[1] - geo.curvature_of(A_new, P)[2]
    assert not np.allclose(D_flip, expect, rtol=0, atol=1e-3 * np.abs(expect).max())


def test_reversal_and_reflection_symmetries():
    """Derived symmetries of the chain (front and rear links equal, any eta), each a shape map sigma with an
    SE(2) automorphism M such that xi' = M xi along mapped trajectories, hence A(sigma phi) dsigma = M A(phi)
    and D(sigma phi) det(dsigma) = M D(phi):
    - front-back reversal: link 2 becomes the front link, the frame turns by pi: sigma(phi1, phi2) = (-phi2, -phi1),
      M = Ad_{rot pi} = diag(-1, -1, 1); so D_x, D_y are symmetric and D_theta antisymmetric about phi2 = -phi1;
    - mirror reflection y -> -y of the whole robot: sigma = -identity, M = diag(1, -1, -1).
    Consequence checked on the exact no-slip motion and the Stokes estimate: the mirrored Eq. 9 loop
    (alpha, beta -> -alpha, -beta) moves by (Dx, -Dy, -Dtheta)."""
    S = np.array([[0.0, -1.0], [-1.0, 0.0]])
    Mrev, Mref = np.diag([-1.0, -1.0, 1.0]), np.diag([1.0, -1.0, -1.0])
    for robot in (PAPER, LONG):
        for phi in SHAPES:
            A, D = geo.local_connection(robot, phi), geo.constraint_curvature(robot, phi).D
            assert np.allclose(geo.local_connection(robot, S @ phi) @ S, Mrev @ A, atol=1e-13)
            assert np.allclose(geo.local_connection(robot, -phi) @ (-np.eye(2)), Mref @ A, atol=1e-13)
            tol = 1e-8 * np.abs(D).max()
            assert np.allclose(-geo.constraint_curvature(robot, S @ phi).D, Mrev @ D, atol=tol)
            assert np.allclose(geo.constraint_curvature(robot, -phi).D, Mref @ D, atol=tol)
    g = ASYM
    mirrored = Gait(-g.alpha1, -g.alpha2, -g.beta1, -g.beta2, g.omega)
    for f in (lambda gg: _motion_vec(geo.no_slip_motion(PAPER, gg)),
              lambda gg: np.array([(s := geo.stokes_estimate(PAPER, gg)).delta_x_over_l, s.delta_y_over_l,
                                   s.delta_theta])):
        a, b = f(g), f(mirrored)
        assert np.allclose(b, np.diag([1.0, -1.0, -1.0]) @ a, rtol=1e-9, atol=1e-11)
        assert abs(a[2]) > 1e-2  # the loop does turn: the check is not 0 == 0


@pytest.mark.parametrize("gait", [ASYM, preset_gait("shifted-circle", 2.0), Gait(-0.9, -0.1, -0.25, 0.35, 3.0)],
                         ids=["asymmetric", "shifted-circle", "counter-clockwise"])
def test_rotation_is_exact_by_stokes(gait):
    """Delta theta of the exact no-slip motion (Eq. 6 integrated, rtol 1e-11) equals the area integral of
    D_theta over the loop: the rotation group is abelian, so Stokes' theorem is exact (quadrature tolerance)."""
    st, ns = geo.stokes_estimate(PAPER, gait), geo.no_slip_motion(PAPER, gait)
    assert not st.crosses_singular
    assert abs(st.delta_theta - ns.delta_theta) < 1e-9


def test_no_slip_motion_is_geometric_and_the_hybrid_models_slow_limit():
    """The no-slip net motion does not depend on omega (Eq. 6 is time-invariant), and at omega = 1 the hybrid
    model's periodic orbit (all wheels sticking) moves by the same Delta d / l."""
    from snake_mj.studies.engines import run_periodic

    a = geo.no_slip_motion(PAPER, preset_gait("shifted-circle", 1.0))
    b = geo.no_slip_motion(PAPER, preset_gait("shifted-circle", 7.3))
    assert np.allclose(_motion_vec(a), _motion_vec(b), rtol=1e-9, atol=1e-12)
    res = run_periodic("analytic", PAPER, preset_gait("shifted-circle", 1.0))
    assert max(res.metrics.slip_percent) == 0.0
    assert abs(res.metrics.delta_d_over_l - a.delta_d_over_l) < 1e-8


@pytest.mark.parametrize("center,beta", [((-0.2 * PI, 0.2 * PI), (0.1 * PI, 0.1 * PI)), ((-0.5, 0.3), (0.3, 0.2))],
                         ids=["shifted-circle", "asymmetric"])
def test_translation_stokes_error_is_third_order(center, beta):
    """Hatton & Choset: the area integral of D is the net motion (exponential coordinates) to second order in
    the loop's size, so its error is O(eps^3) while the motion is O(eps^2). Measured on amplitudes eps, eps/2,
    eps/4, eps/8: the observed orders log2(err(eps) / err(eps/2)) lie in [2.5, 3.5], the motion's near 2."""
    errs, sizes = [], []
    for e in (0.5, 0.25, 0.125, 0.0625):
        g = Gait(center[0], center[1], e * beta[0], e * beta[1], 1.0)
        st, ns = geo.stokes_estimate(PAPER, g), geo.no_slip_motion(PAPER, g)
        errs.append(math.hypot(st.delta_x_over_l - ns.log[0], st.delta_y_over_l - ns.log[1]))
        sizes.append(math.hypot(*ns.log[:2]))
    order = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    size_order = np.log2(np.array(sizes[:-1]) / np.array(sizes[1:]))
    assert np.all((order > 2.5) & (order < 3.5)), order
    assert np.all(np.abs(size_order - 2.0) < 0.2), size_order


def test_singular_gaits_are_flagged_and_classified_by_eq8():
    """The circle and the ellipse cross phi1 = phi2 twice a period (Eq. 7): the Stokes estimate is refused
    (NaN, crosses_singular). At the circle's crossings W_s phidot lies in the range of W_b (Eq. 8, also by
    kinematics.crossing_condition), so its no-slip motion is finite; the ellipse breaks Eq. 8 and its no-slip
    body velocity is unbounded: no_slip_motion raises. The shifted circle crosses nothing."""
    for name, bounded in (("circle", True), ("ellipse", False)):
        g = preset_gait(name, 1.0)
        st = geo.stokes_estimate(PAPER, g)
        assert st.crosses_singular and math.isnan(st.delta_x_over_l) and len(st.crossings) == 2
        for c in st.crossings:
            assert abs(c.phi1 - c.phi2) < 1e-9 and c.bounded is bounded
            _, qd, _ = g.shape(c.t)
            eq8 = crossing_condition(c.phi1, c.phi2, *qd) / np.linalg.norm(qd)
            assert bool(abs(eq8) < 1e-9) is bounded
    ns = geo.no_slip_motion(PAPER, preset_gait("circle", 1.0))
    assert math.isfinite(ns.delta_d_over_l) and ns.delta_d_over_l > 1.0
    with pytest.raises(KinematicSingularityError, match="Eq. 8"):
        geo.no_slip_motion(PAPER, preset_gait("ellipse", 1.0))
    sc = geo.stokes_estimate(PAPER, preset_gait("shifted-circle", 1.0))
    assert not sc.crosses_singular and sc.crossings == ()


def test_minimum_perturbation_frame_shrinks_connection_and_stokes_error():
    """Hatton & Choset's minimum-perturbation coordinates around the shifted circle: the integral of |A|^2 over
    the domain falls, the frame's own Stokes estimate is closer to that frame's exact motion than the body
    frame's is to the body's (at least 10 times), and the rotation is the same in every frame (conjugation in
    SE(2) keeps it)."""
    g = preset_gait("shifted-circle", 1.0)
    fr = geo.gait_frame(PAPER, g)
    assert fr.mask.all() and fr.cost_new < 0.2 * fr.cost_body
    st, ns = geo.stokes_estimate(PAPER, g), geo.no_slip_motion(PAPER, g)
    stm, nsm = geo.stokes_estimate(PAPER, g, fr), geo.no_slip_motion(PAPER, g, fr)
    err = math.hypot(st.delta_x_over_l - ns.log[0], st.delta_y_over_l - ns.log[1])
    err_m = math.hypot(stm.delta_x_over_l - nsm.log[0], stm.delta_y_over_l - nsm.log[1])
    assert err_m < 0.1 * err, (err, err_m)
    assert abs(nsm.delta_theta - ns.delta_theta) < 1e-12
    # the frame change at the start of the period is a genuine one (not the identity)
    assert np.linalg.norm(fr.h_at(np.asarray(g.shape(0.0)[0]))) > 1e-3


def test_cli_geometry_json_and_bad_input(capsys, tmp_path):
    """`snake geometry --json` prints the contract's keys with the module's numbers; a bad value exits 2 naming
    the flag; --out writes geometry.json and the four figures (the circle: crosses_singular, null Stokes)."""
    from snake_mj.cli.main import main

    assert main(["geometry", "--gait", "shifted-circle", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["stokes"]) == {"delta_x_over_l", "delta_y_over_l", "delta_theta"}
    assert set(out["no_slip"]) >= {"delta_x_over_l", "delta_y_over_l", "delta_theta", "delta_d_over_l"}
    assert out["frame"] == "body" and out["crosses_singular"] is False
    st = geo.stokes_estimate(PAPER, preset_gait("shifted-circle", 1.0))
    assert out["stokes"]["delta_x_over_l"] == pytest.approx(st.delta_x_over_l, rel=1e-12)
    assert main(["geometry", "--gait", "shifted-circle", "--beta1", "nan", "--json"]) == 2
    assert "--beta1" in capsys.readouterr().err
    assert main(["geometry", "--links", "4", "--gait", "wave"]) == 2
    assert "--links" in capsys.readouterr().err
    assert main(["geometry", "--gait", "circle", "--json", "--out", str(tmp_path / "g")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["crosses_singular"] is True and out["stokes"]["delta_x_over_l"] is None
    assert out["no_slip"]["delta_d_over_l"] > 1.0
    saved = json.loads((tmp_path / "g" / "geometry.json").read_text())
    assert saved["crosses_singular"] is True and len(saved["figures"]) == 4
    for p in saved["figures"].values():
        assert Path(p).stat().st_size > 10_000
    assert not list((tmp_path / "g").rglob("*.tmp"))


def test_report_section_numbers_come_from_the_computation(tmp_path):
    """geometry_section's Markdown holds the heading, the four figures (written into out/figures) and the design
    subsection's figure, and the
    shifted circle's Stokes and no-slip numbers as the module computes them; the 5 % departure of the hybrid
    model from the no-slip Delta d is a root: there |Delta d_hybrid / Delta d_no-slip - 1| = 0.05."""
    from snake_mj.report.geometry_section import geometry_section, hybrid_departure
    from snake_mj.studies.engines import run_periodic

    md = geometry_section(tmp_path, PAPER, hybrid=False)
    assert md.startswith("## The geometric view")
    for name in ("connection_body", "curvature_body", "connection_minpert", "curvature_minpert"):
        assert (tmp_path / "figures" / f"geometry_{name}.png").is_file()
        assert f"figures/geometry_{name}.png" in md
    st = geo.stokes_estimate(PAPER, preset_gait("shifted-circle", 1.0))
    ns = geo.no_slip_motion(PAPER, preset_gait("shifted-circle", 1.0))
    assert f"| shifted-circle | no | {st.delta_x_over_l:.4f} | {st.delta_y_over_l:.4f} |" in md
    assert f"{ns.delta_d_over_l:.4f}" in md
    # the design subsection (tests/test_geometry_design.py checks its numbers) with its figure
    assert "### Geometric gait design" in md and (tmp_path / "figures" / "geometry_design.png").is_file()
    dep = hybrid_departure(PAPER, "shifted-circle", ns.delta_d_over_l, (3.0, 4.5))
    w = dep["omega_departure"]
    assert w is not None and 3.0 < w < 4.5
    dd = run_periodic("analytic", PAPER, preset_gait("shifted-circle", w)).metrics.delta_d_over_l
    assert abs(abs(dd / ns.delta_d_over_l - 1.0) - 0.05) < 1e-3


def test_engines_figure_from_the_reports_sweeps(tmp_path):
    """engine_sweeps turns the comparisons (agreement.json points) and the circle study into per-gait sweeps, and
    engines_figure draws them beside the geometric lines (a PNG); a gait without a sweep is left out, none: None."""
    from snake_mj.report.geometry_section import engine_sweeps, engines_figure, gait_rows

    pt = {"delta_d_over_l": 0.5, "converged": True, "error": ""}
    cmps = {"shifted-circle": {"param": "omega", "points": [{"omega": w, "analytic": dict(pt), "mujoco": dict(pt)}
                                                           for w in (2.0, 3.0)]},
            "amplitude-ellipse": {"param": "beta", "points": []}}
    sw = engine_sweeps(cmps, {"hybrid": [dict(pt, omega=2.0)], "mujoco": []})
    assert set(sw) == {"shifted-circle", "circle"} and [p["omega"] for p in sw["shifted-circle"]["analytic"]] == [2, 3]
    rows = gait_rows(RobotParams())
    path = engines_figure(rows, sw, tmp_path / "f.png")
    assert path is not None and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert engines_figure(rows, {}, tmp_path / "g.png") is None
