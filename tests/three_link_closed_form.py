"""Test oracle: the three-link closed-form body dynamics as it was before the N-link rewrite.

This is ``BodyDynamics.evaluate`` / ``constraint_rows`` of analytic/body_dynamics.py at commit 7541276
(``git show 7541276:analytic/body_dynamics.py``), copied verbatim except for the class name. It is the
paper's three-link model (Eq. 1-4, 13-16, 20) written out in scalars for the 3 body unknowns, with
link 1 heading theta - phi1 and link 2 theta + phi2, wheels at the link centres and uniform-rod
inertias. It is NOT used by the package: tests/test_physics_chain.py compares the new N-link
physics (analytic.physics, derived from the kinetic energy) against it in all 27 stick-slip modes.
Do not "fix" it to match the new code: its value is that it was written independently.
"""

from __future__ import annotations

import math

import numpy as np

from analytic.gaits import Gait
from analytic.robot import RobotParams


class ThreeLinkClosedForm:
    """The old BodyDynamics (commit 7541276), unchanged but for its name: body accelerations, wheel
    forces and slip velocities of the three-link robot under a prescribed gait (Eq. 9), in scalars."""

    def __init__(self, robot: RobotParams, gait: Gait) -> None:
        self.robot = robot
        self.gait = gait
        self._h, self._l = robot.h, robot.l
        self._m = (robot.m0, robot.m1, robot.m2)
        self._inertia_sum = float(robot.inertias.sum())
        self._bounds = robot.friction_bounds

    def evaluate(self, t: float, y: np.ndarray, mode: tuple[int, int, int]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(qddot_b, Lambda, v, vdot) at time t, state y = (x, y, theta, xdot, ydot, thetadot), in ``mode``.

        vdot_i = w_i . qddot + wdot_i . qdot is the slip acceleration of wheel i (zero when it sticks).
        """
        h, l = self._h, self._l  # noqa: E741
        m0, m1, m2 = self._m
        p1, p2, p1d, p2d, p1dd, p2dd = self.gait.shape_scalars(t)
        th, xd, yd, thd = y[2], y[3], y[4], y[5]
        s0, c0 = math.sin(th), math.cos(th)
        a1, a2 = th - p1, th + p2
        s1, c1, s2, c2 = math.sin(a1), math.cos(a1), math.sin(a2), math.cos(a2)
        sp1, sp2, cp1, cp2 = math.sin(p1), math.sin(p2), math.cos(p1), math.cos(p2)
        psi1d, psi2d = thd - p1d, thd + p2d
        # Link-centre Jacobian columns (Eq. 1): d r1/d theta, d r1/d phi1, d r2/d theta, d r2/d phi2.
        j1tx, j1ty = -h * s0 - l * s1, h * c0 + l * c1
        j1px, j1py = l * s1, -l * c1
        j2tx, j2ty = h * s0 + l * s2, -h * c0 - l * c2
        j2px, j2py = l * s2, -l * c2
        # Centripetal accelerations of the link centres.
        thd2 = thd * thd
        acc1x, acc1y = -h * thd2 * c0 - l * psi1d * psi1d * c1, -h * thd2 * s0 - l * psi1d * psi1d * s1
        acc2x, acc2y = h * thd2 * c0 + l * psi2d * psi2d * c2, h * thd2 * s0 + l * psi2d * psi2d * s2
        mt = m0 + m1 + m2
        mxt = m1 * j1tx + m2 * j2tx
        myt = m1 * j1ty + m2 * j2ty
        mtt = self._inertia_sum + m1 * (j1tx * j1tx + j1ty * j1ty) + m2 * (j2tx * j2tx + j2ty * j2ty)
        inertia1 = self.robot.m1 * l * l / 3.0
        inertia2 = self.robot.m2 * l * l / 3.0
        # f = -M_bs qddot_s - B_b
        fx = -(m1 * j1px * p1dd + m2 * j2px * p2dd) - (m1 * acc1x + m2 * acc2x)
        fy = -(m1 * j1py * p1dd + m2 * j2py * p2dd) - (m1 * acc1y + m2 * acc2y)
        ft = (-((m1 * (j1tx * j1px + j1ty * j1py) - inertia1) * p1dd
                + (m2 * (j2tx * j2px + j2ty * j2py) + inertia2) * p2dd)
              - (m1 * (j1tx * acc1x + j1ty * acc1y) + m2 * (j2tx * acc2x + j2ty * acc2y)))
        # Constraint rows (Eq. 4) and the velocity part of their derivative (Eq. 15).
        wb = np.array([[-s0, c0, 0.0], [-s1, c1, h * cp1 + l], [-s2, c2, -h * cp2 - l]])
        ws_qdd = np.array([0.0, -l * p1dd, -l * p2dd])
        ws_qd = np.array([0.0, -l * p1d, -l * p2d])
        wdq = np.array([
            -thd * (c0 * xd + s0 * yd),
            -psi1d * (c1 * xd + s1 * yd - h * thd * sp1) - h * thd2 * sp1,
            -psi2d * (c2 * xd + s2 * yd - h * thd * sp2) - h * thd2 * sp2,
        ])
        qdb = np.array([xd, yd, thd])
        v = wb @ qdb + ws_qd
        Mbb = np.array([[mt, 0.0, mxt], [0.0, mt, myt], [mxt, myt, mtt]])
        rhs = np.array([fx, fy, ft])
        lam = np.zeros(3)
        stick = [i for i in range(3) if mode[i] == 0]
        for i in range(3):
            if mode[i] != 0:
                lam[i] = -self._bounds[i] * mode[i]
        rhs = rhs + wb.T @ lam
        k = len(stick)
        if k == 0:
            qdd = np.linalg.solve(Mbb, rhs)
        else:
            K = np.zeros((3 + k, 3 + k))
            K[:3, :3] = Mbb
            ws = wb[stick]
            K[:3, 3:] = -ws.T
            K[3:, :3] = ws
            r = np.concatenate([rhs, -ws_qdd[stick] - wdq[stick]])
            z = np.linalg.solve(K, r)
            qdd = z[:3]
            lam[stick] = z[3:]
        vdot = wb @ qdd + ws_qdd + wdq
        return qdd, lam, v, vdot

    def constraint_rows(self, t: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(W_b, W_s qdot_s, M_bb) at (t, y): what velocity projection onto sticking constraints needs."""
        h, l = self._h, self._l  # noqa: E741
        p1, p2, p1d, p2d, *_ = self.gait.shape_scalars(t)
        th = y[2]
        s0, c0 = math.sin(th), math.cos(th)
        s1, c1, s2, c2 = math.sin(th - p1), math.cos(th - p1), math.sin(th + p2), math.cos(th + p2)
        wb = np.array([[-s0, c0, 0.0], [-s1, c1, h * math.cos(p1) + l], [-s2, c2, -h * math.cos(p2) - l]])
        m0, m1, m2 = self._m
        j1tx, j1ty = -h * s0 - l * s1, h * c0 + l * c1
        j2tx, j2ty = h * s0 + l * s2, -h * c0 - l * c2
        mt = m0 + m1 + m2
        mxt, myt = m1 * j1tx + m2 * j2tx, m1 * j1ty + m2 * j2ty
        mtt = self._inertia_sum + m1 * (j1tx**2 + j1ty**2) + m2 * (j2tx**2 + j2ty**2)
        Mbb = np.array([[mt, 0.0, mxt], [0.0, mt, myt], [mxt, myt, mtt]])
        return wb, np.array([0.0, -l * p1d, -l * p2d]), Mbb
