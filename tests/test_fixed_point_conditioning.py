"""A fixed point of the Poincare map is reported converged only where the residual pins it: the error bound
||(I - dP)^-1|| |P(xi) - xi| below tol (analytic.poincare.fixed_point_conditioning), and the dimensionless group
omega^2 l / (mu g) (Appendix A) decides the result, whichever of omega, mu or g is changed to reach it."""

import math

import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.poincare import RESIDUAL_FLOOR, fixed_point_conditioning, periodic_fixed_point

L, MU, G = 0.1, 0.2, 9.81  # the paper's robot: side link half-length, friction, gravity
OMEGA = 5.0  # the frequency of the mu and g routes


def routes(pi: float) -> dict[str, tuple[float, float, float]]:
    """(omega, mu, g) reaching omega^2 l / (mu g) = pi three ways: by omega, by mu, by g (the rest the paper's)."""
    return {"omega": (math.sqrt(pi * MU * G / L), MU, G),
            "mu": (OMEGA, OMEGA**2 * L / (pi * G), G),
            "g": (OMEGA, MU, OMEGA**2 * L / (pi * MU))}


def solve(route: tuple[float, float, float]):
    omega, mu, g = route
    return periodic_fixed_point(RobotParams.with_mu(mu, g=g), preset_gait("shifted-circle", omega))


@pytest.mark.parametrize("pi", [0.01, 1.0, 10.0, 100.0, 300.0, 3000.0])
def test_invariance_where_the_orbit_is_determined(pi):
    """Where the multipliers stay clear of 1 (0.01: all wheels stick; 1: all stick at the section; 10: one wheel
    slips there; 100, 300, 3000: all slip, slowest multiplier 0.944, 0.981, 0.998, the factor from residual to
    error up to ~5e3), every route converges, to the same Delta d / l and slip % (to the solver's accuracy),
    with an error bound below tol."""
    res = {name: solve(r) for name, r in routes(pi).items()}
    for name, r in res.items():
        assert r.converged, (name, r.info.get("reason"))
        c = r.info["conditioning"]
        assert c is None or c["error_bound"] < r.info["tol"], (name, c)
    ref = res["omega"].metrics
    for name, r in res.items():
        assert r.metrics.delta_d_over_l == pytest.approx(ref.delta_d_over_l, abs=1e-8), name
        np.testing.assert_allclose(r.metrics.slip_percent, ref.slip_percent, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("pi", [1e3, 1e6, 1e9, 1e12])
def test_extreme_group_converges_honestly_or_says_not(pi):
    """At large omega^2 l / (mu g) friction acts ~1/pi per period: every multiplier nears 1, the period map is
    nearly the identity and a residual below tol holds far from the orbit (1e9 and 1e12: two routes gave
    Delta d / l 1.144 and 1.231, 0.886 and 1.101, both "converged"). Each route either converges, to the value
    the others converge to, or reports not converged with its reason."""
    res = {name: solve(r) for name, r in routes(pi).items()}
    done = {name: r for name, r in res.items() if r.converged}
    for name, r in res.items():
        if not r.converged:
            assert r.info.get("reason"), name
            assert r.info["floquet"] is None, name
    for name, r in done.items():
        c = r.info["conditioning"]
        assert c is None or c["error_bound"] < r.info["tol"], (name, c)
        for other, o in done.items():
            assert r.metrics.delta_d_over_l == pytest.approx(o.metrics.delta_d_over_l, abs=1e-6), (name, other)


def test_well_conditioned_margins():
    """The margins docs/design.md quotes: at omega^2 l / (mu g) = 10 (multiplier 0.68) the factor from residual to
    error is 3.3 and the bound ~2e-11; at 100 the slowest multiplier is 0.944 and the point still converges."""
    c = solve(routes(10.0)["omega"]).info["conditioning"]
    assert c["inverse_norm"] == pytest.approx(3.3, abs=0.05) and c["error_bound"] < 1e-10
    r = solve(routes(100.0)["omega"])
    assert r.converged and r.info["floquet"][0] == pytest.approx(0.944, abs=5e-4)


def test_ill_conditioned_point_names_the_conditioning():
    """The defect's case (omega^2 l / (mu g) = 1e9 by omega): Newton's residual is below tol (~2e-9) but
    ||(I - dP)^-1|| ~ 1e11, so the point is reported not converged, the reason naming the bound."""
    r = solve(routes(1e9)["omega"])
    assert not r.converged
    assert r.info["residual"] < r.info["tol"]  # the residual alone would have accepted it
    assert "ill-conditioned" in r.info["reason"]
    c = r.info["conditioning"]
    assert c["inverse_norm"] > 1e8 and c["error_bound"] > r.info["tol"]


def test_conditioning_without_floquet_multipliers():
    """floquet=False (the optimiser's and MuJoCo's start) judges the point with Newton's own Jacobian: the defect's
    case is not converged there either, and a well-conditioned point gets the Floquet Jacobian's factor (3.3)."""
    omega, mu, g = routes(1e9)["omega"]
    r = periodic_fixed_point(RobotParams.with_mu(mu, g=g), preset_gait("shifted-circle", omega), floquet=False)
    assert not r.converged and "ill-conditioned" in r.info["reason"]
    omega, mu, g = routes(10.0)["omega"]
    r = periodic_fixed_point(RobotParams.with_mu(mu, g=g), preset_gait("shifted-circle", omega), floquet=False)
    assert r.converged and r.info["conditioning"]["inverse_norm"] == pytest.approx(3.3, abs=0.05)


def test_bound_covers_the_distance_to_a_linear_maps_fixed_point():
    """For an affine map P(x) = x* + J (x - x*) the first-order bound is exact to within the norm: the distance
    max |x - x*| never exceeds error_bound, and the bound scales as 1 / (1 - rho) as a multiplier rho nears 1."""
    rng = np.random.default_rng(3)
    N = np.eye(3)
    for _ in range(200):
        J = rng.normal(size=(3, 3)) * rng.uniform(0.05, 0.5)
        xs = rng.normal(size=3) * 0.1
        x = xs + rng.normal(size=3) * 10.0 ** rng.uniform(-9, -3)
        r = xs + J @ (x - xs) - x
        c = fixed_point_conditioning(J, N, float(np.max(np.abs(r))), x)
        assert np.max(np.abs(x - xs)) <= c.error_bound * (1 + 1e-9)
    for gap in (1e-2, 1e-6, 1e-10):
        c = fixed_point_conditioning(np.diag([1 - gap, 0.5, 0.0]), N, 1e-9, np.zeros(3))
        assert c.inverse_norm == pytest.approx(1 / gap, rel=1e-5)
        assert c.closest == pytest.approx(gap, rel=1e-5) and c.sigma_min == pytest.approx(gap, rel=1e-5)
        assert c.error_bound == pytest.approx(1e-9 / gap, rel=1e-5)


def test_conditioning_on_admissible_directions_and_floors():
    """A sticking wheel pins directions of the section (J on the 3 - k admissible ones, columns of N): the bound
    maps back through N. A zero residual is floored at the rounding of xi, and a multiplier exactly 1 (I - dP
    singular) bounds nothing."""
    N = np.linalg.qr(np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))[0]
    J = np.diag([0.5, 0.75])
    c = fixed_point_conditioning(J, N, 1e-10, np.zeros(3))
    assert c.inverse_norm == pytest.approx(np.linalg.norm(N @ np.diag([2.0, 4.0]) @ N.T, np.inf))
    assert fixed_point_conditioning(J, N, 0.0, np.full(3, 2.0)).error_bound == pytest.approx(
        c.inverse_norm * RESIDUAL_FLOOR * 2.0)
    singular = fixed_point_conditioning(np.eye(2), N, 1e-12, np.zeros(3))
    assert singular.error_bound == math.inf and singular.sigma_min == 0.0
    assert singular.as_json()["inverse_norm"] is None  # JSON has no infinity
    assert fixed_point_conditioning(np.zeros((0, 0)), np.zeros((3, 0)), 1e-3, np.zeros(3)).error_bound == 0.0
