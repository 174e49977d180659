"""The compiled driver of the hybrid stick-slip model: DOP853 stepping, event location, bookkeeping.

It holds no physics of its own: the dynamics, event functions, Coulomb consistency, projection and
mode selection are analytic.physics, the same functions the reference driver (analytic.hybrid, on
scipy's solve_ivp) calls. One period costs well under a millisecond there (numba), against tens of
milliseconds through solve_ivp.

Differences from the reference driver, numerical only:
  * DOP853 (the tableau of analytic.dop853_tableau) with scipy's error norm and step control; events
    are located by re-taking the step with a shorter length (the step is a smooth function of its
    length) instead of a dense-output interpolant. Recorded samples are read off the step's 7th-order
    dense output, as the reference driver reads them off solve_ivp's: recording costs three more
    derivative evaluations a step and leaves the steps as they are, so a recorded period ends in the
    same state as an unrecorded one, bit for bit.
  * interior_checks > 0 checks the event functions at the step's stage points (free) rather than at
    evenly spaced dense-output points.
  * A singular mode system gives NaN, which ends the run with a status code, not an exception.
"""

from __future__ import annotations

import math

import numpy as np

from analytic import dop853_tableau as _dop
from analytic.jit import njit
from analytic.options import (
    OPT_ATOL,
    OPT_EVENT_TOL,
    OPT_FIRST_STEP,
    OPT_FORCE_TOL,
    OPT_INTERIOR,
    OPT_MAX_EVENTS,
    OPT_MAX_STALLS,
    OPT_MAX_STEP,
    OPT_PROGRESS,
    OPT_RTOL,
    OPT_WIDENING,
    OPT_WIDENING_MAX,
    HybridOptions,
)
from analytic.physics import (
    NO_MODE,
    consistent,
    evaluate_mode,
    event_values,
    length_scale,
    make_work,
    n_events,
    n_sticking,
    pack_chain,
    pack_gait,
    project_to_sticking,
    rhs_mode,
    select_mode,
    start_mode,
    unloaded_axle,
)

_NS = _dop.N_STAGES  # 12 stages; K has one more row for the FSAL derivative
_A = np.ascontiguousarray(_dop.A)
_B = np.ascontiguousarray(_dop.B)
_C = np.ascontiguousarray(_dop.C)
_E3 = np.ascontiguousarray(_dop.E3)
_E5 = np.ascontiguousarray(_dop.E5)
_A_EXTRA = np.ascontiguousarray(_dop.A_EXTRA)
_C_EXTRA = np.ascontiguousarray(_dop.C_EXTRA)
_D = np.ascontiguousarray(_dop.D)
_NK = _NS + 1 + len(_dop.C_EXTRA)  # rows of K with the dense output's stages
# Stage points of a step in time order, then its end (index _NS: the FSAL evaluation at t + h).
_SCAN = np.append(np.argsort(_C[1:], kind="stable") + 1, _NS)

#: Status codes of ``simulate_kernel``.
OK, STEP_TOO_SMALL, NON_FINITE, NO_CONSISTENT_MODE, CHATTERING, CAPACITY, UNLOADED = 0, 1, 2, 3, 4, 5, 6
STATUS_TEXT = {
    STEP_TOO_SMALL: "integrator failed: step size too small",
    NON_FINITE: "non-finite state or singular mode dynamics",
    NO_CONSISTENT_MODE: "no Coulomb-consistent mode",
    CHATTERING: "event chattering (Zeno-like): no progress in time",
    CAPACITY: "record buffer overflow",
}  # UNLOADED (an axle's load reaches 0: the chain tips over) is reported by hybrid.unloaded_error, naming the axle


@njit
def output_buffer_nb(N):
    """physics.output_buffer inside compiled code."""
    return np.zeros((7, max(N, 3)))


@njit(inline=True)
def _stage(geo, gp, opt, mode, ts, y, h, a_row, s, Ks, tmp, out, wk):
    """Stage s of a step: Ks[s] = f(ts, y + h sum_{j<s} a_row[j] Ks[j]) (the state in tmp)."""
    for c in range(6):
        acc = 0.0
        for j in range(s):
            acc += a_row[j] * Ks[j, c]
        tmp[c] = y[c] + h * acc
    rhs_mode(geo, gp, opt, ts, tmp, mode, Ks[s], out, wk)


@njit(refcount=False)
def _rk_step(geo, gp, opt, mode, t, y, f, h, Ks, ynew, tmp, out, wk, gst):
    """One DOP853 step of length h from (t, y) with y'(t) = f; stages in Ks, FSAL in Ks[12].

    gst[s] gets the event functions at stage s's point t + C[s] h (s = 1..11) and gst[12] at t + h:
    free samples inside the step, so that a force that touches the Coulomb bound and recedes
    within one step is not missed (a sign check at the step ends alone would miss it).
    """
    for c in range(6):
        Ks[0, c] = f[c]
    for s in range(1, _NS):
        _stage(geo, gp, opt, mode, t + _C[s] * h, y, h, _A[s], s, Ks, tmp, out, wk)
        event_values(geo, mode, out, gst[s])
    for c in range(6):
        acc = 0.0
        for j in range(_NS):
            acc += _B[j] * Ks[j, c]
        ynew[c] = y[c] + h * acc
    rhs_mode(geo, gp, opt, t + h, ynew, mode, Ks[_NS], out, wk)
    event_values(geo, mode, out, gst[_NS])


@njit(refcount=False)
def _error_norm(Ks, h, y, ynew, rtol, atol):
    """scipy's DOP853 error norm (mixed 5th/3rd-order estimate)."""
    e5, e3 = 0.0, 0.0
    for c in range(6):
        sc = atol + max(abs(y[c]), abs(ynew[c])) * rtol
        a5, a3 = 0.0, 0.0
        for j in range(_NS + 1):
            a5 += _E5[j] * Ks[j, c]
            a3 += _E3[j] * Ks[j, c]
        e5 += (a5 / sc) ** 2
        e3 += (a3 / sc) ** 2
    if e5 == 0.0 and e3 == 0.0:
        return 0.0
    return abs(h) * e5 / math.sqrt((e5 + 0.01 * e3) * 6.0)


@njit(refcount=False)
def _dense_coefficients(geo, gp, opt, mode, t, y, ynew, h, Ks, F, tmp, out, wk):
    """The dense output of the accepted step [t, t + h] (scipy's DOP853 interpolant): its three extra
    stages into Ks[13:16], and the polynomial's coefficients into F (7 rows)."""
    for e in range(len(_C_EXTRA)):
        _stage(geo, gp, opt, mode, t + _C_EXTRA[e] * h, y, h, _A_EXTRA[e], _NS + 1 + e, Ks, tmp, out, wk)
    for c in range(6):
        dy = ynew[c] - y[c]
        F[0, c] = dy
        F[1, c] = h * Ks[0, c] - dy
        F[2, c] = 2.0 * dy - h * (Ks[_NS, c] + Ks[0, c])
        for r in range(_D.shape[0]):
            acc = 0.0
            for j in range(_NK):
                acc += _D[r, j] * Ks[j, c]
            F[3 + r, c] = h * acc


@njit(refcount=False)
def _dense_at(F, y, x, yout):
    """The dense output at fraction x of its step from y (scipy's Dop853DenseOutput, the same sums)."""
    for c in range(6):
        acc = 0.0
        for i in range(F.shape[0]):
            acc += F[F.shape[0] - 1 - i, c]
            acc *= x if i % 2 == 0 else 1.0 - x
        yout[c] = acc + y[c]


@njit(refcount=False)
def _g_at(geo, gp, opt, mode, t, y, f, s, Ks, yk, tmp, out, wk, gst, i):
    """Event function i at t + s on the step re-taken with length s (the step's own interpolant)."""
    if s == 0.0:
        for c in range(6):
            yk[c] = y[c]
        evaluate_mode(geo, gp, opt, t, yk, mode, out, wk)
        event_values(geo, mode, out, gst[0])
        return gst[0, i]
    _rk_step(geo, gp, opt, mode, t, y, f, s, Ks, yk, tmp, out, wk, gst)  # its FSAL call evaluated (t + s, yk)
    return gst[_NS, i]


@njit(refcount=False)
def _root(geo, gp, opt, mode, t, y, f, lo, hi, glo, ghi, i, Ks, yk, tmp, out, wk, gst):
    """Root s in [lo, hi] of event i (glo >= 0 >= ghi), s measured from t: Illinois regula falsi
    with a bisection safeguard, to 4 eps relative (scipy's brentq tolerance for events)."""
    a, b, ga, gb = lo, hi, glo, ghi
    side = 0
    tolx = 4.0 * 2.220446049250313e-16 * max(abs(t), abs(t + hi))
    for _ in range(200):
        if b - a <= tolx:
            break
        s = b - gb * (b - a) / (gb - ga) if gb != ga else 0.5 * (a + b)
        if not (a < s < b):
            s = 0.5 * (a + b)
        gs = _g_at(geo, gp, opt, mode, t, y, f, s, Ks, yk, tmp, out, wk, gst, i)
        if gs == 0.0:
            return s
        if gs > 0.0:
            a, ga = s, gs
            if side == -1:
                gb *= 0.5
            side = -1
        else:
            b, gb = s, gs
            if side == 1:
                ga *= 0.5
            side = 1
    return b if abs(gb) < abs(ga) else a


@njit(refcount=False)
def _crossing(geo, gp, opt, mode, t, y, f, h, i, g0, Gs, Kr, yk, tmp, out, wk, Gr, interior, tol):
    """First downward zero (direction -1, the reference's terminal events) of event i in the
    accepted step [t, t + h], as an offset from t, or inf.

    The event function is scanned at the step's stage points in time order, then at its end:
    the first pair (g >= 0, then g < -tol) brackets the zero, once confirmed on the step re-taken
    to both ends (stage values are lower-order approximations). Besides scipy's end-point rule
    this catches a force that touches the Coulomb bound and recedes within one step, and a wheel
    that starts slipping from rest and whose slip velocity returns to zero within the first step.
    The slack tol (the reference's interior-check slack: force_tol mu_i N_i, or event_tol l omega)
    keeps round-off from making events: a wheel slipping from rest starts with g ~ +-1e-17 and may
    hover there while its slip acceleration is ~0. A start within the slack past zero counts as zero;
    a bracket whose left end lies there gives the event at that end.
    """
    pc = 0.0
    pg = 0.0 if -tol <= g0 < 0.0 else g0
    for s in _SCAN:
        if not interior and s != _NS:
            continue  # interior_checks = 0: the end point only (scipy's rule)
        c = 1.0 if s == _NS else _C[s]
        gs = Gs[s, i]
        if pg >= 0.0 and gs < -tol:
            hi = c * h
            ghi = gs if s == _NS else _g_at(geo, gp, opt, mode, t, y, f, hi, Kr, yk, tmp, out, wk, Gr, i)
            lo = pc * h
            glo = g0 if pc == 0.0 else _g_at(geo, gp, opt, mode, t, y, f, lo, Kr, yk, tmp, out, wk, Gr, i)
            if ghi < -tol:
                if glo >= -tol:
                    if glo < 0.0:
                        return lo
                    return _root(geo, gp, opt, mode, t, y, f, lo, hi, glo, ghi, i, Kr, yk, tmp, out, wk, Gr)
                # The re-taken step is past zero already at lo (a stage value was too coarse): the zero
                # lies between the step's start and lo.
                if g0 >= 0.0 and pc > 0.0:
                    return _root(geo, gp, opt, mode, t, y, f, 0.0, lo, g0, glo, i, Kr, yk, tmp, out, wk, Gr)
                if g0 >= -tol:
                    return 0.0
            else:
                # Not past zero at hi on the re-taken step: the stage value was too coarse. The scan goes on
                # from the re-taken value, so that a zero later in the step (the end below -tol) is still
                # bracketed; going on from the stage value (< -tol) would skip every later bracket.
                gs = 0.0 if ghi < 0.0 else ghi
        pc, pg = c, gs
    return math.inf


@njit
def _push(rec_t, rec_y, rec_m, n_rec, t, y, mode):
    """Record one sample at index n_rec; the next index, or -1 when the buffers are full."""
    if n_rec >= len(rec_t):
        return -1
    rec_t[n_rec] = t
    rec_y[n_rec] = y
    rec_m[n_rec] = mode
    return n_rec + 1


@njit
def simulate_kernel(geo, gp, opt, t0, t1, y0, mode0, grid, rec_t, rec_y, rec_m, ev_t, ev_m, ev_bad, h_init, wk):
    """hybrid.simulate on [t0, t1] from (y0, mode0); records into the given buffers if len(grid) > 0.

    grid: the sample times (as hybrid.simulate builds them, t1 last), or empty for no recording.
    ev_m[e] = (from mode, to mode) of event e. Returns
    (status, t_stop, y_end, mode_end, n_rec, n_ev, slip_time, last step size).
    """
    rtol, atol = opt[OPT_RTOL], opt[OPT_ATOL]
    T = 2.0 * math.pi / gp[0]
    N = geo.shape[0]
    NE = n_events(geo)  # N, plus N axle-load events with a LoadGeometry
    interior = opt[OPT_INTERIOR] > 0
    h_max = opt[OPT_MAX_STEP] * T
    record = len(grid) > 0
    out = output_buffer_nb(N)
    Gs = np.zeros((_NS + 1, NE))
    Gr = np.zeros((_NS + 1, NE))
    Ks = np.empty((_NK, 6))  # the step's stages, its FSAL derivative and the dense output's stages
    Kr = np.empty((_NS + 1, 6))
    F = np.empty((_dop.INTERPOLATOR_POWER, 6))
    ys = np.empty(6)
    f = np.empty(6)
    ynew = np.empty(6)
    yk = np.empty(6)
    tmp = np.empty(6)
    g_old = np.empty(NE)
    g_new = np.empty(NE)
    slip = np.zeros(N)
    mode = np.empty(N, np.int64)
    n_rec, n_ev, zero_len = 0, 0, 0
    max_events = opt[OPT_MAX_EVENTS] * max(1.0, (t1 - t0) / T)
    cap_ev = len(ev_t)
    m, bad = start_mode(geo, gp, opt, t0, y0, mode0, out, wk)
    mode[:] = m
    if not consistent(opt, bad):
        evaluate_mode(geo, gp, opt, t0, y0, mode, out, wk)
        status = UNLOADED if unloaded_axle(geo, out) >= 0 else NO_CONSISTENT_MODE
        return status, t0, y0.copy(), mode, 0, 0, slip, h_init
    ev_tol = np.empty(NE)
    v_scale = length_scale(geo) * gp[0]
    y = project_to_sticking(geo, gp, t0, y0, mode, wk, opt)
    t = t0
    h_abs = min(h_init if h_init > 0 else opt[OPT_FIRST_STEP] * T, h_max)
    gi = 0  # next grid index strictly after t
    while True:
        # ---- one smooth segment in ``mode`` until t1 or the first terminal event
        seg_t0 = t
        if record:
            k = _push(rec_t, rec_y, rec_m, n_rec, t, y, mode)
            if k < 0:
                return CAPACITY, t, y, mode, n_rec, n_ev, slip, h_abs
            n_rec = k
            while gi < len(grid) and grid[gi] <= t:
                gi += 1
        rhs_mode(geo, gp, opt, t, y, mode, f, out, wk)
        if not math.isfinite(f[3] + f[4] + f[5]):
            return NON_FINITE, t, y, mode, n_rec, n_ev, slip, h_abs
        event_values(geo, mode, out, g_old)
        for i in range(N):  # the reference's interior-check slack (hybrid._first_hidden_event)
            ev_tol[i] = opt[OPT_FORCE_TOL] * geo[i, 3 * N + 1] if mode[i] == 0 else opt[OPT_EVENT_TOL] * v_scale
        for i in range(N, NE):  # axle loads, in units of m_i g
            ev_tol[i] = opt[OPT_FORCE_TOL]
        hit = False
        te, ye = t, y
        while True:
            min_step = 10.0 * abs(np.nextafter(t, math.inf) - t)
            target = t1
            accepted, rejected = False, False
            while not accepted:
                if h_abs < min_step:
                    return STEP_TOO_SMALL, t, y, mode, n_rec, n_ev, slip, h_abs
                h = h_abs
                clipped = False
                if t + h >= target:
                    h = target - t
                    clipped = True
                _rk_step(geo, gp, opt, mode, t, y, f, h, Ks, ynew, tmp, out, wk, Gs)
                err = _error_norm(Ks, h, y, ynew, rtol, atol)
                if not math.isfinite(err):
                    err = 1e10
                if err < 1.0:
                    fac = 10.0 if err == 0.0 else min(10.0, 0.9 * err ** (-1.0 / 8.0))
                    if rejected:
                        fac = min(1.0, fac)
                    # A step clipped short (to t1) keeps the unclipped proposal.
                    h_abs = min(max(h_abs, h * fac) if clipped else h * fac, h_max)
                    accepted = True
                else:
                    h_abs = h * max(0.2, 0.9 * err ** (-1.0 / 8.0))
                    rejected = True
            for i in range(NE):
                g_new[i] = Gs[_NS, i]  # the FSAL evaluation at (t + h, ynew)
            s_hit = math.inf
            for i in range(NE):
                s_hit = min(s_hit, _crossing(geo, gp, opt, mode, t, y, f, h, i, g_old[i], Gs, Kr, yk, tmp, out, wk,
                                             Gr, interior, ev_tol[i]))
            t_new = target if clipped else t + h  # land exactly on t1
            if record:  # the grid points inside the step, up to the event if one comes first
                upto = t + s_hit if s_hit < math.inf else t_new
                if gi < len(grid) and grid[gi] < upto:
                    _dense_coefficients(geo, gp, opt, mode, t, y, ynew, h, Ks, F, tmp, out, wk)
                    while gi < len(grid) and grid[gi] < upto:
                        _dense_at(F, y, (grid[gi] - t) / h, ys)
                        k = _push(rec_t, rec_y, rec_m, n_rec, grid[gi], ys, mode)
                        if k < 0:
                            return CAPACITY, t, y, mode, n_rec, n_ev, slip, h_abs
                        n_rec = k
                        gi += 1
            if s_hit < math.inf:
                if s_hit == 0.0:
                    for c in range(6):
                        yk[c] = y[c]
                else:
                    _rk_step(geo, gp, opt, mode, t, y, f, s_hit, Kr, yk, tmp, out, wk, Gr)
                te = t + s_hit
                ye = yk.copy()
                hit = True
                break
            for c in range(6):
                y[c] = ynew[c]
                f[c] = Ks[_NS, c]
            for i in range(NE):
                g_old[i] = g_new[i]
            t = t_new
            if not (math.isfinite(y[0] + y[1] + y[2]) and math.isfinite(y[3] + y[4] + y[5])):
                return NON_FINITE, t, y, mode, n_rec, n_ev, slip, h_abs
            if t >= t1:
                te = t1
                ye = y.copy()
                break
        for i in range(N):
            if mode[i] != 0:
                slip[i] += te - seg_t0
        if n_sticking(mode) == 3:  # a forced stick set: its velocity is the manifold's, not the integrated one
            ye = project_to_sticking(geo, gp, te, ye, mode, wk, opt)
        if record:  # the end of the run, or the pre-event side of a switch
            k = _push(rec_t, rec_y, rec_m, n_rec, te, ye, mode)
            if k < 0:
                return CAPACITY, te, ye, mode, n_rec, n_ev, slip, h_abs
            n_rec = k
        if not hit:
            return OK, te, ye, mode, n_rec, n_ev, slip, h_abs
        if NE > N:  # an axle-load event: the chain tips over here, outside the model
            evaluate_mode(geo, gp, opt, te, ye, mode, out, wk)
            if unloaded_axle(geo, out) >= 0:
                return UNLOADED, te, ye, mode, n_rec, n_ev, slip, h_abs
        zero_len = zero_len + 1 if te - seg_t0 < opt[OPT_PROGRESS] * T else 0
        if zero_len > opt[OPT_MAX_STALLS] or n_ev > max_events:
            return CHATTERING, te, ye, mode, n_rec, n_ev, slip, h_abs
        widen = opt[OPT_WIDENING] ** min(zero_len, opt[OPT_WIDENING_MAX])
        new_mode, bad = select_mode(geo, gp, opt, te, ye, mode, out, wk, widen)
        if not consistent(opt, bad):
            return NO_CONSISTENT_MODE, te, ye, mode, n_rec, n_ev, slip, h_abs
        if n_ev < cap_ev:
            ev_t[n_ev] = te
            ev_m[n_ev, 0] = mode
            ev_m[n_ev, 1] = new_mode
            ev_bad[n_ev] = bad
        n_ev += 1
        y = project_to_sticking(geo, gp, te, ye, new_mode, wk, opt)
        t = te
        mode[:] = new_mode
        h_abs = min(opt[OPT_FIRST_STEP] * T, h_max)  # every segment starts afresh, as in the reference driver
        if t >= t1:  # the event fell on the end: nothing left to integrate (as the reference driver)
            if record:
                k = _push(rec_t, rec_y, rec_m, n_rec, t1, y, mode)
                if k < 0:
                    return CAPACITY, t, y, mode, n_rec, n_ev, slip, h_abs
                n_rec = k
            return OK, t1, y, mode, n_rec, n_ev, slip, h_abs


def simulate_fast(robot, gait, t0: float, t1: float, y0: np.ndarray, mode0: tuple[int, ...] | None = None,
                  options: HybridOptions | None = None, record: bool = True):
    """``hybrid.simulate`` through the compiled driver: same arguments, same HybridRun result."""
    from analytic.hybrid import HybridRun, HybridSimulationError, check_start, sample_grid, trajectory_from_samples

    opts = options or HybridOptions()
    y0 = check_start(y0, t0, t1)
    geo, gp, opt = pack_chain(robot), pack_gait(gait), opts.as_array()
    N = geo.shape[0]
    T = gait.period
    periods = max(1.0, (t1 - t0) / T)
    grid = sample_grid(t0, t1, T, opts.samples_per_period) if record else np.empty(0)
    cap_ev = int(opts.max_events_per_period * periods) + 2
    cap_rec = len(grid) + 2 * cap_ev + 4 if record else 1
    rec_t, rec_y, rec_m = np.empty(cap_rec), np.empty((cap_rec, 6)), np.empty((cap_rec, N), np.int64)
    ev_t, ev_m, ev_bad = np.empty(cap_ev), np.empty((cap_ev, 2, N), np.int64), np.empty(cap_ev)
    m0 = np.zeros(N, np.int64)
    if mode0 is None:
        m0[0] = NO_MODE
    else:
        m0[:] = mode0
    work = make_work(geo)
    status, t_stop, y_end, mode_end, n_rec, n_ev, slip, _ = simulate_kernel(
        geo, gp, opt, float(t0), float(t1), y0, m0, grid, rec_t, rec_y, rec_m, ev_t, ev_m, ev_bad, 0.0, work)
    mode_end = tuple(int(c) for c in mode_end)
    if status == UNLOADED:
        from analytic.hybrid import unloaded_error

        raise unloaded_error(robot, gait, t_stop, np.asarray(y_end), mode_end, options=opts)
    if status != OK:
        raise HybridSimulationError(STATUS_TEXT.get(status, f"kernel status {status}"), t_stop, y_end, mode_end)
    events = [{"t": float(ev_t[e]), "from": tuple(int(c) for c in ev_m[e, 0]),
               "to": tuple(int(c) for c in ev_m[e, 1]), "violation": float(ev_bad[e])} for e in range(n_ev)]
    traj = None
    if record:
        traj = trajectory_from_samples(robot, gait, rec_t[:n_rec].copy(), rec_y[:n_rec].copy(),
                                       rec_m[:n_rec].copy(), events, kernel="numba", options=opts)
    return HybridRun(trajectory=traj, y_end=np.asarray(y_end), mode_end=mode_end, events=events,
                     slip_time=np.asarray(slip))


def warm() -> None:
    """Load (or, on a cold cache, compile: ~30 s once) every compiled function now, e.g. in a sweep's
    parent process before it forks its workers, so that each worker does not load it again."""
    from analytic.gaits import preset_gait
    from analytic.hybrid import initial_state
    from analytic.robot import RobotParams

    robot, gait = RobotParams(), preset_gait("shifted-circle", 8.0)
    simulate_fast(robot, gait, 0.0, gait.period, initial_state(robot, gait), None, None, record=True)
