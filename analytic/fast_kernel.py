"""A compiled (numba) copy of the hybrid stick-slip integrator: the fixed-point solver's hot path.

Same physics and the same event and mode-selection rules as ``hybrid.simulate`` +
``body_dynamics.BodyDynamics`` (Eq. 14 + Eq. 18-20 with the shape prescribed by Eq. 9), written in
scalars so that numba compiles it: one period costs well under a millisecond instead of ~40 ms.
The pure-numpy integrator stays the checked reference; tests/test_poincare.py compares the two.

Differences from the reference that are only numerical:
  * DOP853 (scipy's own tableau) with scipy's error norm and step control, but events are located
    by re-taking the step with a shorter length (the step is a smooth function of its length)
    instead of the dense-output interpolant, and recorded samples are hit by clipping steps.
  * A singular mode system gives NaN, which ends the run with a status code, not an exception.

Parameters travel as one float array ``prm`` (see ``params``) and options as ``opt``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.integrate._ivp import dop853_coefficients as _dop

from analytic.gaits import Gait
from analytic.robot import RobotParams

_NS = _dop.N_STAGES  # 12 stages; K has one more row for the FSAL derivative
_A = np.ascontiguousarray(_dop.A[:_NS, :_NS])
_B = np.ascontiguousarray(_dop.B)
_C = np.ascontiguousarray(_dop.C[:_NS])
_E3 = np.ascontiguousarray(_dop.E3)
_E5 = np.ascontiguousarray(_dop.E5)
# Stage points of a step in time order, then its end (index _NS: the FSAL evaluation at t + h).
_SCAN = np.append(np.argsort(_C[1:], kind="stable") + 1, _NS)

#: Status codes of ``simulate_kernel``.
OK, STEP_TOO_SMALL, NON_FINITE, NO_CONSISTENT_MODE, CHATTERING, CAPACITY = 0, 1, 2, 3, 4, 5
STATUS_TEXT = {
    STEP_TOO_SMALL: "integrator failed: step size too small",
    NON_FINITE: "non-finite state or singular mode dynamics",
    NO_CONSISTENT_MODE: "no Coulomb-consistent mode",
    CHATTERING: "event chattering (Zeno-like): no progress in time",
    CAPACITY: "record buffer overflow",
}
NO_MODE = 99  # mode0[0] == NO_MODE: choose a consistent initial mode


def params(robot: RobotParams, gait: Gait) -> np.ndarray:
    """prm = (h, l, m0, m1, m2, I0+I1+I2, mu0 N0, mu1 N1, mu2 N2, alpha1, alpha2, beta1, beta2, omega)."""
    b = robot.friction_bounds
    return np.array([robot.h, robot.l, robot.m0, robot.m1, robot.m2, float(robot.inertias.sum()),
                     b[0], b[1], b[2], gait.alpha1, gait.alpha2, gait.beta1, gait.beta2, gait.omega])


def options_array(opts) -> np.ndarray:
    """opt = (rtol, atol, rest_tol, force_tol, lookahead, max_events_per_period) of a HybridOptions."""
    return np.array([opts.rtol, opts.atol, opts.rest_tol, opts.force_tol, opts.lookahead,
                     float(opts.max_events_per_period)])


@njit(cache=True)
def _shape(prm, t):
    """(phi1, phi2, phi1dot, phi2dot, phi1ddot, phi2ddot) of Eq. 9."""
    w = prm[13]
    s, c = math.sin(w * t), math.cos(w * t)
    b1, b2 = prm[11], prm[12]
    return prm[9] + b1 * s, prm[10] + b2 * c, b1 * w * c, -b2 * w * s, -b1 * w * w * s, -b2 * w * w * c


@njit(cache=True)
def _gauss(K, n):
    """Solve K[:n, :n] z = K[:n, n] in place (partial pivoting); z in K[:n, n]. False if singular."""
    for c in range(n):
        p = c
        best = abs(K[c, c])
        for r in range(c + 1, n):
            if abs(K[r, c]) > best:
                best, p = abs(K[r, c]), r
        if best == 0.0 or not math.isfinite(best):
            return False
        if p != c:
            for j in range(c, n + 1):
                K[c, j], K[p, j] = K[p, j], K[c, j]
        inv = 1.0 / K[c, c]
        for r in range(c + 1, n):
            f = K[r, c] * inv
            if f != 0.0:
                for j in range(c, n + 1):
                    K[r, j] -= f * K[c, j]
    for c in range(n - 1, -1, -1):
        s = K[c, n]
        for j in range(c + 1, n):
            s -= K[c, j] * K[j, n]
        K[c, n] = s / K[c, c]
    return True


@njit(cache=True)
def evaluate(prm, t, y, mode, out, wk):
    """Body dynamics of ``mode`` at (t, y): out rows = qddot_b, Lambda, v, vdot (BodyDynamics.evaluate).

    wk is a (9, 7) workspace (rows 0-5: the KKT system, rows 6-8: W_b). False if singular.
    """
    h, l = prm[0], prm[1]
    m0, m1, m2 = prm[2], prm[3], prm[4]
    p1, p2, p1d, p2d, p1dd, p2dd = _shape(prm, t)
    th, xd, yd, thd = y[2], y[3], y[4], y[5]
    s0, c0 = math.sin(th), math.cos(th)
    a1, a2 = th - p1, th + p2
    s1, c1, s2, c2 = math.sin(a1), math.cos(a1), math.sin(a2), math.cos(a2)
    sp1, sp2, cp1, cp2 = math.sin(p1), math.sin(p2), math.cos(p1), math.cos(p2)
    psi1d, psi2d = thd - p1d, thd + p2d
    j1tx, j1ty = -h * s0 - l * s1, h * c0 + l * c1
    j1px, j1py = l * s1, -l * c1
    j2tx, j2ty = h * s0 + l * s2, -h * c0 - l * c2
    j2px, j2py = l * s2, -l * c2
    thd2 = thd * thd
    acc1x, acc1y = -h * thd2 * c0 - l * psi1d * psi1d * c1, -h * thd2 * s0 - l * psi1d * psi1d * s1
    acc2x, acc2y = h * thd2 * c0 + l * psi2d * psi2d * c2, h * thd2 * s0 + l * psi2d * psi2d * s2
    mt = m0 + m1 + m2
    mxt = m1 * j1tx + m2 * j2tx
    myt = m1 * j1ty + m2 * j2ty
    mtt = prm[5] + m1 * (j1tx * j1tx + j1ty * j1ty) + m2 * (j2tx * j2tx + j2ty * j2ty)
    inertia1 = m1 * l * l / 3.0
    inertia2 = m2 * l * l / 3.0
    # f = -M_bs qddot_s - B_b
    fx = -(m1 * j1px * p1dd + m2 * j2px * p2dd) - (m1 * acc1x + m2 * acc2x)
    fy = -(m1 * j1py * p1dd + m2 * j2py * p2dd) - (m1 * acc1y + m2 * acc2y)
    ft = (-((m1 * (j1tx * j1px + j1ty * j1py) - inertia1) * p1dd
            + (m2 * (j2tx * j2px + j2ty * j2py) + inertia2) * p2dd)
          - (m1 * (j1tx * acc1x + j1ty * acc1y) + m2 * (j2tx * acc2x + j2ty * acc2y)))
    wb = wk[6:9]
    wb[0, 0], wb[0, 1], wb[0, 2] = -s0, c0, 0.0
    wb[1, 0], wb[1, 1], wb[1, 2] = -s1, c1, h * cp1 + l
    wb[2, 0], wb[2, 1], wb[2, 2] = -s2, c2, -h * cp2 - l
    wsqdd0, wsqdd1, wsqdd2 = 0.0, -l * p1dd, -l * p2dd
    wdq0 = -thd * (c0 * xd + s0 * yd)
    wdq1 = -psi1d * (c1 * xd + s1 * yd - h * thd * sp1) - h * thd2 * sp1
    wdq2 = -psi2d * (c2 * xd + s2 * yd - h * thd * sp2) - h * thd2 * sp2
    out[2, 0] = wb[0, 0] * xd + wb[0, 1] * yd
    out[2, 1] = wb[1, 0] * xd + wb[1, 1] * yd + wb[1, 2] * thd - l * p1d
    out[2, 2] = wb[2, 0] * xd + wb[2, 1] * yd + wb[2, 2] * thd - l * p2d
    rx, ry, rt = fx, fy, ft
    for i in range(3):
        if mode[i] != 0:
            lam = -prm[6 + i] * mode[i]
            out[1, i] = lam
            rx += wb[i, 0] * lam
            ry += wb[i, 1] * lam
            rt += wb[i, 2] * lam
    K = wk[0:6]
    k = 0
    for i in range(3):
        if mode[i] == 0:
            k += 1
    n = 3 + k
    for r in range(n):
        for c in range(n + 1):
            K[r, c] = 0.0
    K[0, 0], K[0, 1], K[0, 2] = mt, 0.0, mxt
    K[1, 0], K[1, 1], K[1, 2] = 0.0, mt, myt
    K[2, 0], K[2, 1], K[2, 2] = mxt, myt, mtt
    K[0, n], K[1, n], K[2, n] = rx, ry, rt
    j = 3
    for i in range(3):
        if mode[i] == 0:
            for c in range(3):
                K[c, j] = -wb[i, c]
                K[j, c] = wb[i, c]
            wsqdd = wsqdd0 if i == 0 else (wsqdd1 if i == 1 else wsqdd2)
            wdq = wdq0 if i == 0 else (wdq1 if i == 1 else wdq2)
            K[j, n] = -wsqdd - wdq
            j += 1
    if not _gauss(K, n):
        return False
    out[0, 0], out[0, 1], out[0, 2] = K[0, n], K[1, n], K[2, n]
    j = 3
    for i in range(3):
        if mode[i] == 0:
            out[1, i] = K[j, n]
            j += 1
    qx, qy, qt = out[0, 0], out[0, 1], out[0, 2]
    out[3, 0] = wb[0, 0] * qx + wb[0, 1] * qy + wsqdd0 + wdq0
    out[3, 1] = wb[1, 0] * qx + wb[1, 1] * qy + wb[1, 2] * qt + wsqdd1 + wdq1
    out[3, 2] = wb[2, 0] * qx + wb[2, 1] * qy + wb[2, 2] * qt + wsqdd2 + wdq2
    return math.isfinite(qx) and math.isfinite(qy) and math.isfinite(qt)


@njit(cache=True)
def _rhs(prm, t, y, mode, f, out, wk):
    """ydot = (qdot_b, qddot_b) in ``mode``; NaN where the mode system is singular."""
    ok = evaluate(prm, t, y, mode, out, wk)
    f[0], f[1], f[2] = y[3], y[4], y[5]
    if ok:
        f[3], f[4], f[5] = out[0, 0], out[0, 1], out[0, 2]
    else:
        f[3] = f[4] = f[5] = math.nan


@njit(cache=True)
def _events(prm, mode, out, g):
    """Event functions (hybrid._Mode): mu_i N_i - |lambda_i| (sticking), sgn_i v_i (slipping)."""
    for i in range(3):
        g[i] = prm[6 + i] - abs(out[1, i]) if mode[i] == 0 else mode[i] * out[2, i]


@njit(cache=True)
def _rk_step(prm, mode, t, y, f, h, Ks, ynew, tmp, out, wk, gst):
    """One DOP853 step of length h from (t, y) with y'(t) = f; stages in Ks, FSAL in Ks[12].

    gst[s] gets the event functions at stage s's point t + C[s] h (s = 1..11) and gst[12] at t + h:
    free samples inside the step, so that a force that touches the Coulomb bound and recedes
    within one step is not missed (a sign check at the step ends alone would miss it).
    """
    for c in range(6):
        Ks[0, c] = f[c]
    for s in range(1, _NS):
        for c in range(6):
            acc = 0.0
            for j in range(s):
                acc += _A[s, j] * Ks[j, c]
            tmp[c] = y[c] + h * acc
        _rhs(prm, t + _C[s] * h, tmp, mode, Ks[s], out, wk)
        _events(prm, mode, out, gst[s])
    for c in range(6):
        acc = 0.0
        for j in range(_NS):
            acc += _B[j] * Ks[j, c]
        ynew[c] = y[c] + h * acc
    _rhs(prm, t + h, ynew, mode, Ks[_NS], out, wk)
    _events(prm, mode, out, gst[_NS])


@njit(cache=True)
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


@njit(cache=True)
def _g_at(prm, mode, t, y, f, s, Ks, yk, tmp, out, wk, gst, i):
    """Event function i at t + s on the step re-taken with length s (the step's own interpolant)."""
    if s == 0.0:
        for c in range(6):
            yk[c] = y[c]
        evaluate(prm, t, yk, mode, out, wk)
    else:
        _rk_step(prm, mode, t, y, f, s, Ks, yk, tmp, out, wk, gst)  # its FSAL call evaluated (t + s, yk)
    return prm[6 + i] - abs(out[1, i]) if mode[i] == 0 else mode[i] * out[2, i]


@njit(cache=True)
def _root(prm, mode, t, y, f, lo, hi, glo, ghi, i, Ks, yk, tmp, out, wk, gst):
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
        gs = _g_at(prm, mode, t, y, f, s, Ks, yk, tmp, out, wk, gst, i)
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


@njit(cache=True)
def _crossing(prm, mode, t, y, f, h, i, g0, Gs, Kr, yk, tmp, out, wk, Gr):
    """First downward zero (direction -1, the reference's terminal events) of event i in the
    accepted step [t, t + h], as an offset from t, or inf.

    The event function is scanned at the step's stage points in time order, then at its end:
    the first pair (g >= 0, then g <= 0) brackets the zero, once confirmed on the step re-taken
    to both ends (stage values are lower-order approximations). Besides scipy's end-point rule
    this catches a force that touches the Coulomb bound and recedes within one step, and a wheel
    that starts slipping from rest (g(t) ~ 0, possibly -1e-11 from drift) and whose slip
    velocity returns to zero within the first step.
    """
    pc, pg = 0.0, g0
    for s in _SCAN:
        c = 1.0 if s == _NS else _C[s]
        gs = Gs[s, i]
        if pg >= 0.0 and gs <= 0.0 and not (pg == 0.0 and gs == 0.0):
            hi = c * h
            ghi = gs if s == _NS else _g_at(prm, mode, t, y, f, hi, Kr, yk, tmp, out, wk, Gr, i)
            lo = pc * h
            glo = g0 if pc == 0.0 else _g_at(prm, mode, t, y, f, lo, Kr, yk, tmp, out, wk, Gr, i)
            if glo >= 0.0 and ghi <= 0.0:
                return _root(prm, mode, t, y, f, lo, hi, glo, ghi, i, Kr, yk, tmp, out, wk, Gr)
        pc, pg = c, gs
    return math.inf


@njit(cache=True)
def _violation(prm, opt, t, y, mode, rest, out, wk):
    """hybrid._violation: 0 when ``mode`` is Coulomb-consistent at (t, y) (relative units)."""
    if not evaluate(prm, t, y, mode, out, wk):
        return math.inf
    w, l = prm[13], prm[1]
    scale_a = l * w * w
    bad = 0.0
    for i in range(3):
        b = prm[6 + i]
        if mode[i] == 0:
            bad = max(bad, (abs(out[1, i]) - b * (1.0 + opt[3])) / b)
        elif rest[i]:
            bad = max(bad, -mode[i] * out[3, i] / scale_a)
        else:
            bad = max(bad, -mode[i] * out[2, i] / (l * w))
    return bad


@njit(cache=True)
def constraint_rows(prm, t, y, wb, wsqd, Mbb):
    """(W_b, W_s qdot_s, M_bb) at (t, y) (BodyDynamics.constraint_rows), written into the arrays."""
    h, l = prm[0], prm[1]
    m1, m2 = prm[3], prm[4]
    p1, p2, p1d, p2d, _, _ = _shape(prm, t)
    th = y[2]
    s0, c0 = math.sin(th), math.cos(th)
    s1, c1, s2, c2 = math.sin(th - p1), math.cos(th - p1), math.sin(th + p2), math.cos(th + p2)
    wb[0, 0], wb[0, 1], wb[0, 2] = -s0, c0, 0.0
    wb[1, 0], wb[1, 1], wb[1, 2] = -s1, c1, h * math.cos(p1) + l
    wb[2, 0], wb[2, 1], wb[2, 2] = -s2, c2, -h * math.cos(p2) - l
    wsqd[0], wsqd[1], wsqd[2] = 0.0, -l * p1d, -l * p2d
    j1tx, j1ty = -h * s0 - l * s1, h * c0 + l * c1
    j2tx, j2ty = h * s0 + l * s2, -h * c0 - l * c2
    mt = prm[2] + m1 + m2
    mxt, myt = m1 * j1tx + m2 * j2tx, m1 * j1ty + m2 * j2ty
    mtt = prm[5] + m1 * (j1tx ** 2 + j1ty ** 2) + m2 * (j2tx ** 2 + j2ty ** 2)
    Mbb[0, 0], Mbb[0, 1], Mbb[0, 2] = mt, 0.0, mxt
    Mbb[1, 0], Mbb[1, 1], Mbb[1, 2] = 0.0, mt, myt
    Mbb[2, 0], Mbb[2, 1], Mbb[2, 2] = mxt, myt, mtt


@njit(cache=True)
def project_to_sticking(prm, t, y, mode):
    """hybrid.project_to_sticking: y with qdot_b moved M_bb-orthogonally onto v_i = 0 of sticking wheels."""
    out = y.copy()
    k = 0
    for i in range(3):
        if mode[i] == 0:
            k += 1
    if k == 0:
        return out
    wb = np.empty((3, 3))
    wsqd = np.empty(3)
    Mbb = np.empty((3, 3))
    constraint_rows(prm, t, y, wb, wsqd, Mbb)
    Ws = np.empty((k, 3))
    resid = np.empty(k)
    j = 0
    for i in range(3):
        if mode[i] == 0:
            Ws[j] = wb[i]
            resid[j] = wb[i, 0] * y[3] + wb[i, 1] * y[4] + wb[i, 2] * y[5] + wsqd[i]
            j += 1
    MinvWt = np.linalg.solve(Mbb, np.ascontiguousarray(Ws.T))
    S = Ws @ MinvWt
    lsq = np.linalg.lstsq(S, resid, rcond=2.220446049250313e-16 * k)[0]  # numpy's rcond=None
    corr = MinvWt @ lsq
    out[3] -= corr[0]
    out[4] -= corr[1]
    out[5] -= corr[2]
    return out


@njit(cache=True)
def _rk4(prm, mode, t, y, dt, out, wk):
    """Two classical RK4 steps over dt (the look-ahead of hybrid.select_mode)."""
    h = dt / 2
    k1, k2, k3, k4 = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    yy = y.copy()
    for _ in range(2):
        _rhs(prm, t, yy, mode, k1, out, wk)
        _rhs(prm, t + h / 2, yy + h / 2 * k1, mode, k2, out, wk)
        _rhs(prm, t + h / 2, yy + h / 2 * k2, mode, k3, out, wk)
        _rhs(prm, t + h, yy + h * k3, mode, k4, out, wk)
        yy = yy + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
    return yy


@njit(cache=True)
def select_mode(prm, opt, t, y, prev, out, wk, scale=1.0):
    """hybrid.select_mode: the least-violating Coulomb-consistent mode at (t, y) and its violation.

    prev[0] == NO_MODE means no previous mode. Candidates are enumerated in the same order as
    itertools.product((0, 1, -1), repeat=k) so that ties resolve exactly as in the reference.
    """
    has_prev = prev[0] != NO_MODE
    m0 = np.zeros(3, np.int64)
    if has_prev:
        m0[:] = prev
    evaluate(prm, t, y, m0, out, wk)
    l, w = prm[1], prm[13]
    rest = np.zeros(3, np.bool_)
    forced = np.zeros(3, np.int64)
    idx = np.empty(3, np.int64)
    k = 0
    for i in range(3):
        vi = out[2, i]
        if abs(vi) < opt[2] * l * w:
            rest[i] = True
            idx[k] = i
            k += 1
        else:
            forced[i] = 1 if vi >= 0 else -1
    delta = opt[4] * scale * 2.0 * math.pi / w  # scale widens it for grazing contacts (hybrid.select_mode)
    vals = (0, 1, -1)
    best_bad, best_nstick, best_diff = math.inf, 0, True
    best = forced.copy()
    found = False
    cand = np.empty(3, np.int64)
    for code in range(3 ** k):
        cand[:] = forced
        rem = code
        for j in range(k - 1, -1, -1):  # last rest wheel varies fastest (itertools.product order)
            cand[idx[j]] = vals[rem % 3]
            rem //= 3
        y0 = project_to_sticking(prm, t, y, cand)
        bad = _violation(prm, opt, t, y0, cand, rest, out, wk)
        if bad < 1e-3:
            y1 = _rk4(prm, cand, t, y0, delta, out, wk)
            bad = max(bad, _violation(prm, opt, t + delta, y1, cand, rest, out, wk))
        bad = max(bad, 0.0)
        nstick = 0
        diff = not has_prev
        for i in range(3):
            if cand[i] == 0:
                nstick += 1
            if has_prev and cand[i] != prev[i]:
                diff = True
        better = (not found or bad < best_bad or (bad == best_bad and (nstick > best_nstick or (
            nstick == best_nstick and (not diff) and best_diff))))
        if better:
            found = True
            best_bad, best_nstick, best_diff = bad, nstick, diff
            best[:] = cand
    return best, best_bad


@njit(cache=True)
def simulate_kernel(prm, opt, t0, t1, y0, mode0, grid, rec_t, rec_y, rec_m, ev_t, ev_m, ev_bad, h_init):
    """hybrid.simulate on [t0, t1] from (y0, mode0); records into the given buffers if len(grid) > 0.

    grid: the sample times (as hybrid.simulate builds them, t1 last), or empty for no recording.
    ev_m[e] = (from mode, to mode) of event e. Returns
    (status, t_stop, y_end, mode_end, n_rec, n_ev, slip_time, last step size).
    """
    rtol, atol = opt[0], opt[1]
    T = 2.0 * math.pi / prm[13]
    record = len(grid) > 0
    out = np.empty((4, 3))
    wk = np.empty((9, 7))
    Gs = np.zeros((_NS + 1, 3))
    Gr = np.zeros((_NS + 1, 3))
    Ks = np.empty((_NS + 1, 6))
    Kr = np.empty((_NS + 1, 6))
    f = np.empty(6)
    ynew = np.empty(6)
    yk = np.empty(6)
    tmp = np.empty(6)
    g_old = np.empty(3)
    g_new = np.empty(3)
    slip = np.zeros(3)
    mode = np.empty(3, np.int64)
    n_rec, n_ev, zero_len = 0, 0, 0
    max_events = opt[5] * max(1.0, (t1 - t0) / T)
    cap_rec, cap_ev = len(rec_t), len(ev_t)
    if mode0[0] == NO_MODE:
        m, bad = select_mode(prm, opt, t0, y0, mode0, out, wk)
        mode[:] = m
        if bad > 1e-6:
            return NO_CONSISTENT_MODE, t0, y0.copy(), mode, 0, 0, slip, h_init
    else:
        mode[:] = mode0
    y = project_to_sticking(prm, t0, y0, mode)
    t = t0
    h_abs = h_init if h_init > 0 else 1e-3 * T
    gi = 0  # next grid index strictly after t
    while True:
        # ---- one smooth segment in ``mode`` until t1 or the first terminal event
        seg_t0 = t
        if record:
            if n_rec >= cap_rec:
                return CAPACITY, t, y, mode, n_rec, n_ev, slip, h_abs
            rec_t[n_rec] = t
            rec_y[n_rec] = y
            rec_m[n_rec] = mode
            n_rec += 1
            while gi < len(grid) and grid[gi] <= t:
                gi += 1
        _rhs(prm, t, y, mode, f, out, wk)
        if not math.isfinite(f[3] + f[4] + f[5]):
            return NON_FINITE, t, y, mode, n_rec, n_ev, slip, h_abs
        _events(prm, mode, out, g_old)
        hit = False
        te, ye = t, y
        while True:
            min_step = 10.0 * abs(np.nextafter(t, math.inf) - t)
            target = t1
            clipped_to_grid = False
            if record and gi < len(grid) - 1 and grid[gi] < t1:
                target = grid[gi]
                clipped_to_grid = True
            accepted, rejected = False, False
            while not accepted:
                if h_abs < min_step:
                    return STEP_TOO_SMALL, t, y, mode, n_rec, n_ev, slip, h_abs
                h = h_abs
                clipped = False
                if t + h >= target:
                    h = target - t
                    clipped = True
                _rk_step(prm, mode, t, y, f, h, Ks, ynew, tmp, out, wk, Gs)
                err = _error_norm(Ks, h, y, ynew, rtol, atol)
                if not math.isfinite(err):
                    err = 1e10
                if err < 1.0:
                    fac = 10.0 if err == 0.0 else min(10.0, 0.9 * err ** (-1.0 / 8.0))
                    if rejected:
                        fac = min(1.0, fac)
                    # A step clipped short (to the grid or t1) keeps the unclipped proposal.
                    h_abs = max(h_abs, h * fac) if clipped else h * fac
                    accepted = True
                else:
                    h_abs = h * max(0.2, 0.9 * err ** (-1.0 / 8.0))
                    rejected = True
            for i in range(3):
                g_new[i] = Gs[_NS, i]  # the FSAL evaluation at (t + h, ynew)
            s_hit = math.inf
            for i in range(3):
                s_hit = min(s_hit, _crossing(prm, mode, t, y, f, h, i, g_old[i], Gs, Kr, yk, tmp, out, wk, Gr))
            if s_hit < math.inf:
                if s_hit == 0.0:
                    for c in range(6):
                        yk[c] = y[c]
                else:
                    _rk_step(prm, mode, t, y, f, s_hit, Kr, yk, tmp, out, wk, Gr)
                te = t + s_hit
                ye = yk.copy()
                hit = True
                break
            t_new = target if clipped else t + h  # land exactly on grid points and t1
            for c in range(6):
                y[c] = ynew[c]
                f[c] = Ks[_NS, c]
            for i in range(3):
                g_old[i] = g_new[i]
            t = t_new
            if not math.isfinite(y[3] + y[4] + y[5]):
                return NON_FINITE, t, y, mode, n_rec, n_ev, slip, h_abs
            if record and clipped_to_grid and clipped and t < t1:
                if n_rec >= cap_rec:
                    return CAPACITY, t, y, mode, n_rec, n_ev, slip, h_abs
                rec_t[n_rec] = t
                rec_y[n_rec] = y
                rec_m[n_rec] = mode
                n_rec += 1
                gi += 1
            if t >= t1:
                te = t1
                ye = y.copy()
                break
        for i in range(3):
            if mode[i] != 0:
                slip[i] += te - seg_t0
        if not hit:
            if record:
                if n_rec >= cap_rec:
                    return CAPACITY, te, ye, mode, n_rec, n_ev, slip, h_abs
                rec_t[n_rec] = te
                rec_y[n_rec] = ye
                rec_m[n_rec] = mode
                n_rec += 1
            return OK, te, ye, mode, n_rec, n_ev, slip, h_abs
        if record:
            if n_rec >= cap_rec:
                return CAPACITY, te, ye, mode, n_rec, n_ev, slip, h_abs
            rec_t[n_rec] = te
            rec_y[n_rec] = ye
            rec_m[n_rec] = mode
            n_rec += 1
        zero_len = zero_len + 1 if te - seg_t0 < 1e-12 * T else 0
        if zero_len > 50 or n_ev > max_events:
            return CHATTERING, te, ye, mode, n_rec, n_ev, slip, h_abs
        new_mode, bad = select_mode(prm, opt, te, ye, mode, out, wk, 100.0 ** min(zero_len, 3))
        if bad > 1e-6:
            return NO_CONSISTENT_MODE, te, ye, mode, n_rec, n_ev, slip, h_abs
        if n_ev < cap_ev:
            ev_t[n_ev] = te
            ev_m[n_ev, 0] = mode
            ev_m[n_ev, 1] = new_mode
            ev_bad[n_ev] = bad
        n_ev += 1
        y = project_to_sticking(prm, te, ye, new_mode)
        t = te
        mode[:] = new_mode


@njit(cache=True)
def sample_outputs(prm, t, y, modes, lam, v, tau):
    """Lambda, v and the joint torques tau at recorded samples (rows 3-4 of the 8 x 8 system, Eq. 14):
    tau = M_bs^T qddot_b + M_ss qddot_s + B_s - W_s^T Lambda."""
    h, l = prm[0], prm[1]
    m = (prm[2], prm[3], prm[4])
    inert = (prm[5] - prm[3] * l * l / 3.0 - prm[4] * l * l / 3.0, prm[3] * l * l / 3.0, prm[4] * l * l / 3.0)
    out = np.empty((4, 3))
    wk = np.empty((9, 7))
    J = np.zeros((3, 2, 5))
    Jd = np.zeros((3, 2, 5))
    ang = np.array([[0.0, 0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -1.0, 0.0], [0.0, 0.0, 1.0, 0.0, 1.0]])
    qd = np.empty(5)
    qdd = np.empty(5)
    for n in range(len(t)):
        if not evaluate(prm, t[n], y[n], modes[n], out, wk):
            lam[n, :] = math.nan
            v[n, :] = math.nan
            tau[n, :] = math.nan
            continue
        p1, p2, p1d, p2d, p1dd, p2dd = _shape(prm, t[n])
        th = y[n, 2]
        qd[0], qd[1], qd[2], qd[3], qd[4] = y[n, 3], y[n, 4], y[n, 5], p1d, p2d
        qdd[0], qdd[1], qdd[2], qdd[3], qdd[4] = out[0, 0], out[0, 1], out[0, 2], p1dd, p2dd
        psi = (th, th - p1, th + p2)
        psid = (qd[2], qd[2] - p1d, qd[2] + p2d)
        c = (math.cos(psi[0]), math.cos(psi[1]), math.cos(psi[2]))
        s = (math.sin(psi[0]), math.sin(psi[1]), math.sin(psi[2]))
        # Link-centre Jacobians (Eq. 1), as dynamics.link_jacobians.
        for i in range(3):
            J[i, 0, 0], J[i, 1, 1] = 1.0, 1.0
        J[1, 0, 2], J[1, 1, 2] = -h * s[0] - l * s[1], h * c[0] + l * c[1]
        J[1, 0, 3], J[1, 1, 3] = l * s[1], -l * c[1]
        J[2, 0, 2], J[2, 1, 2] = h * s[0] + l * s[2], -h * c[0] - l * c[2]
        J[2, 0, 4], J[2, 1, 4] = l * s[2], -l * c[2]
        Jd[1, 0, 2], Jd[1, 1, 2] = -h * c[0] * psid[0] - l * c[1] * psid[1], -h * s[0] * psid[0] - l * s[1] * psid[1]
        Jd[1, 0, 3], Jd[1, 1, 3] = l * c[1] * psid[1], l * s[1] * psid[1]
        Jd[2, 0, 2], Jd[2, 1, 2] = h * c[0] * psid[0] + l * c[2] * psid[2], h * s[0] * psid[0] + l * s[2] * psid[2]
        Jd[2, 0, 4], Jd[2, 1, 4] = l * c[2] * psid[2], l * s[2] * psid[2]
        # Shape rows of M qddot + B = (0, tau) + W^T Lambda.
        for r in range(2):
            k = 3 + r
            acc = 0.0
            for i in range(3):
                a0 = 0.0
                a1 = 0.0
                for col in range(5):
                    a0 += (J[i, 0, col] * qdd[col] + Jd[i, 0, col] * qd[col])
                    a1 += (J[i, 1, col] * qdd[col] + Jd[i, 1, col] * qd[col])
                om = 0.0
                for col in range(5):
                    om += ang[i, col] * qdd[col]
                acc += m[i] * (J[i, 0, k] * a0 + J[i, 1, k] * a1) + inert[i] * ang[i, k] * om
            # W_s^T Lambda: W[1, 3] = -l, W[2, 4] = -l (Eq. 4).
            tau[n, r] = acc - (-l) * out[1, 1 + r]
        for i in range(3):
            lam[n, i] = out[1, i]
            v[n, i] = out[2, i]


def simulate_fast(robot: RobotParams, gait: Gait, t0: float, t1: float, y0: np.ndarray,
                  mode0: tuple[int, int, int] | None = None, options=None, record: bool = True):
    """``hybrid.simulate`` through the compiled kernel: same arguments, same HybridRun result.

    The recorded Trajectory carries lam, v and tau computed by the kernel (Eq. 14, 20).
    """
    from analytic.hybrid import HybridOptions, HybridRun, HybridSimulationError, check_start
    from analytic.trajectory import Trajectory

    opts = options or HybridOptions()
    y0 = check_start(y0, t0, t1)
    prm, opt = params(robot, gait), options_array(opts)
    T = gait.period
    periods = max(1.0, (t1 - t0) / T)
    if record:
        n = opts.samples_per_period
        grid = t0 + np.arange(0, int(math.floor((t1 - t0) / T * n + 1e-9)) + 1) * (T / n)
        grid = np.append(grid[grid < t1 - 1e-12 * T], t1)
    else:
        grid = np.empty(0)
    cap_ev = int(opts.max_events_per_period * periods) + 2
    cap_rec = len(grid) + 2 * cap_ev + 4 if record else 1
    rec_t, rec_y, rec_m = np.empty(cap_rec), np.empty((cap_rec, 6)), np.empty((cap_rec, 3), np.int64)
    ev_t, ev_m, ev_bad = np.empty(cap_ev), np.empty((cap_ev, 2, 3), np.int64), np.empty(cap_ev)
    m0 = np.array(mode0 if mode0 is not None else (NO_MODE, 0, 0), dtype=np.int64)
    status, t_stop, y_end, mode_end, n_rec, n_ev, slip, _ = simulate_kernel(
        prm, opt, float(t0), float(t1), y0, m0, grid, rec_t, rec_y, rec_m, ev_t, ev_m, ev_bad, 0.0)
    mode_end = tuple(int(c) for c in mode_end)
    if status != OK:
        raise HybridSimulationError(STATUS_TEXT.get(status, f"kernel status {status}"), t_stop, y_end, mode_end)
    events = [{"t": float(ev_t[e]), "from": tuple(int(c) for c in ev_m[e, 0]),
               "to": tuple(int(c) for c in ev_m[e, 1]), "violation": float(ev_bad[e])} for e in range(n_ev)]
    traj = None
    if record:
        t, y, modes = rec_t[:n_rec].copy(), rec_y[:n_rec].copy(), rec_m[:n_rec].copy()
        lam, v, tau = np.empty((n_rec, 3)), np.empty((n_rec, 3)), np.empty((n_rec, 2))
        sample_outputs(prm, t, y, modes, lam, v, tau)
        qs, qds, _ = gait.shape(t)
        traj = Trajectory(t=t, q=np.column_stack([y[:, :3], qs.T]), qd=np.column_stack([y[:, 3:], qds.T]),
                          lam=lam, slip_velocity=v, slipping=modes != 0, period=T, tau=tau, engine="analytic",
                          info={"events": [dict(e, **{"from": list(e["from"]), "to": list(e["to"])})
                                           for e in events], "kernel": "numba"})
    return HybridRun(trajectory=traj, y_end=np.asarray(y_end), mode_end=mode_end, events=events,
                     slip_time=np.asarray(slip))


def warm() -> None:
    """Load (or, on a cold cache, compile: ~20 s once) every compiled function now, e.g. in a sweep's
    parent process before it forks its workers, so that each worker does not load it again (~0.4 s)."""
    robot, gait = RobotParams(), Gait(-0.2 * math.pi, 0.2 * math.pi, 0.1 * math.pi, 0.1 * math.pi, 8.0)
    from analytic.hybrid import initial_state

    simulate_fast(robot, gait, 0.0, gait.period, initial_state(robot, gait), None, None, record=True)
