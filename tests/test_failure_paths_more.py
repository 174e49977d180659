"""More failure paths no test reached (follow-up to test_failure_paths.py): the stops of the torque-input hybrid
integrator, of the no-slip kinematics, of the frequency optimiser and of the geometric gait design, the reference
driver's non-finite-state guard, and the field errors of a --gait-file. Each is triggered for real where the public
arguments allow it (monkeypatching only where noted) and its exception type and message are checked."""

from __future__ import annotations

import functools
import json
import math
import warnings

import numpy as np
import pytest

from analytic import RobotParams, preset_gait

PI = math.pi


# -- torque-input hybrid (analytic/torque_hybrid.py) -----------------------------------------------------------

def _torque_setup():
    from analytic.torque_hybrid import TorqueInput, appendix_c_start

    q0, qd0 = appendix_c_start()
    return RobotParams(), TorqueInput((0.0, 0.0), (0.02, 0.02), (0.0, 0.5 * PI), 6.0), q0, qd0


def test_torque_hybrid_chattering_guard_stops_after_max_short_short_segments():
    """simulate_torque_hybrid's chattering guard (more than max_short segments shorter than min_segment in a row is
    a RuntimeError): with min_segment = 10 s every segment of a 3 s run counts as short, so with max_short = 1 the
    run must stop at the second mode change - the same instant as that change in the unguarded run - and name the
    count, the threshold, the mode and the wheels. Matters because a Zeno-like run would otherwise spin forever
    (or until max_events) instead of saying it chatters."""
    from analytic.torque_hybrid import TorqueHybridOptions, simulate_torque_hybrid

    robot, tq, q0, qd0 = _torque_setup()
    full = simulate_torque_hybrid(robot, tq, q0, qd0, 3.0, n_samples=301)
    events = [e["t"] for e in full.info["events"]]
    assert len(events) >= 2
    with pytest.raises(RuntimeError, match=r"torque-hybrid run chatters at t = ([0-9.]+) s: 2 segments shorter "
                                           r"than 10 s in a row \(mode \(.*\), wheels \(.*\)\)") as info:
        simulate_torque_hybrid(robot, tq, q0, qd0, 3.0, n_samples=301,
                               options=TorqueHybridOptions(min_segment=10.0, max_short=1))
    t_stop = float(str(info.value).split("chatters at t = ")[1].split(" s")[0])
    assert t_stop == pytest.approx(events[1], rel=1e-7)


def test_torque_hybrid_integration_failure_is_a_runtime_error_not_a_nan_trajectory():
    """simulate_torque_hybrid's "integration failed" stop (solve_ivp status < 0): a constant joint torque of
    1e300 N m (finite, so TorqueInput accepts it) overflows the accelerations, the step size collapses, and the run
    must stop with a RuntimeError naming the time, the mode and scipy's reason - never return a trajectory of
    NaN/inf samples."""
    from analytic.torque_hybrid import TorqueInput, simulate_torque_hybrid

    robot, _, q0, qd0 = _torque_setup()
    huge = TorqueInput((1e300, 1e300), (0.0, 0.0), (0.0, 0.0), 0.0)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(RuntimeError, match=r"torque-hybrid integration failed at t = 0 s in mode \(.*\): "
                                               r"Required step size"):
            simulate_torque_hybrid(robot, huge, q0, qd0, 1.0, n_samples=11)


# -- no-slip kinematics (analytic/kinematics.py) ----------------------------------------------------------------

def test_kinematic_period_motion_reports_an_integration_failure():
    """kinematic_period_motion's "kinematic integration failed" stop: the paper's shifted circle (Eq. 9) at
    omega = 1.7e308 rad/s has a period of ~4e-308 s and shape velocities near the float limit, so DOP853 cannot
    take a step; the function must raise a RuntimeError with scipy's reason rather than return a meaningless
    q_b(T). The gait itself refuses such an omega now (analytic.gaits.require_omega), so the guard behind it is
    reached by setting omega past that check. The same gait at omega = 1 integrates (sanity)."""
    from analytic.gaits import FourierGait
    from analytic.kinematics import kinematic_period_motion

    robot = RobotParams()
    sc = FourierGait((-0.2 * PI, 0.2 * PI), ((0.1 * PI,), (0.0,)), ((0.0,), (0.1 * PI,)), 1.0)
    with pytest.raises(ValueError, match="omega must be within"):
        sc.with_omega(1.7e308)
    object.__setattr__(sc, "omega", 1.7e308)  # past the gait's own check
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(RuntimeError, match="kinematic integration failed: Required step size"):
            kinematic_period_motion(robot, sc)
    object.__setattr__(sc, "omega", 1.0)
    assert np.all(np.isfinite(kinematic_period_motion(robot, sc)))


# -- reference hybrid driver (analytic/hybrid.py) ---------------------------------------------------------------

def test_reference_driver_refuses_a_non_finite_segment_end(monkeypatch):
    """hybrid.simulate's "non-finite state" guard (the driver promises never to return NaN). A finite start is
    required (check_start) and DOP853 fails before it accepts a non-finite step, so this guard cannot be reached
    with real inputs; it is reached by MONKEYPATCHING scipy.integrate.solve_ivp to run for real and then report a
    NaN end state. The driver must raise HybridSimulationError("non-finite state") with the time, the state and
    the mode, not record the NaN."""
    import scipy.integrate

    from analytic.hybrid import HybridSimulationError, initial_state, simulate

    real = scipy.integrate.solve_ivp

    def nan_end(*a, **k):
        sol = real(*a, **k)
        sol.y[:, -1] = np.nan
        dense = sol.sol
        sol.sol = lambda s: np.full_like(dense(s), np.nan)
        return sol

    robot, gait = RobotParams(), preset_gait("shifted-circle", 3.6)
    y0 = initial_state(robot, gait)
    monkeypatch.setattr(scipy.integrate, "solve_ivp", nan_end)
    with pytest.raises(HybridSimulationError, match="non-finite state") as info:
        simulate(robot, gait, 0.0, 0.01 * gait.period, y0, record=False)
    err = info.value
    assert 0.0 < err.t <= 0.01 * gait.period and not np.all(np.isfinite(err.y)) and len(err.mode) == 3


# -- frequency optimiser (analytic/optimize.py) -----------------------------------------------------------------

def test_objective_value_refuses_a_non_converged_orbit(monkeypatch):
    """analytic.optimize.objective_value's "no periodic orbit found at omega" stop (the CLI's optimize command
    keys on this text). The solver's budget is not an argument of objective_value, so periodic_fixed_point is
    MONKEYPATCHED to the real solver with a tiny budget (1 transient period, 1 Newton step, 3 periods, tol 1e-300):
    at omega = 8 rad/s (slipping) it genuinely does not converge, and objective_value must raise a RuntimeError
    naming omega and the residual instead of returning the metric of an unconverged orbit."""
    import analytic.optimize as opt
    from analytic.poincare import periodic_fixed_point

    robot, gait = RobotParams(), preset_gait("shifted-circle", 3.6)
    monkeypatch.setattr(opt, "periodic_fixed_point",
                        functools.partial(periodic_fixed_point, tol=1e-300, max_newton=1, max_periods=3,
                                          transient_periods=1))
    with pytest.raises(RuntimeError, match=r"no periodic orbit found at omega = 8.0 \(residual [0-9.]+e[-+]\d+\)"):
        opt.objective_value(robot, gait, 8.0)


# -- geometric gait design (analytic/geometry_design.py) --------------------------------------------------------

def test_optimal_loop_refuses_an_unreachable_clearance():
    """optimal_loop's "no loop ... keeps the clearance" refusal: |det W_b| / (h + l) of a loop within the default
    phi_max is of order 1 (the reference loop's largest is ~1.25), so a clearance of 1000 is infeasible for every
    start; the search must raise a ValueError naming phi_max, the clearance and the remedy rather than return an
    infeasible loop. One start and maxiter = 5 keep it fast (both public arguments)."""
    from analytic.geometry_design import DEFAULT_PHI_MAX, optimal_loop, reference_loop, relative_det

    robot = RobotParams()
    assert np.max(np.abs(relative_det(robot, reference_loop(), 4096))) < 1000.0
    with pytest.raises(ValueError, match=r"no loop within phi_max = 0.9425 rad keeps the clearance 1000 from the "
                                         r"singular set \(Eq. 7\): lower the clearance or raise phi_max"):
        optimal_loop(robot, DEFAULT_PHI_MAX, clearance=1000.0, starts=[reference_loop()], maxiter=5)


# -- --gait-file field errors (analytic/gaits.py::gait_from_file) -----------------------------------------------

GOOD_JOINT = {"offset": 0.2 * PI, "cos": [0.1 * PI]}

FIELD_CASES = [
    # (id, file contents, omega argument, message fragments the error must contain after "--gait-file <path>")
    ("sin and amplitude together", {"omega": 2.0, "joints": [{"sin": [0.3], "amplitude": [0.3]}, GOOD_JOINT]},
     None, ["joints[0]", "give sin/cos or amplitude/phase, not both"]),
    ("cos and phase together", {"omega": 2.0, "joints": [GOOD_JOINT, {"cos": [0.3], "phase": [0.0]}]},
     None, ["joints[1]", "give sin/cos or amplitude/phase, not both"]),
    ("amplitude/phase lengths differ", {"joints": [{"amplitude": [0.3, 0.1], "phase": [0.0]}, GOOD_JOINT]},
     2.0, ["joints[0]", "amplitude and phase must be lists of the same length"]),
    ("non-numeric sin", {"omega": 2.0, "joints": [{"sin": ["wide"]}, GOOD_JOINT]},
     None, ["joints[0]", "sin must be a list of numbers, got ['wide']"]),
    # a string was read one character at a time: "05" as [0.0, 5.0]
    ("sin a string", {"omega": 2.0, "joints": [{"sin": "05"}, GOOD_JOINT]},
     None, ["joints[0]", "sin must be a list of numbers, got '05'"]),
    ("non-numeric offset", {"omega": 2.0, "joints": [{"offset": [1.0], "sin": [0.3]}, GOOD_JOINT]},
     None, ["joints[0]", "offset must be a number, got [1.0]"]),
    ("non-numeric amplitude", {"omega": 2.0, "joints": [GOOD_JOINT, {"amplitude": ["big"]}]},
     None, ["joints[1]", "could not convert string to float"]),
    ("joint not an object", {"omega": 2.0, "joints": [GOOD_JOINT, [0.3]]},
     None, ["joints[1] must be an object"]),
    ("missing omega", {"joints": [{"sin": [0.3]}, GOOD_JOINT]},
     None, ["no 'omega' in the file and none given"]),
    ("non-numeric omega string", {"omega": "fast", "joints": [{"sin": [0.3]}, GOOD_JOINT]},
     None, ["omega must be a number, got 'fast'"]),
    # a list escaped as a bare TypeError with no --gait-file; true loaded as omega = 1
    ("omega a list", {"omega": [2.0], "joints": [{"sin": [0.3]}, GOOD_JOINT]},
     None, ["omega must be a number, got [2.0]"]),
    ("omega true", {"omega": True, "joints": [{"sin": [0.3]}, GOOD_JOINT]},
     None, ["omega must be a number, got True"]),
    # a misspelled key was ignored, and the gait ran at the command's omega
    ("unknown top-level key", {"omgea": 2.0, "joints": [{"sin": [0.3]}, GOOD_JOINT]},
     2.0, ["unknown field(s) ['omgea']"]),
    ("non-finite coefficient", {"omega": 2.0, "joints": [{"sin": [1e400]}, GOOD_JOINT]},
     None, ["sin coefficient (joint 1, k = 1)"]),
]


@pytest.mark.parametrize("text, omega, fragments", [c[1:] for c in FIELD_CASES], ids=[c[0] for c in FIELD_CASES])
def test_gait_file_field_errors_name_the_file_and_the_problem(tmp_path, text, omega, fragments):
    """gait_from_file's field errors: each malformed field (sin/cos mixed with amplitude/phase, mismatched
    amplitude/phase lengths, a non-numeric value, a joint that is not an object, no omega anywhere, a non-finite
    coefficient) is a ValueError that starts with "--gait-file <path>" and names the joint and the problem, so the
    CLI can print one actionable line (exit 2) instead of a traceback or a silently wrong gait."""
    from analytic.gaits import gait_from_file

    path = tmp_path / "g.json"
    path.write_text(json.dumps(text))
    with pytest.raises(ValueError) as info:
        gait_from_file(path, omega)
    msg = str(info.value)
    assert msg.startswith(f"--gait-file {path}"), msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


def test_gait_file_omega_argument_wins_and_a_good_file_loads(tmp_path):
    """The counterpart of the "missing omega" error: the same file loads when omega is given, and a file's own
    omega is overridden by the argument (the documented precedence), with amplitude/phase converted to sin/cos."""
    from analytic.gaits import gait_from_file

    path = tmp_path / "g.json"
    path.write_text(json.dumps({"omega": 9.0, "joints": [{"amplitude": [0.3], "phase": [0.5 * PI]}, GOOD_JOINT]}))
    g = gait_from_file(path, 2.0)
    assert g.omega == 2.0 and g.n_joints == 2
    assert g.sin[0][0] == pytest.approx(0.0, abs=1e-15) and g.cos[0][0] == pytest.approx(0.3)
