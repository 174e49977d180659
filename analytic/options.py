"""HybridOptions: every numerical setting of the hybrid integrator, in one place for both drivers
(CoulombTolerances: the part it shares with the torque-input integrator).

The reference driver (analytic.hybrid, scipy's solve_ivp) reads the dataclass; the compiled driver
(analytic.fast_kernel) and the shared physics (analytic.physics) read ``as_array()``, indexed by the
``OPT_*`` constants below. An option means the same thing in both (tests/test_drivers.py).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from analytic.validation import require_positive

# Indices into HybridOptions.as_array() (numba reads module-level ints as constants).
OPT_RTOL, OPT_ATOL, OPT_REST_TOL, OPT_FORCE_TOL, OPT_LOOKAHEAD, OPT_MAX_EVENTS = 0, 1, 2, 3, 4, 5
OPT_MAX_STEP, OPT_FIRST_STEP, OPT_INTERIOR, OPT_LOOKAHEAD_GATE, OPT_CONSISTENCY = 6, 7, 8, 9, 10
OPT_PROGRESS, OPT_MAX_STALLS, OPT_WIDENING, OPT_WIDENING_MAX, OPT_EVENT_TOL = 11, 12, 13, 14, 15
OPT_SINGULAR_TOL, OPT_CROSSING_TOL, OPT_JUMP_TOL = 16, 17, 18
_ORDER = ("rtol", "atol", "rest_tol", "force_tol", "lookahead", "max_events_per_period", "max_step", "first_step",
          "interior_checks", "lookahead_gate", "consistency_tol", "progress_tol", "max_stalls", "grazing_widening",
          "grazing_widening_max", "event_tol", "singular_tol", "crossing_tol", "jump_tol")


@dataclass(frozen=True)
class CoulombTolerances:
    """The settings that mean the same in both stick-slip integrators: the prescribed-shape one
    (:class:`HybridOptions`, both its drivers) and the torque-input one (Appendix C,
    ``analytic.torque_hybrid.TorqueHybridOptions``).

    rtol, atol: DOP853 tolerances of the smooth segments (atol on metres and m/s; the robot is ~0.1 m,
        ~1 m/s).
    force_tol: relative slack on the Coulomb bound mu_i N_i when checking a sticking wheel (Eq. 18).
    consistency_tol: the largest violation (relative) of Eq. 18-20 a chosen mode may have; above it no
        stick/slip assignment is consistent and the run fails (HybridOptions: "no Coulomb-consistent
        mode"; torque input: RuntimeError) rather than carry on in the least-bad one.
    """

    rtol: float = 1e-10
    atol: float = 1e-12
    force_tol: float = 1e-9
    consistency_tol: float = 1e-6


@dataclass(frozen=True)
class HybridOptions(CoulombTolerances):
    """Numerical settings of the hybrid integrator (both drivers): those of :class:`CoulombTolerances`,
    and these.

    samples_per_period: uniform samples recorded per period (events are recorded on top).
    rest_tol: |v_i| below rest_tol * l * omega counts as "at rest" when choosing a mode.
    lookahead: look-ahead after an event, as a fraction of the period T.
    max_events_per_period: guard against Zeno chattering.
    max_step, first_step: step limits as fractions of T. A small first step keeps a slip that starts
        and stalls again within one step from being stepped over; max_step bounds how short an
        excursion past a Coulomb bound can hide between event checks.
    interior_checks: 0 checks event functions at step ends only; n > 0 also inside every step - the
        reference driver at n evenly spaced points of its dense output, the compiled driver at its
        DOP853 stage points (free: they are evaluated anyway). Either sees every excursion past a bound
        longer than its largest gap between checked points: h / (n + 1) for the reference, 0.27 h for the
        stage points (at the default max_step, 0.0042 T).
    lookahead_gate: a candidate mode whose violation at the event is below this gets the look-ahead.
    progress_tol, max_stalls: a segment shorter than progress_tol * T makes no progress; after
        max_stalls such segments in a row the run fails as chattering.
    grazing_widening, grazing_widening_max: after k stalled segments the look-ahead is widened by
        grazing_widening ** min(k, grazing_widening_max) (a grazing contact is invisible to a short one).
    event_tol: slack of a slipping wheel's event sgn_i v_i, relative to l omega, in the interior checks.
    singular_tol: a forced stick set (three sticking wheels: the body velocity is pinned, Eq. 6) whose
        rows have |det W_S,b| / l below this is near a singular crossing; there its velocity, forces
        and accelerations are taken as their limit at the crossing, interpolated from points
        outside this band (physics.evaluate_mode; docs/design.md, "The circle gait").
    crossing_tol: the crossing admits that limit when the shape's part of the constraints lies in
        the range of the rank-deficient rows there (Eq. 8 for N = 3) to this relative residual;
        otherwise (the ellipse) the no-slip velocity is unbounded and nothing is interpolated.
    jump_tol: a forced stick set may start only where the state's body velocity already is its
        manifold velocity, to this (normalised: xdot, ydot by l omega, thetadot by omega). With
        constant normal forces Coulomb friction has no impulses, so no velocity can jump; at a
        singular crossing the wheels are all at rest whatever the velocity along the null direction
        of W_b, and all-stick is then open only on the manifold (docs/design.md, "The circle gait").
    """

    # Stepping and recording (and the DOP853 tolerances, from CoulombTolerances).
    samples_per_period: int = 256
    max_step: float = 1.0 / 64
    first_step: float = 1e-4
    # Mode selection at events (and force_tol, consistency_tol, from CoulombTolerances).
    rest_tol: float = 1e-7
    lookahead: float = 1e-8
    lookahead_gate: float = 1e-3
    # Event detection inside steps.
    interior_checks: int = 3
    event_tol: float = 1e-12
    # Guards against chattering and grazing contacts.
    max_events_per_period: int = 2000
    progress_tol: float = 1e-12
    max_stalls: int = 50
    grazing_widening: float = 100.0
    grazing_widening_max: int = 3
    # Forced stick sets and singular crossings (the circle gait).
    singular_tol: float = 3e-3
    crossing_tol: float = 1e-6
    jump_tol: float = 1e-6

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(f.default, int):
                least = 1 if f.name == "samples_per_period" else 0
                if isinstance(v, bool) or not isinstance(v, int) or v < least:
                    raise ValueError(f"{f.name} must be an integer >= {least}, got {v!r}")
            else:
                require_positive(f.name, v)
        if self.max_step > 1.0 or self.first_step > self.max_step:
            raise ValueError(f"need first_step <= max_step <= 1 (fractions of T), got {self.first_step}, "
                             f"{self.max_step}")

    def as_array(self) -> np.ndarray:
        """The options as one float array, indexed by the OPT_* constants (the compiled driver's form)."""
        return np.array([float(getattr(self, name)) for name in _ORDER])
