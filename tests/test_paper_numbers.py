"""Every number the paper states, from our engine, within the table's one agreement rule.

Rule (snake_mj.paper.reproduce.last_digit_unit): a value printed with n digits is trusted to +-1 unit of
its last digit. Quantities that depend on gravity are compared at g = 10 m/s^2: Delta theta at
omega = 3.6 and 10 both miss by 5% with g = 9.81 and both match with g = 10, so that is the
constant the paper used (frequencies scale exactly with sqrt(g), see test_g_is_a_frequency_scale).
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from analytic import RobotParams, preset_gait
from analytic.periodic import periodic_solution
from analytic.torque_input import paper_appendix_c
from snake_mj.paper.reproduce import last_digit_unit

G10 = RobotParams(g=10.0)


def close(ours, printed):
    return abs(ours - float(printed)) <= last_digit_unit(printed) * (1 + 1e-9)


def metrics(gait, omega, robot=G10):
    return periodic_solution(robot, preset_gait(gait, omega)).metrics


def test_rule():
    assert last_digit_unit("0.0273") == pytest.approx(1e-4) and last_digit_unit("≈ 6.6") == pytest.approx(0.1)


@pytest.mark.parametrize("omega,dd,dth", [(3.6, "0.54", "0.0273"), (10.0, "0.37", "0.0161")])
def test_shifted_circle_displacement_and_rotation(omega, dd, dth):
    """Section 5.1: Delta d and Delta theta at omega = 3.6 and 10 (with slip)."""
    m = metrics("shifted-circle", omega)
    assert close(m.delta_d_over_l, dd) and close(m.delta_theta, dth)


def test_radius_of_curvature_at_3_6():
    """Section 5.1: rho = Delta d / Delta theta = 19.6 l at omega = 3.6."""
    m = metrics("shifted-circle", 3.6)
    assert close(m.delta_d_over_l / m.delta_theta, "19.6")


def test_no_slip_displacement():
    """Section 3: Delta d = 0.52 l (ours 0.5118, inside the rule; the paper's digit is high)."""
    assert close(metrics("shifted-circle", 2.0).delta_d_over_l, "0.52")


def test_ellipse_at_4_8():
    """Section 5.2: Delta d = 4.6 l and zero net rotation under the singular ellipse gait."""
    m = metrics("ellipse", 4.8)
    assert close(m.delta_d_over_l, "4.6") and abs(m.delta_theta) < 1e-6


def _slip(omega):
    return metrics("shifted-circle", omega).slip_percent


@pytest.mark.slow
def test_characteristic_frequencies():
    """Fig. 9: slip onset 2.7, all-wheel slip 9.4, reversal ~6.6, maximum curvature 6.28 (root-found)."""
    from snake_mj.studies.frequencies import _bisect

    onset = _bisect(lambda w: max(_slip(w)) > 0, 2.0, 3.0, 1e-4)
    allslip = _bisect(lambda w: min(_slip(w)) > 0, 9.0, 10.0, 1e-4)
    rev = brentq(lambda w: metrics("shifted-circle", w).d_p_over_l, 6.0, 7.0, xtol=1e-4)
    from scipy.optimize import minimize_scalar

    kmax = minimize_scalar(lambda w: -metrics("shifted-circle", w).kappa, bounds=(5.8, 6.8), method="bounded",
                           options={"xatol": 1e-4}).x
    assert close(onset, "2.7") and close(allslip, "9.4") and close(rev, "6.6") and close(kmax, "6.28")
    # Our finding (see README): the reversal comes just before wheel 0 slips the whole period.
    full = _bisect(lambda w: _slip(w)[0] >= 100 - 1e-6, 6.0, 7.0, 1e-4)
    assert rev < full


@pytest.mark.slow
def test_amplitude_crossover_and_power_law():
    """Fig. 12 (omega = 0.3): Delta d of the ellipse exceeds the shifted circle's below ~1.2 rad;
    the shifted circle's Delta d grows as beta^2; only wheel 0 slips, 100% at small amplitude."""
    r = RobotParams()

    def dd(name, b):
        return periodic_solution(r, preset_gait(name, 0.3, beta=b)).metrics

    cross = brentq(lambda b: dd("amplitude-ellipse", b).delta_d_over_l
                   - dd("amplitude-shifted-circle", b).delta_d_over_l, 0.8, 1.5, xtol=1e-5)
    assert close(cross, "1.2")
    b = np.array([0.02, 0.04, 0.08])
    slope = np.polyfit(np.log(b), np.log([dd("amplitude-shifted-circle", x).delta_d_over_l for x in b]), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.05)
    small = dd("amplitude-ellipse", 0.003).slip_percent
    assert small[0] == pytest.approx(100.0) and small[1] == small[2] == 0.0


def test_appendix_c_singular_time():
    """Appendix C: torques drive the robot to phi1 = phi2 at t_s ~ 0.49 s, crossing with phi1dot = -phi2dot."""
    run = paper_appendix_c()
    assert close(run.t_singular, "0.49")
    assert run.qd_singular[3] == pytest.approx(-run.qd_singular[4], rel=1e-6)
    assert math.isfinite(np.abs(run.qd).max())
