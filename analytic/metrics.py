"""Per-period metrics (Section 5.1, Eq. 21) from any Trajectory: used by both engines."""

from __future__ import annotations

import math

import numpy as np

from analytic.robot import Robot
from analytic.trajectory import CycleMetrics, PeriodicResult, Trajectory


def slip_fractions(traj: Trajectory) -> np.ndarray:
    """Fraction of the window's duration each wheel slips (left-point rule on the flags).

    Exact for piecewise-constant flags when every switch time is sampled, as the analytic
    engine does; for fixed-step engines it is exact to one time step.
    """
    return _time_share(traj.t, traj.slipping)


def _time_share(t: np.ndarray, flags: np.ndarray) -> np.ndarray:
    """Per column, the share of [t_0, t_-1] on which ``flags`` hold (sample k's flag on [t_k, t_k+1))."""
    dt = np.diff(t)
    total = t[-1] - t[0]
    if total <= 0:
        raise ValueError("a time share needs a window of positive duration")
    return (flags[:-1] * dt[:, None]).sum(axis=0) / total


#: The common slip floor, relative to l omega: every engine resolves a wheel's lateral motion above it. MuJoCo's
#: soft contacts let a wheel held inside its friction cone creep at up to 1.3e-3 l omega (the ellipse at 4.8 rad/s;
#: measured on the shifted circle 3.6 and 10, the ellipse 4.8, the circle gait 4 and 6, a four-link wave), 2.3x
#: under this floor. ``slip_percent_common`` is every engine's motion count at it (biased low by each slip's slow
#: start and end); MuJoCo's slip % is analytic.slip_estimate's (docs/design.md, "Slip %: one meaning").
COMMON_SLIP_FLOOR = 3e-3


def moving_percent(traj: Trajectory, floor: float) -> list[float]:
    """Percent of the window's duration each wheel's lateral velocity |v_i| exceeds ``floor`` [m/s]: slip as motion,
    the one definition that means the same in every engine. The hybrid model's sticking wheels have v_i = 0
    exactly and the time stepper's are zero to round-off; MuJoCo's soft contacts creep, so its floor sits above its
    creep (COMMON_SLIP_FLOOR). A crossing of the floor between two samples is placed by linear interpolation of
    |v_i|, so a coarsely sampled trajectory (the hybrid model's 256 samples a period) is not off by a sample per
    crossing; an interval that starts at an event (a sample repeated at one time) has no length."""
    t = np.asarray(traj.t, dtype=float)
    total = t[-1] - t[0]
    if total <= 0:
        raise ValueError("a time share needs a window of positive duration")
    v = np.asarray(traj.slip_velocity, dtype=float)
    a, d = v[:-1], np.diff(v, axis=0)  # v on [t_k, t_k+1] is a + d s, s in [0, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        s1, s2 = (-floor - a) / d, (floor - a) / d
    lo, hi = np.clip(np.minimum(s1, s2), 0.0, 1.0), np.clip(np.maximum(s1, s2), 0.0, 1.0)
    # the part of the step on which |v| <= floor (the whole step or none where v is constant on it)
    still = np.where(d == 0.0, (np.abs(a) <= floor).astype(float), hi - lo)
    return [float(x) for x in 100.0 * ((1.0 - still) * np.diff(t)[:, None]).sum(axis=0) / total]


def common_slip_percent(res: PeriodicResult, length_scale: float) -> list[float]:
    """Slip % per wheel of ``res``'s measured (last) period at the common floor, COMMON_SLIP_FLOOR l omega
    (``slip_percent_common``): the motion count every engine resolves."""
    tr = res.trajectory
    last = tr.window(tr.t[-1] - tr.period, tr.t[-1])
    return moving_percent(last, COMMON_SLIP_FLOOR * length_scale * res.omega)


def force_percent(traj: Trajectory) -> list[float] | None:
    """Percent of the window's duration each wheel's friction force sits at the Coulomb bound
    (Trajectory.friction_at_bound; left-point rule), or None where the engine's slip flags are that already."""
    if traj.friction_at_bound is None:
        return None
    return [float(x) for x in 100.0 * _time_share(traj.t, traj.friction_at_bound)]


def mean_heading(traj: Trajectory) -> float:
    """theta_bar = (1/t_p) integral theta dt over the window (Eq. 21), by the trapezoid rule."""
    t, th = traj.t, traj.q[:, 2]
    return float(np.sum(0.5 * (th[1:] + th[:-1]) * np.diff(t)) / (t[-1] - t[0]))


def cycle_metrics(traj: Trajectory, t0: float, l: float) -> CycleMetrics:  # noqa: E741
    """Metrics of the period [t0, t0 + T] of ``traj`` (T = traj.period); l is the length scale (robot.length_scale)."""
    T = traj.period
    w = traj.window(t0, t0 + T)
    if len(w.t) < 3:
        raise ValueError(f"trajectory has fewer than 3 samples in [{t0}, {t0 + T}]")
    span = w.t[-1] - w.t[0]
    if abs(span - T) > 1e-9 * T + 1e-12:
        raise ValueError(f"trajectory does not cover the period [{t0}, {t0 + T}] (covers {span:.6g} s)")
    dr = w.q[-1, :2] - w.q[0, :2]
    dd = float(np.hypot(*dr))
    dth = float(w.q[-1, 2] - w.q[0, 2])
    th_bar = mean_heading(w)
    e = np.array([math.cos(th_bar), math.sin(th_bar)])
    dp = float(dr @ e)
    # gamma: the angle between Delta r and the mean heading e. atan2 of the cross and dot products, not
    # acos(dp / dd): acos turns one rounding of dp / dd near +-1 into ~1e-8 of angle (gamma near 0 or pi).
    gamma = math.atan2(abs(float(dr[0] * e[1] - dr[1] * e[0])), dp) if dd > 0 else float("nan")
    kappa = l * dth / dd if dd > 0 else float("nan")
    slip = 100.0 * slip_fractions(w)
    return CycleMetrics(
        delta_d_over_l=dd / l,
        delta_theta=dth,
        slip_percent=tuple(float(x) for x in slip),
        d_p_over_l=dp / l,
        gamma=gamma,
        kappa=kappa,
        mean_speed=dd / T,
    )


def normal_force_ratio(traj: Trajectory, robot: Robot) -> list[list[float]]:
    """[[min, max], ...] of N_i(t) / (m_i g) over the trajectory, one pair per wheel (axle).

    [1, 1] where the engine keeps the paper's N_i = m_i g (``traj.normal`` is None).
    """
    if traj.normal is None:
        return [[1.0, 1.0] for _ in range(traj.n_links)]
    r = traj.normal / (robot.masses * robot.g)[None, :]
    return [[float(lo), float(hi)] for lo, hi in zip(r.min(axis=0), r.max(axis=0))]


def friction_bound_samples(traj: Trajectory, robot: Robot) -> np.ndarray:
    """mu_i N_i(t) at every sample, (S, N): the Coulomb bound of Eq. 18 with the trajectory's normal forces."""
    if traj.normal is None:
        return np.broadcast_to(robot.friction_bounds, traj.lam.shape)
    return robot.mus[None, :] * traj.normal


def friction_usage(traj: Trajectory, robot: Robot) -> list[float]:
    """max over the trajectory of |lambda_i| / (mu_i N_i(t)) per wheel: 1 for a wheel that slips, the margin to
    the Coulomb bound for one that sticks all along. Along a no-slip motion the constraint forces scale as
    omega^2 (Appendix A), so with constant normal forces a gait that sticks at omega_0 with usage u first slips
    at omega_0 / sqrt(max u) (exactly, for the hybrid model without a load; approximately with coupled normal
    forces, whose bound mu (S_static + omega^2 c) does not scale so)."""
    usage = np.abs(traj.lam) / friction_bound_samples(traj, robot)
    return [float(u) for u in usage.max(axis=0)]


#: Largest relative breach of the friction law a hybrid-model orbit may show (round-off is ~1e-15).
COULOMB_TOL = 1e-6


def coulomb_violation(traj, robot: Robot, omega: float) -> float:
    """Largest breach of the friction law (Eq. 18-19) over a Trajectory's samples, relative:
    (|lambda_i| - mu_i N_i) / mu_i N_i for sticking wheels and -sgn_i v_i / (l omega) for slipping
    ones (sgn_i from lambda_i = -mu_i N_i sgn_i). 0 when none; > 0 flags a missed event."""
    b = friction_bound_samples(traj, robot)
    over = np.where(traj.slipping, -np.inf, (np.abs(traj.lam) - b) / b)
    wrong = np.where(traj.slipping, np.sign(traj.lam) * traj.slip_velocity / (robot.length_scale * omega), -np.inf)
    return float(max(0.0, over.max(initial=-np.inf), wrong.max(initial=-np.inf)))


def flag_coulomb(res: PeriodicResult, robot: Robot) -> PeriodicResult:
    """A PeriodicResult of the hybrid model, with converged = False (and the reason) if its measured
    period breaks the friction law: never a silent wrong orbit."""
    v = res.info.get("coulomb_violation")
    if v is None:
        v = res.info["coulomb_violation"] = coulomb_violation(res.trajectory, robot, res.omega)
    if res.converged and v > COULOMB_TOL:
        res.converged = False
        res.info["reason"] = (f"the orbit breaks the Coulomb law (Eq. 18-19) by {v:.2e} (relative): an event was "
                              "missed or the all-stick dynamics is ill-conditioned (a kinematic singularity "
                              "crossed while all wheels stick, as in the circle gait)")
    return res
