"""The time-stepping engine's compiled kernel: Moreau-Jean steps over the physics written once.

Coulomb's law as a velocity-level complementarity problem at each step, no events, no modes (Moreau 1988;
Jean 1999; Acary & Brogliato 2008, ch. 10). One step of length h from (t_k, q_k, v_k), v the body
velocity qdot_b (the shape q_s(t) is prescribed):

    q_m = q_k + h/2 v_k                                   (the midpoint; shape at t_m = t_k + h/2)
    M_bb (v+ - v_k) + M_bs (qdot_s(t_k+1) - qdot_s(t_k)) = -h B_b + W_b^T Lambda   (Eq. 14, impulse form)
    u+ = W_b v+ + W_s qdot_s(t_k+1)                       (post-step lateral velocities, Eq. 3)
    Lambda = argmin 1/2 Lambda^T G Lambda + u_free^T Lambda,  |Lambda_i| <= h mu_i N_i
    q_k+1 = q_m + h/2 v+

with M, B (at the velocity (v_k, qdot_s(t_m))) and W frozen at q_m: analytic.physics's ``terms``, the same
functions both hybrid drivers run. G = W_b M_bb^-1 W_b^T, u_free = W_b v_free + W_s qdot_s(t_k+1) the
lateral velocities without friction. The box QP is the dual of the maximum-dissipation problem
min_v 1/2 |v - v_free|_M^2 + sum_i h mu_i N_i |u_i(v)|, whose minimiser v+ is unique (M_bb is positive
definite): the KKT conditions of the QP are Coulomb's law at velocity level, u+_i = 0 where
|Lambda_i| < h mu_i N_i, and Lambda_i = -h mu_i N_i sgn(u+_i) where u+_i != 0.

The QP (``box_qp``) is solved exactly by a primal active-set method (Nocedal & Wright, Numerical
Optimization, Alg. 16.3, for a convex, possibly singular G), warm-started from the previous step's active
set: it ends when the KKT conditions hold, never after a fixed number of iterations (a cap far above
any count seen only turns a cycling solver into a reported failure). G is singular where the sticking
rows are (a kinematic singularity; always for N > 3, whose G has rank <= 3): v+ is unique still, the
impulse split of the sticking wheels need not be. The split returned is the one the active set reaches
from the previous step's (on a singular face, the minimum-norm step from the previous impulses), so
it changes continuously along a run; every split of the optimal set gives the same v+ and u+.

With a LoadGeometry the bounds follow the accelerations, mu_i S_i(qddot_b) (physics.load_split, affine
in qddot_b): qddot_b = (v+ - v_k) / h is taken from the QP's own solution by a fixed-point iteration on
the bounds, which ends when qddot_b repeats to round-off (and fails loudly where it does not converge).

Near a singular configuration of the sticking wheels (|det W_S,b| / l below ``singular_band``: three
sticking wheels whose rows nearly lose rank) a grid step is split into ``refine`` equal steps, which is
where the scheme's error concentrates on the circle gait (docs/design.md, "The time-stepping engine").

Packed options (``TimestepOptions.as_array``): TO_* indices below.
"""

from __future__ import annotations

import math

import numpy as np

from analytic import physics
from analytic.jit import njit

# Packed options.
TO_REFINE, TO_BAND, TO_CREEP, TO_MAXIT, TO_WEND = 0, 1, 2, 3, 4
N_TO = 5

# Step outcomes.
STEP_OK, STEP_QP_FAILED, STEP_LOAD_FAILED, STEP_SINGULAR_M, STEP_UNLOADED, STEP_NONFINITE = 0, 1, 2, 3, 4, 5
STEP_RECORD_FULL = 6


# ---- The box QP ----


@njit
def _free_solve(G, g, st, n, p, A, idx, z, rank_tol):
    """The step p on the free indices (st == 0) that minimises 1/2 p^T G_FF p + g_F^T p.

    Returns 0 when p is the face's minimiser (a Newton step: G_FF p = -g_F, minimum-norm where G_FF is
    singular and g_F lies in its range), 1 when g_F has a part in G_FF's null space (p is then that part,
    negated: a direction of zero curvature and descent, along which the objective falls without bound
    until a bound blocks), -1 when no index is free."""
    k = 0
    for i in range(n):
        p[i] = 0.0
        if st[i] == 0:
            idx[k] = i
            k += 1
    if k == 0:
        return -1
    # Cholesky of G_FF with a pivot floor: the common case (independent sticking rows) and fast.
    for a in range(k):
        for b in range(k):
            A[a, b] = G[idx[a], idx[b]]
    ok = True
    for j in range(k):
        d = A[j, j]
        for m in range(j):
            d -= A[j, m] * A[j, m]
        if d <= rank_tol:
            ok = False
            break
        d = math.sqrt(d)
        A[j, j] = d
        for r in range(j + 1, k):
            s = A[r, j]
            for m in range(j):
                s -= A[r, m] * A[j, m]
            A[r, j] = s / d
    if ok:
        for j in range(k):
            s = -g[idx[j]]
            for m in range(j):
                s -= A[j, m] * z[m]
            z[j] = s / A[j, j]
        for j in range(k - 1, -1, -1):
            s = z[j]
            for m in range(j + 1, k):
                s -= A[m, j] * z[m]
            z[j] = s / A[j, j]
        for j in range(k):
            p[idx[j]] = z[j]
        return 0
    # Singular face: the eigen-decomposition splits g_F into the range and the null space of G_FF.
    S = np.empty((k, k))
    for a in range(k):
        for b in range(k):
            S[a, b] = G[idx[a], idx[b]]
    ev, Q = np.linalg.eigh(S)
    gn = 0.0
    gabs = 0.0
    null = np.zeros(k)
    for c in range(k):
        if ev[c] <= rank_tol:
            coef = 0.0
            for a in range(k):
                coef += Q[a, c] * g[idx[a]]
            for a in range(k):
                null[a] -= coef * Q[a, c]
    for a in range(k):
        gn += null[a] * null[a]
        gabs += g[idx[a]] * g[idx[a]]
    if gn > 1e-24 * (gabs + 1e-300) and gn > 0.0:
        for a in range(k):
            p[idx[a]] = null[a]
        return 1
    for c in range(k):
        if ev[c] > rank_tol:
            coef = 0.0
            for a in range(k):
                coef += Q[a, c] * g[idx[a]]
            for a in range(k):
                p[idx[a]] -= coef / ev[c] * Q[a, c]
    return 0


@njit
def box_qp(G, u, b, n, L, st, max_iter, A, idx, g, p, z):
    """Lambda = argmin 1/2 L^T G L + u^T L over |L_i| <= b_i (G symmetric positive semidefinite, n x n).

    Primal active set (module docstring). L and st (-1 at -b_i, +1 at +b_i, 0 free) come in as the warm
    start and go out as the solution; g out is G L + u, the post-step lateral velocities u+. Returns the
    number of iterations, or -1 if the cap was reached (a failure the caller reports). A, idx, p, z: scratch."""
    gmax = 0.0
    bmax = 0.0
    umax = 0.0
    for i in range(n):
        gmax = max(gmax, G[i, i])
        bmax = max(bmax, b[i])
        umax = max(umax, abs(u[i]))
    rank_tol = 1e-11 * gmax + 1e-300
    # The KKT tolerance on u+: round-off of G L + u (velocities of size umax + gmax bmax).
    vtol = 1e-12 * (umax + gmax * bmax) + 1e-300
    for i in range(n):  # a feasible start: the warm start's bounds, its free impulses clipped
        if b[i] <= 0.0:
            st[i] = 1
            L[i] = 0.0
        elif st[i] > 0:
            L[i] = b[i]
        elif st[i] < 0:
            L[i] = -b[i]
        else:
            L[i] = min(b[i], max(-b[i], L[i]))
    at_min = False
    for it in range(max_iter):
        for i in range(n):
            s = u[i]
            for j in range(n):
                s += G[i, j] * L[j]
            g[i] = s
        if not at_min:
            kind = _free_solve(G, g, st, n, p, A, idx, z, rank_tol)
            small = True
            for i in range(n):
                if abs(p[i]) > 1e-13 * b[i]:
                    small = False
            if kind == 0 and small:
                kind = -1
        else:
            kind = -1
        if kind == -1:  # stationary on this face: check the multipliers of the bounds held
            worst, j = vtol, -1
            for i in range(n):
                if st[i] != 0 and b[i] > 0.0:
                    viol = st[i] * g[i]  # at +b_i the KKT condition is g_i <= 0, at -b_i it is g_i >= 0
                    if viol > worst:
                        worst, j = viol, i
            if j < 0:
                return it + 1
            st[j] = 0
            at_min = False
            continue
        alpha = math.inf if kind == 1 else 1.0
        block = -1
        for i in range(n):
            if st[i] == 0 and p[i] != 0.0:
                if p[i] > 0.0:
                    a = (b[i] - L[i]) / p[i]
                else:
                    a = (-b[i] - L[i]) / p[i]
                if a < alpha:
                    alpha, block = a, i
        if block < 0 and kind == 1:
            return -1  # a null direction that no bound blocks: cannot happen with finite bounds
        if alpha < 0.0:
            alpha = 0.0
        for i in range(n):
            if st[i] == 0:
                L[i] += alpha * p[i]
        if block >= 0:
            st[block] = 1 if p[block] > 0.0 else -1
            L[block] = b[block] * st[block]
            at_min = False
        else:
            at_min = True
    return -1


# ---- One Moreau-Jean step ----


def make_step_work(geo: np.ndarray) -> tuple:
    """Scratch for ``moreau_step``: (mats, vecs, ints, the end configuration's physics workspace), allocated
    once per stepper."""
    N = geo.shape[0]
    return (np.zeros((4, max(N, 3), max(N, 3))),   # Minv (3x3), G (NxN), A (NxN), Y = Minv W_b^T (3xN)
            np.zeros((16, max(N, 6))),             # vectors
            np.zeros(max(N, 3), np.int64),          # idx
            physics.make_work(geo),                 # W at the step's end (TO_WEND)
            np.zeros((N, N + 1)),                   # the coupled-load KKT system
            np.zeros((N, N)))                       # the bounds' dependence on Lambda (coupled loads)


# Rows of the vector scratch.
V_PHID0, V_PHID1, V_RHS, V_VFREE, V_U, V_B, V_G, V_P, V_QM = range(9)


@njit
def _det3_rows(W, rows):
    a = W[rows[0]]
    b_ = W[rows[1]]
    c = W[rows[2]]
    return (a[0] * (b_[1] * c[2] - b_[2] * c[1]) - a[1] * (b_[0] * c[2] - b_[2] * c[0])
            + a[2] * (b_[0] * c[1] - b_[1] * c[0]))


@njit
def stick_det(geo, W, st, rows):
    """The distance to a singular configuration, |det W_S,b| / l: for N = 3 of the three rows (whatever the
    wheels do: a wheel that slips near a crossing is where the scheme's error is made), for N > 3 of the
    three wheels free (sticking) in st, inf where not exactly three stick (no forced stick set)."""
    N = geo.shape[0]
    if N == 3:
        rows[0], rows[1], rows[2] = 0, 1, 2
        return abs(_det3_rows(W, rows)) / physics.length_scale(geo)
    k = 0
    for i in range(N):
        if st[i] == 0:
            if k < 3:
                rows[k] = i
            k += 1
    if k != 3:
        return math.inf
    return abs(_det3_rows(W, rows)) / physics.length_scale(geo)


@njit
def moreau_step(geo, gp, opt, t, h, y, ynew, L, st, lam, u_out, tau, normal, work, sw):
    """One step of length h from (t, y) into ynew (module docstring); L, st: the QP's warm start in, the
    step's impulses and active set out. lam = Lambda / h (the mean lateral forces), u_out = u+, tau the
    mean joint torques, normal the normal loads N_i. Returns a STEP_* code."""
    mats, vecs, idx, work_end = sw[0], sw[1], sw[2], sw[3]
    Minv, G, A, Y = mats[0], mats[1], mats[2], mats[3]
    N = geo.shape[0]
    J = N - 1
    ob, omg = 3 * N + 1, 3 * N + 3
    vec, W, M = work[0], work[2], work[3]
    phid0, phid1 = vecs[V_PHID0], vecs[V_PHID1]
    rhs, vfree, u, b, g, p = vecs[V_RHS], vecs[V_VFREE], vecs[V_U], vecs[V_B], vecs[V_G], vecs[V_P]
    qm = vecs[V_QM]
    # qdot_s at both ends of the step (the shape's velocity change enters the impulse balance exactly).
    scratch = vecs[12]
    physics.gait_shape(gp, t, scratch, phid0, vecs[13])
    physics.gait_shape(gp, t + h, scratch, phid1, vecs[13])
    tm = t + 0.5 * h
    for c in range(3):
        qm[c] = y[c] + 0.5 * h * y[3 + c]
        qm[3 + c] = y[3 + c]
    physics.terms(geo, gp, tm, qm, work)  # M, W, B at q_m, B at the velocity (v_k, qdot_s(t_m))
    B = vec[physics.ROW_B]
    if opt[TO_WEND] > 0.0:
        # W at the step's end: the shape at t_k+1 and the predicted heading theta_m + h/2 thetadot_k, so that
        # the post-step constraint W (v+, qdot_s(t_k+1)) = 0 has q_s and qdot_s at one time level.
        ve = work_end[0]
        physics.gait_shape(gp, t + h, ve[physics.ROW_PHI], ve[physics.ROW_PHID], ve[physics.ROW_PHIDD])
        physics.chain_geometry(geo, qm[2] + 0.5 * h * y[5], work_end)
        W = work_end[2]
    # Minv = M_bb^-1 by the adjugate (M_bb is 3 x 3, positive definite).
    a00, a01, a02, a11, a12, a22 = M[0, 0], M[0, 1], M[0, 2], M[1, 1], M[1, 2], M[2, 2]
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not (det > 0.0) or not math.isfinite(det):
        return STEP_SINGULAR_M
    Minv[0, 0], Minv[0, 1], Minv[0, 2] = c00 / det, c01 / det, c02 / det
    Minv[1, 1] = (a00 * a22 - a02 * a02) / det
    Minv[1, 2] = (a01 * a02 - a00 * a12) / det
    Minv[2, 2] = (a00 * a11 - a01 * a01) / det
    Minv[1, 0], Minv[2, 0], Minv[2, 1] = Minv[0, 1], Minv[0, 2], Minv[1, 2]
    # rhs = M_bb v_k - M_bs (qdot_s(t_k+1) - qdot_s(t_k)) - h B_b; v_free = M_bb^-1 rhs.
    for r in range(3):
        s = -h * B[r]
        for c in range(3):
            s += M[r, c] * y[3 + c]
        for j in range(J):
            s -= M[r, 3 + j] * (phid1[j] - phid0[j])
        rhs[r] = s
    for r in range(3):
        s = 0.0
        for c in range(3):
            s += Minv[r, c] * rhs[c]
        vfree[r] = s
    for r in range(3):  # Y = M_bb^-1 W_b^T
        for i in range(N):
            s = 0.0
            for c in range(3):
                s += Minv[r, c] * W[i, c]
            Y[r, i] = s
    for i in range(N):
        s = 0.0
        for c in range(3):
            s += W[i, c] * vfree[c]
        for j in range(J):
            s += W[i, 3 + j] * phid1[j]
        u[i] = s
        for k in range(i, N):
            s = 0.0
            for c in range(3):
                s += W[i, c] * Y[c, k]
            G[i, k] = s
            G[k, i] = s
    loaded = physics.has_load(geo)
    max_iter = int(opt[TO_MAXIT])
    if not loaded:
        for i in range(N):
            b[i] = h * geo[i, ob]
            normal[i] = geo[i, omg]
        it = box_qp(G, u, b, N, L, st, max_iter, A, idx, g, p, vecs[14])
        if it < 0:
            return STEP_QP_FAILED
    else:
        # Bounds mu_i S_i(qddot_b), qddot_b = (v+ - v_k) / h: affine in Lambda, b = c + E Lambda with
        # c_i = h mu_i (S0_i + D_i . a_free) and E_ij = mu_i D_i . Y_j. For the active set of the QP at the
        # current bounds the KKT system is linear (a wheel at its bound: L_i = st_i (c_i + E_i L); a free one:
        # (G L + u)_i = 0) and is solved exactly; it is accepted when it is consistent (|L_i| <= b_i on the
        # free set, u+ opposing L at the bounds), else its accelerations give the next bounds.
        physics.load_split(geo, vec[physics.ROW_PHIDD], work)
        Kl, cb, E = sw[4], vecs[15], sw[5]
        for i in range(N):
            S = vec[physics.ROW_S0, i]
            for c in range(3):
                S += vec[physics.ROW_D + c, i] * (vfree[c] - y[3 + c]) / h
            cb[i] = h * geo[i, ob + 1] * S
            for j in range(N):
                e = 0.0
                for c in range(3):
                    e += vec[physics.ROW_D + c, i] * Y[c, j]
                E[i, j] = geo[i, ob + 1] * e
        for i in range(N):
            L[i] = 0.0  # the free acceleration's bounds first: b = c
        converged = False
        for _ in range(100):
            for i in range(N):
                bi = cb[i]
                for j in range(N):
                    bi += E[i, j] * L[j]
                if not (bi > physics.UNLOAD_TOL * h * geo[i, ob]):
                    return STEP_UNLOADED
                b[i] = bi
            it = box_qp(G, u, b, N, L, st, max_iter, A, idx, g, p, vecs[14])
            if it < 0:
                return STEP_QP_FAILED
            for i in range(N):
                for j in range(N):
                    if st[i] != 0:
                        Kl[i, j] = (1.0 if i == j else 0.0) - st[i] * E[i, j]
                    else:
                        Kl[i, j] = G[i, j]
                Kl[i, N] = st[i] * cb[i] if st[i] != 0 else -u[i]
            if physics.gauss_solve(Kl, N):
                ok = True
                gmax = 0.0
                for i in range(N):
                    gmax = max(gmax, abs(u[i]) + abs(G[i, i]) * abs(b[i]))
                for i in range(N):
                    bi = cb[i]
                    gi = u[i]
                    for j in range(N):
                        bi += E[i, j] * Kl[j, N]
                        gi += G[i, j] * Kl[j, N]
                    if bi <= 0.0:
                        ok = False
                    elif st[i] == 0 and abs(Kl[i, N]) > bi * (1.0 + 1e-12):
                        ok = False
                    elif st[i] != 0 and st[i] * gi > 1e-10 * gmax:
                        ok = False
                if ok:
                    for i in range(N):
                        L[i] = Kl[i, N]
                    for i in range(N):
                        bi = cb[i]
                        gi = u[i]
                        for j in range(N):
                            bi += E[i, j] * L[j]
                            gi += G[i, j] * L[j]
                        b[i] = bi
                        g[i] = gi
                    converged = True
                    break
            # else: the QP's own solution sets the next bounds (its active set may still change)
        for i in range(N):
            normal[i] = b[i] / (h * geo[i, ob + 1])
        if not converged:
            return STEP_LOAD_FAILED
    for c in range(3):
        s = vfree[c]
        for i in range(N):
            s += Y[c, i] * L[i]
        ynew[3 + c] = s
        ynew[c] = qm[c] + 0.5 * h * s
    for i in range(N):
        lam[i] = L[i] / h
        u_out[i] = g[i]
    # Mean joint torques over the step: tau = M_sb dv/h + M_ss dqdot_s/h + B_s - W_s^T Lambda / h (Eq. 14).
    for j in range(J):
        s = B[3 + j]
        for c in range(3):
            s += M[3 + j, c] * (ynew[3 + c] - y[3 + c]) / h
        for k in range(J):
            s += M[3 + j, 3 + k] * (phid1[k] - phid0[k]) / h
        for i in range(N):
            s -= W[i, 3 + j] * lam[i]
        tau[j] = s
    for c in range(6):
        if not math.isfinite(ynew[c]):
            return STEP_NONFINITE
    return STEP_OK


@njit
def run_steps(geo, gp, opt, t0, T, n, y0, L, st, record, ts, ys, lams, us, slips, taus, normals, stats, work, sw):
    """n grid steps of h = T / n from (t0, y0); returns (code, samples). A grid step whose stick set is near
    singular (``stick_det`` < opt[TO_BAND]) is taken as opt[TO_REFINE] equal steps. With ``record`` every
    (sub)step's start is a sample: ts, ys (state), lams, us (u+), slips (|u+_i| > creep floor), taus,
    normals of the step that starts there (work: physics.make_work, sw: make_step_work); the last sample is
    the end state (with the last step's forces). stats (accumulated): [steps taken, refined grid steps, -,
    largest |u+| of a free wheel].
    The end state is ys[samples - 1] when recording, else y0 (updated in place)."""
    N = geo.shape[0]
    y = y0.copy()
    ynew = np.empty(6)
    lam = np.empty(N)
    u = np.empty(N)
    tau = np.empty(max(N - 1, 1))
    normal = np.empty(N)
    rows = np.empty(3, np.int64)
    h = T / n
    refine = int(opt[TO_REFINE])
    band = opt[TO_BAND]
    lw = physics.length_scale(geo) * gp[0]
    floor = opt[TO_CREEP] * lw
    k = 0
    t = t0
    # The stick set's distance to a singular configuration, from the last step's rows (at its midpoint);
    # at the start, from the rows at (t0, y0).
    physics.terms(geo, gp, t0, y, work)
    det = stick_det(geo, work[2], st, rows)
    for step in range(n):
        tg = t0 + step * h
        m = 1
        if refine > 1 and det < band:
            m = refine
            stats[1] += 1
        hs = h / m
        for sub in range(m):
            t = tg + sub * hs
            code = moreau_step(geo, gp, opt, t, hs, y, ynew, L, st, lam, u, tau, normal, work, sw)
            if code != STEP_OK:
                return code, k
            stats[0] += 1
            if record:
                if k + 1 >= len(ts):
                    return STEP_RECORD_FULL, k
                ts[k] = t
                for c in range(6):
                    ys[k, c] = y[c]
                for i in range(N):
                    lams[k, i] = lam[i]
                    us[k, i] = u[i]
                    slips[k, i] = st[i] != 0 and abs(u[i]) > floor
                    normals[k, i] = normal[i]
                for j in range(N - 1):
                    taus[k, j] = tau[j]
                k += 1
            for i in range(N):
                if st[i] == 0 and abs(u[i]) > stats[3]:
                    stats[3] = abs(u[i])
            for c in range(6):
                y[c] = ynew[c]
        det = stick_det(geo, work[2], st, rows)
    if record:
        ts[k] = t0 + T
        for c in range(6):
            ys[k, c] = y[c]
        for i in range(N):
            lams[k, i] = lam[i]
            us[k, i] = u[i]
            slips[k, i] = False
            normals[k, i] = normal[i]
        for j in range(N - 1):
            taus[k, j] = tau[j]
        k += 1
    for c in range(6):
        y0[c] = y[c]
    return STEP_OK, k
