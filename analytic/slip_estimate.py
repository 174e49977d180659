"""Slip share of a soft-contact engine (MuJoCo, Drake, ...), unbiased where the engine resolves the slip.

The paper's slip (Eq. 18-20) is a mode: wheel i slips while its friction force sits at the Coulomb bound,
|lambda_i| = mu_i N_i, and its lateral velocity v_i = w_i . qdot is nonzero; it sticks (v_i = 0) while
|lambda_i| < mu_i N_i. A soft contact keeps the force law but not v_i = 0: a sticking wheel creeps at a speed
proportional to its friction force (MuJoCo's regularised friction rows: v ~ c |lambda_i| / (mu_i N_i)). Two
signals an engine records then carry the slip:

- **the force at the cone** (|F_t,i| >= (1 - eps) mu_i N_i, Trajectory.friction_at_bound): the force reaches
  the bound when the rigid law's wheel starts to slip and leaves it when the slip has decayed into the creep
  band, so an at-cone interval's edges are the rigid interval's to the contact's time constant (MuJoCo, default
  model: 4e-4 of the period). An onset rises from the creep speed, not from zero (the ellipse at 4.8 rad/s:
  |v_2| is 9.8e-4 l omega when its force reaches the cone), so the velocity alone, extrapolated to zero, would
  start every interval early.
- **the motion** |v_i|: a wheel whose speed clears what any sticking wheel of the run reaches is sliding. At the
  cone but no faster than creep, the engine cannot tell slip from stick (the friction may be held at the bound
  by the contact's compliance, as on the circle gait below its onset, or the rigid slip may be slower than the
  creep, as on the four-link wave (0.3, 1.2, 3): rigid slip speeds <= 2e-4 l omega, creep 9e-4 l omega).

The estimate (:func:`estimate_slip`), per wheel, on one period of samples:
1. at-cone intervals: maximal runs of samples at the cone, on the period taken as a circle (a slip across the
   period's boundary is one interval);
2. a reversal is not an edge: two intervals separated by a gap across which v_i changes sign, no longer than
   the friction's settling (``reversal_steps``: a few time constants of the contact's friction rows), are one
   (Eq. 20: a slipping wheel whose |lambda| cannot stay inside the cone at v = 0 reverses without sticking; the
   soft force follows sgn v through zero and leaves the cone only while |v| crosses the creep band, 5 steps on
   the shifted circle at 3.6 rad/s);
3. an interval is *confirmed* slip where |v_i| peaks above the creep floor inside it;
4. the creep floor follows the contacts: FLOOR_FACTOR times the creep of a sticking wheel at the cone, the
   largest |v_j| / (|lambda_j| / mu_j N_j) over every wheel's samples inside the cone (usage >= CREEP_USAGE)
   farther than ``guard`` from any of its at-cone samples (the transient after a stop is not creep);
5. a wheel with a confirmed interval is seen to slide at the cone: its slip % is its at-cone time (reversals
   bridged), each interval's edges the force's, so a slip too slow to clear the creep in one interval (the
   short slips of wheel 1 on the ellipse at 4.8 rad/s with eta = 1.3: rigid speed <= 1.7e-3 l omega, creep
   1.8e-3) still counts from its edges; a wheel with none is *unresolved* where its at-cone share exceeds
   MATERIAL_PERCENT (slip % None, with the reason: the share at the cone, its peak |v| against the floor),
   else it sticks (0, within MATERIAL_PERCENT points of any reading).
Assumptions: the engine's friction force reaches its cone exactly when it cannot hold the wheel (Coulomb, Eq.
18-19); creep is proportional to the friction force (so the largest sticking creep is read off at any usage);
the samples are uniform enough that an edge is located to a step; the window is one period of a periodic orbit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Bumped when the estimate changes: the soft engines' cache identities carry it (engines.engine_identity: every
#: MuJoCo sweep, map, ladder and arbiter cache), so cached slip % is recomputed and rigid engines' caches are kept.
SLIP_VERSION = 2
#: The floor is this many times the creep of a sticking wheel at the cone: a slip confirmed by motion moves at
#: least twice as fast as any wheel the contacts hold (circle gait at 5 rad/s, below its onset: at the cone, wheel 1
#: peaks at 1.8x the creep; the slowest resolved slip of the paper's gaits, shifted circle 10, peaks at 15x).
FLOOR_FACTOR = 2.0
#: Creep is read off sticking samples whose friction usage |lambda| / (mu N) is at least this (a ratio of small
#: numbers is noise).
CREEP_USAGE = 0.5
#: Share of the period [%] at the cone without motion above the floor beyond which a wheel's slip is unresolved.
MATERIAL_PERCENT = 1.0


@dataclass(frozen=True)
class SlipInterval:
    """One at-cone interval of a wheel: [start, end) [s] (end may exceed the window's end where it wraps), its
    peak |v| [m/s], whether that clears the floor (confirmed slip) and how many reversals were bridged in it."""

    start: float
    end: float
    peak: float
    confirmed: bool
    reversals: int = 0

    @property
    def duration(self) -> float:
        return self.end - self.start


@dataclass(frozen=True)
class SlipEstimate:
    """The slip estimate of one period (:func:`estimate_slip`).

    percent: per wheel, the slip share of the period [%] (step 5), None where unresolved.
    unresolved: per wheel, None where resolved, else why (the numbers: share at the cone, peak |v|, floor).
    at_cone_percent: per wheel, the share of the period at the cone (the force count).
    intervals: per wheel, its at-cone intervals (reversals bridged).
    creep, floor: the creep of a sticking wheel at the cone and the floor [m/s] (None: no sticking sample).
    """

    percent: list[float | None]
    unresolved: list[str | None]
    at_cone_percent: list[float]
    intervals: list[list[SlipInterval]]
    creep: float | None
    floor: float | None


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs [i, j) of True in ``flags`` taken as a circle: a run across the end continues at the start
    (j > len(flags) then). All True: one run [0, len)."""
    n = len(flags)
    if not flags.any():
        return []
    if flags.all():
        return [(0, n)]
    first_false = int(np.argmin(flags))  # rotate so the sequence starts with a False: no run wraps
    f = np.roll(flags, -first_false).astype(np.int8)
    d = np.diff(np.r_[0, f, 0])
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    # back to the window: a run that began at sample 0 (and does not wrap) starts at 0, not one period late
    runs = [(int(s) + first_false, int(e) + first_false) for s, e in zip(starts, ends)]
    return sorted((s - n, e - n) if s >= n else (s, e) for s, e in runs)


def creep_speed(v: np.ndarray, usage: np.ndarray, at_cone: np.ndarray, guard: int) -> float | None:
    """The creep of a sticking wheel at the cone [v's unit]: max over wheels and samples inside the cone, farther
    than ``guard`` samples from that wheel's at-cone samples (circularly), with usage >= CREEP_USAGE, of |v| / usage.
    None where no sample qualifies (every wheel at the cone, or no friction in use)."""
    best = None
    for i in range(v.shape[1]):
        near = np.zeros(len(v), bool)
        for s, e in _runs(at_cone[:, i]):
            idx = np.arange(s - guard, e + guard) % len(v)
            near[idx] = True
        ok = ~near & ~at_cone[:, i] & (usage[:, i] >= CREEP_USAGE)
        if ok.any():
            c = float(np.max(np.abs(v[ok, i]) / usage[ok, i]))
            best = c if best is None else max(best, c)
    return best


def _bridge_reversals(runs: list[tuple[int, int]], v: np.ndarray, n: int, reversal_steps: int) -> list[list[int]]:
    """Group consecutive runs (circular, n steps) whose gaps are reversals (module doc, step 2): [[s, e, bridged]]."""
    out = [[s, e, 0] for s, e in runs[:1]]
    for s, e in runs[1:]:
        if _is_reversal(v, out[-1][1], s, reversal_steps):
            out[-1][1], out[-1][2] = e, out[-1][2] + 1
        else:
            out.append([s, e, 0])
    if len(out) > 1 and _is_reversal(v, out[-1][1], out[0][0] + n, reversal_steps):  # across the period's end
        first = out.pop(0)
        out[-1][1], out[-1][2] = first[1] + n, out[-1][2] + first[2] + 1
    elif len(out) == 1 and out[0][1] - out[0][0] < n and _is_reversal(v, out[0][1], out[0][0] + n, reversal_steps):
        out[0][1], out[0][2] = out[0][0] + n, out[0][2] + 1  # one group whose only gap, at the period's end, is one
    return out


def _is_reversal(v: np.ndarray, end: int, nxt: int, reversal_steps: int) -> bool:
    """Whether the gap [end, nxt) (circular steps) between two at-cone runs is a pass of v through zero: at most
    ``reversal_steps`` long, and v's sign at its largest |v| over the ``reversal_steps`` steps before the gap differs
    from that over the steps after it (the force follows sgn v through zero; a stick between slips lasts longer
    than the contact's settling)."""
    if nxt - end > reversal_steps:
        return False
    n = len(v)
    before = v[np.arange(end - reversal_steps, end) % n]
    after = v[np.arange(nxt, nxt + reversal_steps) % n]
    return bool(before[np.argmax(np.abs(before))] * after[np.argmax(np.abs(after))] < 0.0)


def estimate_slip(t: np.ndarray, v: np.ndarray, at_cone: np.ndarray, usage: np.ndarray, *, guard: int,
                  reversal_steps: int, speed_unit: float = 1.0, default_creep: float | None = None) -> SlipEstimate:
    """The slip estimate of one period (module doc).

    t: (S,) sample times over one period (t[-1] = t[0] + T); sample k's flags hold on [t_k, t_k+1).
    v: (S, N) lateral velocities v_i [m/s]; at_cone: (S, N) friction at the Coulomb cone; usage: (S, N)
    |lambda_i| / (mu_i N_i). guard: samples after (and before) an at-cone run not read as creep (the contacts'
    settling, a few time constants). reversal_steps: the longest gap bridged as a reversal (a few of the friction
    rows' time constants). speed_unit: the unit the reasons quote speeds in (l omega) [m/s].
    default_creep: the creep [m/s] where none is measured (no wheel inside the cone long enough); None: then
    no interval is confirmed by motion, and every at-cone wheel is unresolved."""
    t = np.asarray(t, float)
    v, at_cone, usage = np.asarray(v, float), np.asarray(at_cone, bool), np.asarray(usage, float)
    if t.ndim != 1 or len(t) < 3 or v.shape != at_cone.shape or v.shape != usage.shape or v.shape[0] != len(t):
        raise ValueError(f"need t (S,) with S >= 3 and v, at_cone, usage (S, N); got {t.shape}, {v.shape}, "
                         f"{at_cone.shape}, {usage.shape}")
    T = float(t[-1] - t[0])
    if T <= 0:
        raise ValueError("a time share needs a window of positive duration")
    n = len(t) - 1  # steps [t_k, t_k+1), k < n; the last sample closes the window
    vs, cs, us = v[:n], at_cone[:n], usage[:n]
    dt = np.diff(t)
    creep = creep_speed(vs, us, cs, guard)
    if creep is None:
        creep = default_creep
    floor = None if creep is None else FLOOR_FACTOR * creep
    out_pct, out_why, out_cone, out_iv = [], [], [], []
    for i in range(v.shape[1]):
        a = np.abs(vs[:, i])
        groups = _bridge_reversals(_runs(cs[:, i]), vs[:, i], n, reversal_steps)
        ivs = []
        for s, e, rev in groups:
            idx = np.arange(s, e) % n
            peak = float(a[idx].max())
            start = float(t[s % n]) + (s // n) * T
            ivs.append(SlipInterval(start, start + float(dt[idx].sum()), peak, floor is not None and peak > floor,
                                    rev))
        cone_pct = 100.0 * float(dt[cs[:, i]].sum()) / T
        pct, why = 100.0 * sum(iv.duration for iv in ivs) / T, None
        if not any(iv.confirmed for iv in ivs):
            if cone_pct > MATERIAL_PERCENT:
                fl = "unmeasured (no wheel sticks long enough)" if floor is None else f"{floor / speed_unit:.2g}"
                peak = max(iv.peak for iv in ivs)
                why = (f"friction at the cone {cone_pct:.1f} % of the period, but |v| peaks at {peak / speed_unit:.2g} "
                       f"l omega, under the creep floor {fl} l omega: slip and stick look alike")
                pct = None
            else:
                pct = 0.0
        out_pct.append(pct)
        out_why.append(why)
        out_cone.append(cone_pct)
        out_iv.append(ivs)
    return SlipEstimate(out_pct, out_why, out_cone, out_iv, creep, floor)


def exact_intervals(t: np.ndarray, slipping: np.ndarray) -> list[list[tuple[float, float]]]:
    """The hybrid model's slip intervals per wheel from its mode flags (sample k's flag on [t_k, t_k+1), switch
    times sampled), on the period taken as a circle: [(start, end)], end past t[-1] where one wraps."""
    t = np.asarray(t, float)
    n, T = len(t) - 1, float(t[-1] - t[0])
    out = []
    for i in range(slipping.shape[1]):
        f = np.asarray(slipping[:n, i], bool) & (np.diff(t) > 0)
        # runs of the flags, joining across zero-length steps (events sampled twice)
        f = f | ((np.diff(t) == 0) & np.r_[False, f[:-1]])
        ivs = []
        for s, e in _runs(f):
            start = float(t[s % n]) + (s // n) * T
            ivs.append((start, float(t[e % n]) + (e // n) * T))
        out.append(ivs)
    return out


#: Creep is read this many normal-contact time constants away from an at-cone run; a gap up to this many friction
#: time constants is a reversal's (module doc, steps 2 and 4).
GUARD_TIMECONSTS = 5.0


def trajectory_slip(traj, mus: np.ndarray, length_scale: float, omega: float) -> tuple[SlipEstimate, dict]:
    """:func:`estimate_slip` on one period of a soft engine's Trajectory (friction_at_bound, normal and the contacts'
    time constants in info: contact_timeconst, friction_timeconst [s]), and the result keys it gives:
    slip_unresolved (per wheel, None or why), slip_floor and slip_creep (l omega; None where unmeasured)."""
    if traj.friction_at_bound is None or traj.normal is None:
        raise ValueError("the slip estimate needs the engine's friction-at-the-cone flags and normal forces")
    t = np.asarray(traj.t, float)
    dt = float(np.median(np.diff(t)))
    normal_tc = float(traj.info.get("contact_timeconst", 0.0)) or dt
    friction_tc = float(traj.info.get("friction_timeconst", 0.0)) or normal_tc
    usage = np.abs(traj.lam) / (np.asarray(mus, float)[None, :] * np.maximum(traj.normal, 1e-300))
    unit = length_scale * omega
    est = estimate_slip(t, traj.slip_velocity, traj.friction_at_bound, usage,
                        guard=max(1, int(np.ceil(GUARD_TIMECONSTS * normal_tc / dt))),
                        reversal_steps=max(1, int(np.ceil(GUARD_TIMECONSTS * friction_tc / dt))), speed_unit=unit)
    keys = {"slip_unresolved": list(est.unresolved),
            "slip_floor": None if est.floor is None else est.floor / unit,
            "slip_creep": None if est.creep is None else est.creep / unit}
    return est, keys
