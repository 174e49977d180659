"""Parameter validation: bad robot/gait input is refused with an error naming the parameter."""

import math

import numpy as np
import pytest

from analytic import Gait, RobotParams, preset_gait
from analytic.gaits import PRESETS


@pytest.mark.parametrize("name", ["h", "l", "m0", "m1", "m2", "mu0", "mu1", "mu2", "g"])
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "x"])
def test_robot_rejects_non_positive_or_non_finite(name, bad):
    """Lengths, masses, friction coefficients and g must be finite and positive."""
    with pytest.raises(ValueError, match=name):
        RobotParams(**{name: bad})


def test_robot_defaults_are_the_papers():
    """Section 3/5: l = h = 0.1 m, 0.17 kg links, mu = 0.2, N_i = m_i g, rods' inertias."""
    r = RobotParams()
    assert (r.h, r.l, r.m0, r.mu1, r.g) == (0.1, 0.1, 0.17, 0.2, 9.81)
    assert r.eta == 1.0
    np.testing.assert_allclose(r.friction_bounds, 0.2 * 0.17 * 9.81)
    np.testing.assert_allclose(r.inertias, 0.17 * 0.01 / 3)


@pytest.mark.parametrize("bad", [0.0, -2.0, math.nan, math.inf])
def test_gait_rejects_bad_omega(bad):
    """omega <= 0 or non-finite has no gait."""
    with pytest.raises(ValueError, match="omega"):
        Gait(0, 0, 0.1, 0.1, bad)


def test_gait_rejects_nan_amplitude():
    with pytest.raises(ValueError, match="beta1"):
        Gait(0, 0, math.nan, 0.1, 1.0)


def test_gait_derivatives_are_exact():
    """Eq. 9: the returned rates equal finite differences of the angles."""
    g = preset_gait("ellipse", 3.7)
    t, e = 0.4, 1e-6
    q, qd, qdd = g.shape(t)
    np.testing.assert_allclose(qd, (g.shape(t + e)[0] - g.shape(t - e)[0]) / (2 * e), rtol=1e-8)
    np.testing.assert_allclose(qdd, (g.shape(t + e)[1] - g.shape(t - e)[1]) / (2 * e), rtol=1e-7)
    assert g.shape_scalars(t) == pytest.approx((*q, *qd, *qdd))


def test_presets():
    """docs/design.md presets and Section 5.3's amplitude families."""
    sc = preset_gait("shifted-circle", 1.0)
    assert (sc.alpha1, sc.alpha2, sc.beta1, sc.beta2) == pytest.approx((-0.2 * math.pi, 0.2 * math.pi,
                                                                        0.1 * math.pi, 0.1 * math.pi))
    el = preset_gait("amplitude-ellipse", 0.3, beta=1.2)
    assert el.beta2 == pytest.approx(1.2) and el.beta1 == pytest.approx(1.0)
    for name in PRESETS:
        beta = 0.5 if name.startswith("amplitude") else None
        assert preset_gait(name, 2.0, beta=beta).period == pytest.approx(math.pi)
    with pytest.raises(ValueError, match="unknown gait"):
        preset_gait("zigzag", 1.0)
    with pytest.raises(ValueError, match="beta"):
        preset_gait("amplitude-ellipse", 1.0)
