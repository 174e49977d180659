"""The hybrid model's physics, written once for wheeled chains of N links (N = 3: the paper's robot).

Plain functions over arrays, compiled by numba where it is installed (analytic.jit); the reference
driver (analytic.hybrid) and the compiled driver (analytic.fast_kernel) both call exactly these.
Here live: the gait's shape (Fourier series, Eq. 9 as a special case), the chain's M(q), B(q, qdot)
from the kinetic energy (Eq. 11-13), the constraint rows W(q) and Wdot qdot (Eq. 3-4, 15), the
per-mode linear solve (Eq. 14-16, 20), the event functions (Eq. 18-19), the Coulomb-consistency
measure, the projection onto the sticking constraints and the mode selection at events, and the
normal forces when they are coupled to the accelerations (``load_split``; docs/design.md, "Normal
forces coupled to the accelerations").

Packed inputs (``pack_chain``, ``pack_gait``, ``HybridOptions.as_array``):
  geo (N, 3N + 6): columns [P | Pw | H | m | I | mu m g | mu | m g | h | t] of analytic.robot.link_geometry:
      centre r_i = r_0 + sum_k P[i, k] e(psi_k), wheel w_i = r_0 + sum_k Pw[i, k] e(psi_k),
      psi_i = theta + sum_j H[i, j] phi_j; masses, inertias about the centres, the paper's Coulomb
      bounds mu_i m_i g (Section 4), mu_i, the weights m_i g, and the robot's LoadGeometry - centre-of-mass
      height h and track t of the wheel pairs - the same in every row; t = 0 where ``load`` is None
      (N_i = m_i g). The first 3N + 2 columns do not depend on ``load``.
  gp: (omega, J, K, a_1..a_J, S (J x K), C (J x K)): phi_j = a_j + sum_k S_jk sin(k w t) + C_jk cos(k w t).
State y = (x, y, theta, xdot, ydot, thetadot) of the body link; the shape phi(t) is prescribed.
A mode is an int array of N wheel states: 0 sticking, +1 / -1 slipping with sgn(v_i) = +1 / -1.

Admissible stick sets. Each sticking wheel adds one row of W_b (its constraint on the 3 body
velocities). A set is admissible when those rows are independent, which needs k <= 3 sticking
wheels: then M_bb (positive definite) and the rows fix qddot_b and the sticking forces uniquely
(the KKT matrix of Eq. 16/20 is regular). With more than three wheels at rest the rows are dependent
(4 constraints on 3 velocities): the forces would be statically indeterminate and a prescribed gait
cannot keep them all at rest anyway, so such a set is never chosen; mode selection decides which of
the wheels at rest slip, by Coulomb consistency (docs/design.md, "Stick sets").
"""

from __future__ import annotations

import functools
import math

import numpy as np

from analytic.jit import njit
from analytic.options import (
    OPT_CONSISTENCY,
    OPT_CROSSING_TOL,
    OPT_FORCE_TOL,
    OPT_JUMP_TOL,
    OPT_LOOKAHEAD,
    OPT_LOOKAHEAD_GATE,
    OPT_REST_TOL,
    OPT_SINGULAR_TOL,
)

#: Most wheels that may stick at once: the body has 3 velocities (module docstring).
MAX_STICK = 3
#: mode[0] == NO_MODE: no previous mode (select_mode).
NO_MODE = 99
#: An axle whose total normal load S_i falls to UNLOAD_TOL m_i g counts as unloaded (``unloaded_axle``).
UNLOAD_TOL = 1e-8


def pack_chain(robot) -> np.ndarray:
    """geo of the module docstring from a RobotParams or ChainParams (a fresh copy: callers may write to it).

    Robots are frozen dataclasses, so the packing is cached per robot: a Newton step on the Poincare map
    packs the same robot for every kernel call, and rebuilding its LinkParams was 14 % of a fixed point."""
    try:
        return _pack_chain(robot).copy()
    except TypeError:  # an unhashable robot-like object: pack it afresh
        return _pack_chain.__wrapped__(robot)


@functools.lru_cache(maxsize=64)
def _pack_chain(robot) -> np.ndarray:
    from analytic.robot import link_geometry

    P, Pw, H = link_geometry(robot)
    N = robot.n_links
    load = robot.load
    h, track = (0.0, 0.0) if load is None else (load.com_height, load.track)
    cols = [P, Pw, H, robot.masses[:, None], robot.inertias[:, None], robot.friction_bounds[:, None],
            robot.mus[:, None], robot.normal_forces[:, None], np.full((N, 1), h), np.full((N, 1), track)]
    return np.ascontiguousarray(np.hstack(cols))


def pack_gait(gait) -> np.ndarray:
    """gp of the module docstring from any gait with ``fourier()`` (analytic.gaits)."""
    a, S, C = gait.fourier()
    J, K = S.shape
    return np.concatenate([[gait.omega, J, K], a, S.ravel(), C.ravel()]).astype(float)


@njit(inline=True)
def n_links(geo):
    return geo.shape[0]


@njit(inline=True)
def has_load(geo):
    """Whether the normal forces follow the accelerations (the robot has a LoadGeometry: track > 0)."""
    return geo[0, 3 * geo.shape[0] + 5] > 0.0


@njit(inline=True)
def n_events(geo):
    """Event functions of a mode (``event_values``): one per wheel, plus one per axle load with a LoadGeometry."""
    N = geo.shape[0]
    return 2 * N if has_load(geo) else N


@njit(inline=True)
def gait_shape(gp, t, phi, phid, phidd):
    """phi_j(t), its rate and acceleration into the given (J,) arrays (Fourier series; Eq. 9 for J = 2)."""
    w = gp[0]
    J = int(gp[1])
    K = int(gp[2])
    for j in range(J):
        a, ad, add = gp[3 + j], 0.0, 0.0
        for k in range(K):
            kw = (k + 1) * w
            s, c = math.sin(kw * t), math.cos(kw * t)
            bs = gp[3 + J + j * K + k]
            bc = gp[3 + J + J * K + j * K + k]
            a += bs * s + bc * c
            ad += kw * (bs * c - bc * s)
            add -= kw * kw * (bs * s + bc * c)
        phi[j], phid[j], phidd[j] = a, ad, add


def make_work(geo) -> tuple:
    """Scratch arrays for ``terms`` / ``evaluate`` (allocated once per run, not per call)."""
    N = geo.shape[0]
    n = N + 2
    return (np.zeros((16, max(n, 4))),          # vec: shape, headings, B, Wdot qdot, f, load split
            np.zeros((N, 2, n)),                 # Jc: link-centre Jacobians
            np.zeros((N, n)),                    # W: constraint rows
            np.zeros((n, n)),                    # M
            np.zeros((MAX_STICK + 3, MAX_STICK + 4)),  # K: the KKT system with its right-hand side
            np.zeros((SCRATCH_ROWS, max(N, 6))))  # scratch: interpolation, load split, projection (SCR_* rows)


# Rows of the scratch workspace work[5], so that nothing on the hot path allocates (the compiled
# functions there run without reference counting: analytic.jit). SCR_ACC: 7 rows, an ``out`` being
# accumulated; the singular-crossing interpolation's weights, nodes, velocity and state; the load
# split's G, F, adj(G) (3 rows each), f0 and the wheel points (x, y); the projection's sticking rows
# W_S,b, M_bb^-1 W_S,b^T, S = W_S,b M_bb^-1 W_S,b^T, its eigenvectors (3 rows each), the residuals, the
# eigenvalues and a solve's right-hand side.
SCR_ACC, SCR_WTS, SCR_NODES, SCR_V, SCR_Y = 0, 7, 8, 9, 10
SCR_G, SCR_F, SCR_ADJ, SCR_F0, SCR_PWX, SCR_PWY = 11, 14, 17, 20, 21, 22
SCR_WS, SCR_MW, SCR_S, SCR_Q, SCR_RES, SCR_EIG, SCR_RHS = 23, 26, 29, 32, 35, 36, 37
SCRATCH_ROWS = 38


# Rows of the vector workspace. ROW_VBODY: the body velocity the last ``evaluate_mode`` used (the
# state's own, or for a forced stick set the one on the constraint manifold).
ROW_PHI, ROW_PHID, ROW_PHIDD, ROW_PSI, ROW_PSID, ROW_COS, ROW_SIN, ROW_B, ROW_WDQ, ROW_QD, ROW_QDD = range(11)
ROW_VBODY = 11
# The axle loads S_i = S0_i + sum_c D[c, i] qddot_b[c] (``load_split``): S0 in ROW_S0, D[c] in ROW_D + c.
ROW_S0, ROW_D = 12, 13


@njit(inline=True)
def terms(geo, gp, t, y, work):
    """M(q), B(q, qdot), W(q), Wdot qdot at (t, y) into the workspace (module docstring).

    From the kinetic energy T = 1/2 sum_i (m_i |rdot_i|^2 + I_i psidot_i^2) (Eq. 11): with
    rdot_i = J_i qdot and psidot_i = a_i . qdot, M = sum_i m_i J_i^T J_i + I_i a_i a_i^T and
    B = sum_i m_i J_i^T (Jdot_i qdot) (Eq. 13). Wheel i's lateral velocity (Eq. 3) is
    v_i = u_i . rdot_0 + sum_k Pw[i, k] cos(psi_k - psi_i) psidot_k.
    """
    vec = work[0]
    gait_shape(gp, t, vec[ROW_PHI], vec[ROW_PHID], vec[ROW_PHIDD])
    vec[ROW_QD, 0], vec[ROW_QD, 1], vec[ROW_QD, 2] = y[3], y[4], y[5]
    for j in range(geo.shape[0] - 1):
        vec[ROW_QD, 3 + j] = vec[ROW_PHID, j]
    chain_terms(geo, y[2], work)


@njit(inline=True)
def chain_terms(geo, th, work):
    """``terms`` at heading th for the shape vec[ROW_PHI] and velocity vec[ROW_QD] already in the
    workspace (so that any (q, qdot), not only a gait's, can be evaluated: analytic.dynamics)."""
    chain_geometry(geo, th, work)
    velocity_terms(geo, work)


@njit(refcount=False)
def chain_geometry(geo, th, work):
    """The part of ``chain_terms`` that depends on the configuration alone: headings psi_i, the link-centre
    Jacobians J_i, M(q) and W(q). ``velocity_terms`` adds the rest for the velocity in vec[ROW_QD]."""
    vec, Jc, W, M = work[0], work[1], work[2], work[3]
    N = geo.shape[0]
    J = N - 1
    n = N + 2
    oP, oW, oH, om, oI = 0, N, 2 * N, 3 * N - 1, 3 * N
    phi = vec[ROW_PHI]
    psi, c, s = vec[ROW_PSI], vec[ROW_COS], vec[ROW_SIN]
    for i in range(N):
        a = th
        for j in range(J):
            a += geo[i, oH + j] * phi[j]
        psi[i] = a
        c[i], s[i] = math.cos(a), math.sin(a)
    # Link-centre Jacobians: columns x, y, theta, phi_j (d psi_k / d theta = 1, d psi_k / d phi_j = H[k, j]).
    for i in range(N):
        for col in range(n):
            Jc[i, 0, col] = 0.0
            Jc[i, 1, col] = 0.0
        Jc[i, 0, 0] = 1.0
        Jc[i, 1, 1] = 1.0
        for k in range(N):
            p = geo[i, oP + k]
            if p != 0.0:
                ux, uy = -p * s[k], p * c[k]
                Jc[i, 0, 2] += ux
                Jc[i, 1, 2] += uy
                for j in range(J):
                    hk = geo[k, oH + j]
                    if hk != 0.0:
                        Jc[i, 0, 3 + j] += hk * ux
                        Jc[i, 1, 3 + j] += hk * uy
    for a_ in range(n):
        for b_ in range(n):
            M[a_, b_] = 0.0
    for i in range(N):
        m, inertia = geo[i, om], geo[i, oI]
        for a_ in range(n):
            jxa, jya = Jc[i, 0, a_], Jc[i, 1, a_]
            for b_ in range(a_, n):
                M[a_, b_] += m * (jxa * Jc[i, 0, b_] + jya * Jc[i, 1, b_])
        # a_i = (0, 0, 1, H[i, :]): the link's angular velocity row.
        for a_ in range(2, n):
            ha = 1.0 if a_ == 2 else geo[i, oH + a_ - 3]
            if ha != 0.0:
                for b_ in range(a_, n):
                    hb = 1.0 if b_ == 2 else geo[i, oH + b_ - 3]
                    M[a_, b_] += inertia * ha * hb
    for a_ in range(n):
        for b_ in range(a_):
            M[a_, b_] = M[b_, a_]
    # Constraint rows W (Eq. 4).
    for i in range(N):
        W[i, 0], W[i, 1] = -s[i], c[i]
        for col in range(2, n):
            W[i, col] = 0.0
        for k in range(N):
            pw = geo[i, oW + k]
            if pw != 0.0:
                ck = c[k] * c[i] + s[k] * s[i]  # cos(psi_k - psi_i)
                W[i, 2] += pw * ck
                for j in range(J):
                    hk = geo[k, oH + j]
                    if hk != 0.0:
                        W[i, 3 + j] += pw * ck * hk


@njit(refcount=False)
def velocity_terms(geo, work):
    """The velocity-dependent part of ``chain_terms``: psidot_i, B (Eq. 13) and Wdot qdot (Eq. 15) for the
    velocity in vec[ROW_QD], on the configuration ``chain_geometry`` left in the workspace."""
    vec, Jc = work[0], work[1]
    N = geo.shape[0]
    J = N - 1
    n = N + 2
    oP, oW, oH, om = 0, N, 2 * N, 3 * N - 1
    qd = vec[ROW_QD]
    psid, c, s = vec[ROW_PSID], vec[ROW_COS], vec[ROW_SIN]
    xd, yd, thd = qd[0], qd[1], qd[2]
    for i in range(N):
        ad = thd
        for j in range(J):
            ad += geo[i, oH + j] * qd[3 + j]
        psid[i] = ad
    B = vec[ROW_B]
    for a_ in range(n):
        B[a_] = 0.0
    for i in range(N):
        m = geo[i, om]
        accx, accy = 0.0, 0.0  # Jdot_i qdot = -sum_k P[i, k] psidot_k^2 e(psi_k)
        for k in range(N):
            p = geo[i, oP + k]
            if p != 0.0:
                w2 = psid[k] * psid[k]
                accx -= p * w2 * c[k]
                accy -= p * w2 * s[k]
        for a_ in range(n):
            B[a_] += m * (Jc[i, 0, a_] * accx + Jc[i, 1, a_] * accy)
    wdq = vec[ROW_WDQ]
    for i in range(N):
        acc = -psid[i] * (c[i] * xd + s[i] * yd)
        for k in range(N):
            pw = geo[i, oW + k]
            if pw != 0.0:
                sk = s[k] * c[i] - c[k] * s[i]  # sin(psi_k - psi_i)
                acc -= pw * sk * (psid[k] - psid[i]) * psid[k]
        wdq[i] = acc


@njit(refcount=False)
def load_split(geo, qdds, work):
    """The axle loads as a linear function of qddot_b, S_i = S0_i + D_i . qddot_b, into vec[ROW_S0] and
    vec[ROW_D + c] (c = x, y, theta), for the state ``chain_terms`` left in the workspace and the shape
    accelerations qdds (docs/design.md, "Normal forces coupled to the accelerations").

    Every link stands on a wheel pair of track t centred on its wheel point w_i along u_i; its centre of
    mass is at height h above r_i. No vertical, roll or pitch motion, so the contact loads N_c balance
    the weight and, about a point on the ground (r_0 here), the moments of gravity and of the horizontal
    inertia forces (the horizontal contact forces act at ground level):
        sum_c N_c = M g,   sum_c N_c (X_c, Y_c) = sum_i m_i (g (r_i - r_0) - h a_i),
    with a_i = J_i qddot + Jdot_i qdot the acceleration of r_i. Of the loads satisfying these three,
    the split of equal-stiffness contacts under a rigid chain is the plane N_c = p_c . lambda,
    p_c = (1, X_c, Y_c) (the minimum-norm solution): G lambda = f, G = sum_c p_c p_c^T. A pair's two
    contacts, w_i +- (t/2) u_i, give 2 (p_i p_i^T + t^2/4 (0, u_i)(0, u_i)^T) to G and S_i = 2 p_i . lambda,
    p_i = (1, w_i - r_0). f is affine in qddot_b, hence S_i.
    """
    vec, Jc, scr = work[0], work[1], work[5]
    N = geo.shape[0]
    oP, oW, om, omg = 0, N, 3 * N - 1, 3 * N + 3
    h, track = geo[0, 3 * N + 4], geo[0, 3 * N + 5]
    psid, c, s = vec[ROW_PSID], vec[ROW_COS], vec[ROW_SIN]
    G, F, adj = scr[SCR_G:SCR_G + 3, :3], scr[SCR_F:SCR_F + 3, :3], scr[SCR_ADJ:SCR_ADJ + 3, :3]  # f = f0 + F qddot_b
    f0, pwx, pwy = scr[SCR_F0], scr[SCR_PWX], scr[SCR_PWY]
    for a in range(3):
        f0[a] = 0.0
        for b in range(3):
            G[a, b] = 0.0
            F[a, b] = 0.0
    q2 = 0.5 * track * track  # 2 (t / 2)^2
    for i in range(N):
        wx, wy, dx, dy, ax, ay = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for k in range(N):
            p, pk = geo[i, oP + k], geo[i, oW + k]
            wx += pk * c[k]
            wy += pk * s[k]
            if p != 0.0:
                dx += p * c[k]
                dy += p * s[k]
                w2 = psid[k] * psid[k]
                ax -= p * w2 * c[k]
                ay -= p * w2 * s[k]
        for j in range(N - 1):
            ax += Jc[i, 0, 3 + j] * qdds[j]
            ay += Jc[i, 1, 3 + j] * qdds[j]
        pwx[i], pwy[i] = wx, wy
        ux, uy = -s[i], c[i]
        G[0, 0] += 2.0
        G[0, 1] += 2.0 * wx
        G[0, 2] += 2.0 * wy
        G[1, 1] += 2.0 * wx * wx + q2 * ux * ux
        G[1, 2] += 2.0 * wx * wy + q2 * ux * uy
        G[2, 2] += 2.0 * wy * wy + q2 * uy * uy
        m, mg = geo[i, om], geo[i, omg]
        f0[0] += mg
        f0[1] += mg * dx - h * m * ax
        f0[2] += mg * dy - h * m * ay
        for col in range(3):
            F[1, col] -= h * m * Jc[i, 0, col]
            F[2, col] -= h * m * Jc[i, 1, col]
    G[1, 0], G[2, 0], G[2, 1] = G[0, 1], G[0, 2], G[1, 2]
    for a in range(3):
        a1, a2 = (a + 1) % 3, (a + 2) % 3
        for b in range(3):
            b1, b2 = (b + 1) % 3, (b + 2) % 3
            adj[a, b] = G[b1, a1] * G[b2, a2] - G[b1, a2] * G[b2, a1]
    det = G[0, 0] * adj[0, 0] + G[0, 1] * adj[1, 0] + G[0, 2] * adj[2, 0]
    for i in range(N):
        g0 = 2.0 * (adj[0, 0] + adj[0, 1] * pwx[i] + adj[0, 2] * pwy[i]) / det  # 2 (G^-1 p_i), G symmetric
        g1 = 2.0 * (adj[1, 0] + adj[1, 1] * pwx[i] + adj[1, 2] * pwy[i]) / det
        g2 = 2.0 * (adj[2, 0] + adj[2, 1] * pwx[i] + adj[2, 2] * pwy[i]) / det
        vec[ROW_S0, i] = g0 * f0[0] + g1 * f0[1] + g2 * f0[2]
        for col in range(3):
            vec[ROW_D + col, i] = g1 * F[1, col] + g2 * F[2, col]


@njit(refcount=False)
def gauss_solve(K, n):
    """Solve K[:n, :n] z = K[:n, n] in place by partial pivoting; z in K[:n, n]. False if singular."""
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


@njit(inline=True)
def evaluate(geo, gp, t, y, mode, out, work):
    """Body dynamics of ``mode`` at (t, y) (Eq. 14 + Eq. 20 with the shape prescribed).

    out rows: 0 qddot_b (3), 1 Lambda (N), 2 v (N), 3 vdot (N), 4 tau (N - 1), 5 the Coulomb bound
    mu_i N_i (N), 6 the normal load N_i (N: an axle's total). Solves
    M_bb qddot_b = -M_bs qddot_s - B_b + W_b^T Lambda with w_i . qddot = -wdot_i . qdot for sticking
    wheels and lambda_i = -mu_i N_i sgn(v_i) for slipping ones; tau = M_sb qddot_b + M_ss qddot_s + B_s
    - W_s^T Lambda (Eq. 14, rows of the joints). vdot_i = w_i . qddot + wdot_i . qdot is the slip
    acceleration. Returns False where the mode's system is singular or its stick set inadmissible.
    N_i = m_i g (Section 4), or with a LoadGeometry the axle load S_i(qddot_b) of ``load_split``: affine
    in qddot_b, so a slipping wheel's -sgn(v_i) mu_i S_i moves into the (then nonsymmetric) KKT matrix
    and the system is still solved exactly, in one pass.
    """
    terms(geo, gp, t, y, work)
    return mode_dynamics(geo, mode, out, work)


@njit(refcount=False)
def mode_dynamics(geo, mode, out, work):
    """``evaluate`` on the terms already in the workspace (``terms``, or ``velocity_terms`` after a new velocity)."""
    vec, W, M, K = work[0], work[2], work[3], work[4]
    N = geo.shape[0]
    J = N - 1
    n = N + 2
    ob = 3 * N + 1
    phidd, wdq, B, qd, qdd = vec[ROW_PHIDD], vec[ROW_WDQ], vec[ROW_B], vec[ROW_QD], vec[ROW_QDD]
    loaded = has_load(geo)
    if loaded:
        load_split(geo, phidd, work)
    k = 0
    for i in range(N):
        if mode[i] == 0:
            k += 1
    for i in range(N):  # lateral velocities
        v = 0.0
        for col in range(n):
            v += W[i, col] * qd[col]
        out[2, i] = v
    if k > MAX_STICK:
        return False
    m = 3 + k
    for r in range(m):
        for col in range(m + 1):
            K[r, col] = 0.0
    for r in range(3):  # f = -M_bs qddot_s - B_b, plus the slipping wheels' known forces
        f = -B[r]
        for j in range(J):
            f -= M[r, 3 + j] * phidd[j]
        for c_ in range(3):
            K[r, c_] = M[r, c_]
        K[r, m] = f
    for i in range(N):
        if mode[i] != 0:
            if loaded:  # lambda_i = cst (S0_i + D_i . qddot_b): the D part joins the left-hand side
                cst = -geo[i, ob + 1] * mode[i]
                lam = cst * vec[ROW_S0, i]
                for r in range(3):
                    K[r, m] += W[i, r] * lam
                    for c_ in range(3):
                        K[r, c_] -= W[i, r] * cst * vec[ROW_D + c_, i]
                continue
            lam = -geo[i, ob] * mode[i]
            out[1, i] = lam
            for r in range(3):
                K[r, m] += W[i, r] * lam
    row = 3
    for i in range(N):
        if mode[i] == 0:
            rhs = -wdq[i]
            for j in range(J):
                rhs -= W[i, 3 + j] * phidd[j]
            for c_ in range(3):
                K[c_, row] = -W[i, c_]
                K[row, c_] = W[i, c_]
            K[row, m] = rhs
            row += 1
    if not gauss_solve(K, m):
        return False
    for r in range(3):
        out[0, r] = K[r, m]
        qdd[r] = K[r, m]
    for j in range(J):
        qdd[3 + j] = phidd[j]
    row = 3
    for i in range(N):
        if mode[i] == 0:
            out[1, i] = K[row, m]
            row += 1
    for i in range(N):
        if loaded:
            S = vec[ROW_S0, i] + vec[ROW_D, i] * qdd[0] + vec[ROW_D + 1, i] * qdd[1] + vec[ROW_D + 2, i] * qdd[2]
            out[6, i] = S
            out[5, i] = geo[i, ob + 1] * S
            if mode[i] != 0:
                out[1, i] = -out[5, i] * mode[i]
        else:
            out[5, i] = geo[i, ob]
            out[6, i] = geo[i, ob + 2]
    for i in range(N):
        a = wdq[i]
        for col in range(n):
            a += W[i, col] * qdd[col]
        out[3, i] = a
    for j in range(J):
        tau = B[3 + j]
        for col in range(n):
            tau += M[3 + j, col] * qdd[col]
        for i in range(N):
            tau -= W[i, 3 + j] * out[1, i]
        out[4, j] = tau
    return math.isfinite(qdd[0]) and math.isfinite(qdd[1]) and math.isfinite(qdd[2])


@njit(inline=True)
def state_derivative(f, vx, vy, vth, out, ok):
    """f = (body velocity, qddot_b from an evaluated ``out``); NaN accelerations where not ``ok``. Returns ok."""
    f[0], f[1], f[2] = vx, vy, vth
    if ok:
        f[3], f[4], f[5] = out[0, 0], out[0, 1], out[0, 2]
    else:
        f[3] = f[4] = f[5] = math.nan
    return ok


@njit(inline=True)
def rhs(geo, gp, t, y, mode, f, out, work):
    """ydot = (qdot_b, qddot_b) in ``mode`` into f; NaN where the mode's system is singular. Returns ok."""
    ok = evaluate(geo, gp, t, y, mode, out, work)
    return state_derivative(f, y[3], y[4], y[5], out, ok)


# ---- Forced stick sets: the all-stick mode on the constraint manifold, and its singular crossings ----
#
# Three sticking wheels with independent rows pin the body velocity to the no-slip one (Eq. 6: for
# N = 3 the all-stick mode; in a longer chain any three sticking wheels). That mode is integrated on
# the constraint manifold: the body velocity is V(t, theta) = -W_S,b^{-1} W_S,s qdot_s, not the
# state's (which then only carries the integrated acceleration and never feeds back), and the forces
# are those of V, so the state cannot drift off W qdot = 0 and drift cannot be amplified near
# det W_S,b = 0. Where the rows lose rank at an instant t_c (a singular crossing) and the shape's part
# lies in their range there (Eq. 8), V, the forces and the accelerations have finite limits; inside
# the band |det W_S,b| / l < singular_tol around t_c they are interpolated (degree 5, from six points
# t_c +- j delta outside the band), so nothing is divided by det W_S,b at the singular instant.


@njit(inline=True)
def n_sticking(mode):
    """Number of sticking wheels of ``mode``."""
    k = 0
    for i in range(len(mode)):
        if mode[i] == 0:
            k += 1
    return k


@njit
def _det3(A):
    return (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]) - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))


@njit(refcount=False)
def _forced_system(geo, gp, t, th, mode, work):
    """The three sticking rows at (t, heading th): W_S,b into K[0:3, 0:3], -W_S,s qdot_s into K[0:3, 3],
    adj(W_S,b) into K[3:6, 0:3] (K = work[4], scratch here). Returns det W_S,b / l (heading-invariant).
    Leaves the shape and ``chain_geometry`` at (t, th) in the workspace, not the velocity terms."""
    vec, W, K = work[0], work[2], work[4]
    gait_shape(gp, t, vec[ROW_PHI], vec[ROW_PHID], vec[ROW_PHIDD])
    chain_geometry(geo, th, work)
    J = geo.shape[0] - 1
    r = 0
    for i in range(geo.shape[0]):
        if mode[i] == 0 and r < 3:
            bi = 0.0
            for j in range(J):
                bi -= W[i, 3 + j] * vec[ROW_PHID, j]
            for c_ in range(3):
                K[r, c_] = W[i, c_]
            K[r, 3] = bi
            r += 1
    for a in range(3):  # adj[a, b] = cofactor[b, a]
        a1, a2 = (a + 1) % 3, (a + 2) % 3
        for b in range(3):
            b1, b2 = (b + 1) % 3, (b + 2) % 3
            K[3 + a, b] = K[b1, a1] * K[b2, a2] - K[b1, a2] * K[b2, a1]
    d = 0.0
    for c_ in range(3):
        d += K[0, c_] * K[3 + c_, 0]
    return d / length_scale(geo)


@njit(refcount=False)
def forced_velocity(geo, gp, t, th, mode, work, V):
    """V = -W_S,b^{-1} W_S,s qdot_s (Eq. 6) into V for the three sticking wheels of ``mode`` at heading th,
    by Cramer's rule; returns det W_S,b / l. V is inf / NaN exactly at a singular shape."""
    d = _forced_system(geo, gp, t, th, mode, work)
    K = work[4]
    dl = d * length_scale(geo)
    for a in range(3):
        V[a] = (K[3 + a, 0] * K[0, 3] + K[3 + a, 1] * K[1, 3] + K[3 + a, 2] * K[2, 3]) / dl if dl != 0.0 else math.nan
    return d


@njit(refcount=False)
def locate_crossing(geo, gp, opt, t, mode, work):
    """(ok, t_c, delta): the singular crossing of the three sticking rows near t, where det W_S,b = 0.

    Newton on det(t) (heading-invariant; slope by central differences). ok only if it converges within
    0.01 T of t at a simple zero, and the crossing admits a finite limit: adj(W_S,b) W_S,s qdot_s = 0 there
    to crossing_tol, relative (Eq. 8 for N = 3: phi1dot sin phi2 + phi2dot sin phi1 = 0). delta spaces the
    interpolation points: det = 2 singular_tol at t_c +- delta, so all six lie outside the band.
    """
    T = 2.0 * math.pi / gp[0]
    hd = 1e-6 * T
    s = t
    slope = 0.0
    ok = False
    for _ in range(40):
        d0 = _forced_system(geo, gp, s, 0.0, mode, work)
        slope = (_forced_system(geo, gp, s + hd, 0.0, mode, work)
                 - _forced_system(geo, gp, s - hd, 0.0, mode, work)) / (2.0 * hd)
        if slope == 0.0 or not math.isfinite(slope):
            break
        ds = -d0 / slope
        s += ds
        if abs(s - t) > 0.01 * T:
            break
        if abs(ds) <= 4.0 * 2.220446049250313e-16 * max(1.0, abs(s)):
            ok = True
            break
    if not ok:
        return False, t, 0.0
    delta = 2.0 * opt[OPT_SINGULAR_TOL] / abs(slope)
    if 3.0 * delta > 0.05 * T:
        return False, s, delta  # a near-tangency, not a crossing: no clean limit
    _forced_system(geo, gp, s, 0.0, mode, work)
    K = work[4]
    nb, na, nr = 0.0, 0.0, 0.0
    for a in range(3):
        nb += K[a, 3] * K[a, 3]
        ra = 0.0
        for b in range(3):
            na += K[3 + a, b] * K[3 + a, b]
            ra += K[3 + a, b] * K[b, 3]
        nr += ra * ra
    if nb > 0.0 and math.sqrt(nr) > opt[OPT_CROSSING_TOL] * math.sqrt(na * nb):
        return False, s, delta  # Eq. 8 fails: the no-slip velocity is unbounded (the ellipse)
    return True, s, delta


@njit(refcount=False)
def _lagrange6(tc, delta, t, wts, x):
    """The nodes tc + delta (-3, -2, -1, 1, 2, 3) into x, their Lagrange weights at t into wts."""
    for j in range(6):
        x[j] = tc + delta * (j - 3 if j < 3 else j - 2)
    for j in range(6):
        w = 1.0
        for k in range(6):
            if k != j:
                w *= (t - x[k]) / (x[j] - x[k])
        wts[j] = w


@njit(refcount=False)
def _evaluate_at_velocity(geo, mode, out, work):
    """``evaluate`` with the body velocity work[0][ROW_VBODY], at the (t, heading) where ``forced_velocity``
    just left the shape and the geometry: only the velocity terms are new (the velocity is the manifold's)."""
    vec = work[0]
    for c_ in range(3):
        vec[ROW_QD, c_] = vec[ROW_VBODY, c_]
    for j in range(geo.shape[0] - 1):
        vec[ROW_QD, 3 + j] = vec[ROW_PHID, j]
    velocity_terms(geo, work)
    return mode_dynamics(geo, mode, out, work)


@njit(refcount=False)
def evaluate_mode(geo, gp, opt, t, y, mode, out, work):
    """The dynamics of ``mode`` at (t, y) as the drivers integrate it (``evaluate``'s outputs in ``out``).

    Any mode but a forced stick set: ``evaluate`` at the state's velocity. A forced stick set (three
    sticking wheels): on the constraint manifold - ``evaluate`` at the velocity V of Eq. 6 instead of
    the state's; within singular_tol of a singular crossing that admits it (``locate_crossing``), the
    limit, interpolated from six points outside the band. work[0][ROW_VBODY] gets the body velocity used.
    """
    vb = work[0][ROW_VBODY]
    if n_sticking(mode) != 3:
        vb[0], vb[1], vb[2] = y[3], y[4], y[5]
        return evaluate(geo, gp, t, y, mode, out, work)
    d = forced_velocity(geo, gp, t, y[2], mode, work, vb)
    if abs(d) >= opt[OPT_SINGULAR_TOL]:
        return _evaluate_at_velocity(geo, mode, out, work)
    ok, tc, delta = locate_crossing(geo, gp, opt, t, mode, work)
    if not ok:
        forced_velocity(geo, gp, t, y[2], mode, work, vb)
        return _evaluate_at_velocity(geo, mode, out, work)
    scr = work[5]
    wts, x, vacc, yk = scr[SCR_WTS], scr[SCR_NODES], scr[SCR_V], scr[SCR_Y]
    acc = scr[SCR_ACC:SCR_ACC + out.shape[0], :out.shape[1]]
    _lagrange6(tc, delta, t, wts, x)
    for c_ in range(3):
        vacc[c_] = 0.0
    for r in range(out.shape[0]):
        for c_ in range(out.shape[1]):
            acc[r, c_] = 0.0
    good = True
    for j in range(6):
        forced_velocity(geo, gp, x[j], y[2], mode, work, vb)
        for c_ in range(3):
            vacc[c_] += wts[j] * vb[c_]
        good = _evaluate_at_velocity(geo, mode, out, work) and good
        for r in range(out.shape[0]):
            for c_ in range(out.shape[1]):
                acc[r, c_] += wts[j] * out[r, c_]
    vb[0], vb[1], vb[2] = vacc[0], vacc[1], vacc[2]
    for c_ in range(3):
        yk[c_], yk[3 + c_] = y[c_], vacc[c_]
    terms(geo, gp, t, yk, work)  # leave the workspace at (t, y) like ``evaluate`` does
    vec = work[0]
    for c_ in range(3):
        vec[ROW_QDD, c_] = acc[0, c_]
    for r in range(out.shape[0]):
        for c_ in range(out.shape[1]):
            out[r, c_] = acc[r, c_]
    return good


@njit(refcount=False)
def manifold_velocity(geo, gp, opt, t, th, mode, work, V):
    """V of ``evaluate_mode`` alone for a forced stick set (the limit inside the singular band); returns
    False if it is not finite."""
    d = forced_velocity(geo, gp, t, th, mode, work, V)
    if abs(d) < opt[OPT_SINGULAR_TOL]:
        ok, tc, delta = locate_crossing(geo, gp, opt, t, mode, work)
        if ok:
            scr = work[5]
            wts, x, Vj = scr[SCR_WTS], scr[SCR_NODES], scr[SCR_V]
            _lagrange6(tc, delta, t, wts, x)
            a0, a1, a2 = 0.0, 0.0, 0.0
            for j in range(6):
                forced_velocity(geo, gp, x[j], th, mode, work, Vj)
                a0 += wts[j] * Vj[0]
                a1 += wts[j] * Vj[1]
                a2 += wts[j] * Vj[2]
            V[0], V[1], V[2] = a0, a1, a2
        else:
            forced_velocity(geo, gp, t, th, mode, work, V)
    return math.isfinite(V[0]) and math.isfinite(V[1]) and math.isfinite(V[2])


@njit
def velocity_jump(geo, gp, y0, y1):
    """max |qdot_b change| from y0 to y1, normalised (xdot, ydot by l omega, thetadot by omega)."""
    w = gp[0]
    lw = length_scale(geo) * w
    return max(abs(y1[3] - y0[3]) / lw, abs(y1[4] - y0[4]) / lw, abs(y1[5] - y0[5]) / w)


@njit(inline=True)
def rhs_mode(geo, gp, opt, t, y, mode, f, out, work):
    """ydot of ``mode`` as the drivers integrate it (``evaluate_mode``): (V, qddot_b) with V the body
    velocity used - the state's own, or for a forced stick set the manifold's. NaN where singular."""
    ok = evaluate_mode(geo, gp, opt, t, y, mode, out, work)
    vb = work[0][ROW_VBODY]
    return state_derivative(f, vb[0], vb[1], vb[2], out, ok)


@njit(inline=True)
def event_values(geo, mode, out, g):
    """Event functions (Eq. 18-19) from an evaluated ``out``: mu_i N_i - |lambda_i| for a sticking
    wheel (its force reaches the Coulomb bound), sgn_i v_i for a slipping one (its slip stops). With a
    LoadGeometry N_i is the axle load S_i(t) (out row 5 holds mu_i S_i), and g[N + i] = S_i / (m_i g)
    is one more event per axle: it unloads (the chain tips, outside the model; ``unloaded_axle``)."""
    N = geo.shape[0]
    ob = 3 * N + 1
    if has_load(geo):
        for i in range(N):
            g[i] = out[5, i] - abs(out[1, i]) if mode[i] == 0 else mode[i] * out[2, i]
            g[N + i] = out[6, i] / geo[i, ob + 2]
        return
    for i in range(N):
        g[i] = geo[i, ob] - abs(out[1, i]) if mode[i] == 0 else mode[i] * out[2, i]


@njit
def unloaded_axle(geo, out):
    """The first axle whose load in an evaluated ``out`` is down to UNLOAD_TOL m_i g (S_i <= 0: the chain
    tips over that side, outside the model), or -1; always -1 without a LoadGeometry."""
    if not has_load(geo):
        return -1
    N = geo.shape[0]
    for i in range(N):
        if not out[6, i] > UNLOAD_TOL * geo[i, 3 * N + 3]:
            return i
    return -1


@njit
def violation(geo, gp, opt, t, y, mode, rest, out, work):
    """How far ``mode`` is from Coulomb-consistent at (t, y): 0 when consistent (relative units).

    A sticking wheel's force must lie within its bound (slack force_tol); a wheel starting to slip
    from rest must accelerate along its slip, friction opposing it; a slipping wheel must move along
    its slip direction. Inf where the mode's system is singular or inadmissible. The mode's dynamics
    is ``evaluate_mode``'s (a forced stick set on its constraint manifold).
    """
    if not evaluate_mode(geo, gp, opt, t, y, mode, out, work):
        return math.inf
    N = geo.shape[0]
    ob = 3 * N + 1
    w = gp[0]
    l = length_scale(geo)  # noqa: E741
    scale_a = l * w * w
    bad = 0.0
    loaded = has_load(geo)
    for i in range(N):
        b = geo[i, ob]
        if loaded:
            b = out[5, i]  # mu_i S_i at this instant
            if not b > 0.0:
                return math.inf  # an unloaded axle: outside the model
        if mode[i] == 0:
            bad = max(bad, (abs(out[1, i]) - b * (1.0 + opt[OPT_FORCE_TOL])) / b)
        elif rest[i]:
            bad = max(bad, -mode[i] * out[3, i] / scale_a)
        else:
            bad = max(bad, -mode[i] * out[2, i] / (l * w))
    return bad


@njit(inline=True)
def length_scale(geo):
    """l: half-length of link 1 (the paper's side link), recovered from P (|P[1, 1]| = its half-length)."""
    return abs(geo[1, 1])


@njit
def project_to_sticking(geo, gp, t, y, mode, work, opt=None):
    """y with qdot_b moved M_bb-orthogonally (the least kinetic-energy change) so that every sticking
    wheel has v_i = 0 exactly: removes integration drift off the no-slip constraints.

    With ``opt`` given, a forced stick set (three sticking wheels) gets the manifold velocity of
    ``evaluate_mode`` - the same point where the rows are independent, and the crossing's limit at a
    singular shape, where the projection itself is ill-posed."""
    yo = y.copy()
    N = geo.shape[0]
    k = 0
    for i in range(N):
        if mode[i] == 0:
            k += 1
    if k == 0 or k > MAX_STICK:
        return yo
    if opt is not None and k == 3:
        V = np.empty(3)
        if manifold_velocity(geo, gp, opt, t, y[2], mode, work, V):
            yo[3], yo[4], yo[5] = V[0], V[1], V[2]
            return yo
    terms(geo, gp, t, y, work)
    _stick_correction(geo, mode, k, work)
    corr = work[5][SCR_RHS]
    yo[3] -= corr[0]
    yo[4] -= corr[1]
    yo[5] -= corr[2]
    return yo


@njit(refcount=False)
def _stick_correction(geo, mode, k, work):
    """``project_to_sticking``'s change of qdot_b into work[5][SCR_RHS]: M_bb^-1 W_S,b^T S^+ r, with r the
    sticking wheels' lateral velocities and S = W_S,b M_bb^-1 W_S,b^T (k x k, symmetric positive
    semidefinite). S^+ is the pseudo-inverse that numpy's lstsq applies (singular values below
    k eps of the largest dropped): S's eigen-decomposition by cyclic Jacobi rotations, its singular
    values being |eigenvalues|. Rank-deficient rows (a singular shape) get the least-norm correction."""
    vec, W, M, scr = work[0], work[2], work[3], work[5]
    N = geo.shape[0]
    Ws, MW, S, Q = scr[SCR_WS:SCR_WS + 3], scr[SCR_MW:SCR_MW + 3], scr[SCR_S:SCR_S + 3], scr[SCR_Q:SCR_Q + 3]
    res, eig, x = scr[SCR_RES], scr[SCR_EIG], scr[SCR_RHS]
    r = 0
    for i in range(N):
        if mode[i] == 0:
            v = 0.0
            for col in range(N + 2):
                v += W[i, col] * vec[ROW_QD, col]
            for c_ in range(3):
                Ws[r, c_] = W[i, c_]
            res[r] = v
            r += 1
    # MW[:, j] = M_bb^-1 W_S,b[j]^T (three 3 x 3 solves on the KKT scratch; M_bb is positive definite).
    K = work[4]
    for j in range(k):
        for a in range(3):
            for b in range(3):
                K[a, b] = M[a, b]
            K[a, 3] = Ws[j, a]
        gauss_solve(K, 3)
        for a in range(3):
            MW[a, j] = K[a, 3]
    for a in range(k):
        for b in range(k):
            acc = 0.0
            for c_ in range(3):
                acc += Ws[a, c_] * MW[c_, b]
            S[a, b] = acc
    for a in range(k):
        Q[a, a] = 1.0
        for b in range(a + 1, k):
            S[a, b] = S[b, a] = 0.5 * (S[a, b] + S[b, a])  # exactly symmetric for the rotations
            Q[a, b] = Q[b, a] = 0.0
    for _ in range(60):
        off, scale = 0.0, 0.0
        for a in range(k):
            scale += S[a, a] * S[a, a]
            for b in range(a + 1, k):
                off += S[a, b] * S[a, b]
        if off <= 1e-36 * scale:
            break
        for p in range(k):
            for q in range(p + 1, k):
                if S[p, q] == 0.0:
                    continue
                theta = (S[q, q] - S[p, p]) / (2.0 * S[p, q])
                tn = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                cs = 1.0 / math.sqrt(tn * tn + 1.0)
                sn = tn * cs
                for m in range(k):  # S <- S J
                    smp, smq = S[m, p], S[m, q]
                    S[m, p], S[m, q] = cs * smp - sn * smq, sn * smp + cs * smq
                for m in range(k):  # S <- J^T S
                    spm, sqm = S[p, m], S[q, m]
                    S[p, m], S[q, m] = cs * spm - sn * sqm, sn * spm + cs * sqm
                for m in range(k):  # Q <- Q J
                    qmp, qmq = Q[m, p], Q[m, q]
                    Q[m, p], Q[m, q] = cs * qmp - sn * qmq, sn * qmp + cs * qmq
    big = 0.0
    for a in range(k):
        eig[a] = abs(S[a, a])
        big = max(big, eig[a])
    cut = 2.220446049250313e-16 * k * big  # numpy's lstsq rcond=None: max(M, N) eps
    for a in range(3):
        x[a] = 0.0
    for a in range(k):
        if eig[a] > cut:
            qr = 0.0
            for b in range(k):
                qr += Q[b, a] * res[b]
            coef = qr / S[a, a]  # the signed eigenvalue: S^+ = Q diag(1 / lambda) Q^T
            for b in range(k):  # correction = MW Q_a coef
                for c_ in range(3):
                    x[c_] += MW[c_, b] * Q[b, a] * coef



@njit
def rk4_lookahead(geo, gp, mode, t, y, dt, out, work, opt=None):
    """Two classical RK4 steps over dt in ``mode``: the look-ahead of mode selection (with ``opt``, the
    mode's dynamics as the drivers integrate it: ``rhs_mode``)."""
    h = dt / 2
    k1, k2, k3, k4 = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    yy = y.copy()
    for _ in range(2):
        if opt is None:
            rhs(geo, gp, t, yy, mode, k1, out, work)
            rhs(geo, gp, t + h / 2, yy + h / 2 * k1, mode, k2, out, work)
            rhs(geo, gp, t + h / 2, yy + h / 2 * k2, mode, k3, out, work)
            rhs(geo, gp, t + h, yy + h * k3, mode, k4, out, work)
        else:
            rhs_mode(geo, gp, opt, t, yy, mode, k1, out, work)
            rhs_mode(geo, gp, opt, t + h / 2, yy + h / 2 * k1, mode, k2, out, work)
            rhs_mode(geo, gp, opt, t + h / 2, yy + h / 2 * k2, mode, k3, out, work)
            rhs_mode(geo, gp, opt, t + h, yy + h * k3, mode, k4, out, work)
        yy = yy + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
    return yy


@njit
def select_mode(geo, gp, opt, t, y, prev, out, work, scale):
    """The least-violating Coulomb-consistent mode at (t, y) and its violation (Section 4 rules).

    Wheels moving laterally keep slipping against their velocity. Each wheel at rest
    (|v_i| < rest_tol l omega) may stick, or slip either way: all 3^k combinations with an admissible
    stick set (at most MAX_STICK sticking wheels) are checked at t and, when nearly consistent, after
    a look-ahead of lookahead * scale * T with the candidate's own dynamics. The least-violating one
    is taken; ties go to more sticking wheels, then to the previous mode. prev[0] == NO_MODE: none.
    A forced stick set (three sticking wheels) whose manifold velocity differs from the state's by more
    than jump_tol is skipped: friction has no impulses here (constant normal forces), so it cannot be
    entered - at a singular crossing the wheels are all at rest off the manifold too.
    Candidates run in itertools.product((0, 1, -1), repeat=k) order (last rest wheel fastest).
    """
    N = geo.shape[0]
    has_prev = prev[0] != NO_MODE
    m0 = np.zeros(N, np.int64)
    if has_prev:
        m0[:] = prev
    evaluate(geo, gp, t, y, m0, out, work)
    w = gp[0]
    l = length_scale(geo)  # noqa: E741
    rest = np.zeros(N, np.bool_)
    forced = np.zeros(N, np.int64)
    idx = np.empty(N, np.int64)
    k = 0
    for i in range(N):
        vi = out[2, i]
        if abs(vi) < opt[OPT_REST_TOL] * l * w:
            rest[i] = True
            idx[k] = i
            k += 1
        else:
            forced[i] = 1 if vi >= 0 else -1
    delta = opt[OPT_LOOKAHEAD] * scale * 2.0 * math.pi / w
    vals = (0, 1, -1)
    best_bad, best_nstick, best_diff = math.inf, 0, True
    best = forced.copy()
    found = False
    cand = np.empty(N, np.int64)
    for code in range(3 ** k):
        cand[:] = forced
        rem = code
        for j in range(k - 1, -1, -1):
            cand[idx[j]] = vals[rem % 3]
            rem //= 3
        nstick = 0
        diff = not has_prev
        for i in range(N):
            if cand[i] == 0:
                nstick += 1
            if has_prev and cand[i] != prev[i]:
                diff = True
        if nstick > MAX_STICK:
            continue  # inadmissible stick set (module docstring)
        y0 = project_to_sticking(geo, gp, t, y, cand, work, opt)
        if nstick == 3 and velocity_jump(geo, gp, y, y0) > opt[OPT_JUMP_TOL]:
            continue  # a forced stick set off its manifold: it would need an impulse (docs: the circle gait)
        bad = violation(geo, gp, opt, t, y0, cand, rest, out, work)
        if bad < opt[OPT_LOOKAHEAD_GATE]:
            y1 = rk4_lookahead(geo, gp, cand, t, y0, delta, out, work, opt)
            bad = max(bad, violation(geo, gp, opt, t + delta, y1, cand, rest, out, work))
        bad = max(bad, 0.0)
        better = (not found or bad < best_bad or (bad == best_bad and (nstick > best_nstick or (
            nstick == best_nstick and (not diff) and best_diff))))
        if better:
            found = True
            best_bad, best_nstick, best_diff = bad, nstick, diff
            best[:] = cand
    return best, best_bad


@njit
def start_mode(geo, gp, opt, t, y, mode0, out, work):
    """(mode, violation) to start a run in: mode0 if it is Coulomb-consistent at (t, y) (wheels at rest
    judged as starting to slip), else - or when mode0[0] == NO_MODE - the one select_mode chooses.

    A given mode can be stale where a wheel comes to rest exactly at the start (a Poincare section
    through an instant where several wheels are at rest, as symmetric gaits of longer chains have).
    """
    N = geo.shape[0]
    if mode0[0] != NO_MODE:
        evaluate(geo, gp, t, y, mode0, out, work)
        l = length_scale(geo)  # noqa: E741
        rest = np.zeros(N, np.bool_)
        for i in range(N):
            rest[i] = abs(out[2, i]) < opt[OPT_REST_TOL] * l * gp[0]
        y0 = project_to_sticking(geo, gp, t, y, mode0, work, opt)
        bad = violation(geo, gp, opt, t, y0, mode0, rest, out, work)
        if n_sticking(mode0) == 3 and velocity_jump(geo, gp, y, y0) > opt[OPT_JUMP_TOL]:
            bad = math.inf
        if bad <= opt[OPT_CONSISTENCY]:
            return mode0.copy(), max(bad, 0.0)
    return select_mode(geo, gp, opt, t, y, mode0, out, work, 1.0)


@njit
def consistent(opt, bad):
    """Whether a selected mode's violation is within consistency_tol."""
    return bad <= opt[OPT_CONSISTENCY]


@njit
def sample_outputs(geo, gp, t, y, modes, lam, v, tau, normal, work, opt=None):
    """Lambda, v, tau and the normal loads N_i at recorded samples (rows of ``evaluate``, or with ``opt``
    of ``evaluate_mode``: the dynamics the drivers integrated); NaN where a mode is singular."""
    N = geo.shape[0]
    out = np.empty((7, max(N, 3)))
    for s in range(len(t)):
        if opt is None:
            ok = evaluate(geo, gp, t[s], y[s], modes[s], out, work)
        else:
            ok = evaluate_mode(geo, gp, opt, t[s], y[s], modes[s], out, work)
        for i in range(N):
            lam[s, i] = out[1, i] if ok else math.nan
            v[s, i] = out[2, i]
            normal[s, i] = out[6, i] if ok else math.nan
        for j in range(N - 1):
            tau[s, j] = out[4, j] if ok else math.nan


def terms_at(robot, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(M, B, W, Wdot qdot) of ``robot`` at any (q, qdot) (``chain_terms``, called from Python)."""
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    n = robot.n_links + 2
    if q.shape != (n,) or qd.shape != (n,):
        raise ValueError(f"q and qdot must have {n} entries for {robot.n_links} links, got {q.shape}, {qd.shape}")
    geo, work = _terms_workspace(robot, q, qd)
    vec = work[0]
    return work[3].copy(), vec[ROW_B, :n].copy(), work[2].copy(), vec[ROW_WDQ, :n - 2].copy()


def _terms_workspace(robot, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, tuple]:
    """(geo, workspace) with ``chain_terms`` evaluated at (q, qdot): the Python entry to the compiled terms."""
    n = robot.n_links + 2
    geo = pack_chain(robot)
    work = make_work(geo)
    vec = work[0]
    vec[ROW_PHI, :n - 3] = q[3:]
    vec[ROW_QD, :n] = qd
    chain_terms(geo, q[2], work)
    return geo, work


def output_buffer(geo) -> np.ndarray:
    """The ``out`` array of ``evaluate`` for this chain."""
    return np.zeros((7, max(geo.shape[0], 3)))


def axle_loads(robot, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """The normal loads N_i at any (q, qdot, qddot) of ``robot`` (``load_split``, called from Python):
    each axle's total S_i with a LoadGeometry, m_i g without one (the paper's Section 4)."""
    q, qd, qdd = (np.asarray(a, dtype=float) for a in (q, qd, qdd))
    n = robot.n_links + 2
    if q.shape != (n,) or qd.shape != (n,) or qdd.shape != (n,):
        raise ValueError(f"q, qdot and qddot must have {n} entries for {robot.n_links} links, got {q.shape}, "
                         f"{qd.shape}, {qdd.shape}")
    if robot.load is None:
        return robot.normal_forces.copy()
    geo, work = _terms_workspace(robot, q, qd)
    vec = work[0]
    load_split(geo, np.ascontiguousarray(qdd[3:]), work)
    N = robot.n_links
    return vec[ROW_S0, :N] + vec[ROW_D:ROW_D + 3, :N].T @ qdd[:3]
