"""A Python handle on the shared physics (analytic.physics) for one robot and gait.

``BodyDynamics(robot, gait)`` packs the chain and the gait once and keeps a workspace, so that the
reference driver, the Poincare section code and the tests can ask for the body dynamics of a mode
at (t, y) with Python tuples and get fresh numpy arrays back. No physics here: every number comes
from analytic.physics, the same functions the compiled driver runs.
"""

from __future__ import annotations

import numpy as np

from analytic import physics
from analytic.robot import Robot


class BodyDynamics:
    """Body accelerations, wheel forces and slip velocities of a chain under a prescribed gait."""

    def __init__(self, robot: Robot, gait) -> None:
        if gait.n_joints != robot.n_links - 1:
            raise ValueError(f"the gait drives {gait.n_joints} joints but the robot has {robot.n_links} links "
                             f"({robot.n_links - 1} joints)")
        self.robot = robot
        self.gait = gait
        self.n_links = robot.n_links
        self.geo = physics.pack_chain(robot)
        self.gp = physics.pack_gait(gait)
        self.work = physics.make_work(self.geo)
        self.out = physics.output_buffer(self.geo)
        self._modes: dict[tuple, np.ndarray] = {}

    def mode_array(self, mode: tuple[int, ...]) -> np.ndarray:
        arr = self._modes.get(mode)
        if arr is None:
            if len(mode) != self.n_links:
                raise ValueError(f"mode {mode} has {len(mode)} wheel states for {self.n_links} wheels")
            arr = self._modes[mode] = np.array(mode, dtype=np.int64)
        return arr

    def evaluate(self, t: float, y: np.ndarray, mode: tuple[int, ...]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(qddot_b, Lambda, v, vdot) at time t, state y = (x, y, theta, xdot, ydot, thetadot), in ``mode``
        (physics.evaluate); NaN accelerations and forces where the mode's system is singular."""
        out, N = self.out, self.n_links
        ok = physics.evaluate(self.geo, self.gp, float(t), np.asarray(y, dtype=float), self.mode_array(mode),
                              out, self.work)
        qdd = out[0, :3].copy() if ok else np.full(3, np.nan)
        lam = out[1, :N].copy() if ok else np.full(N, np.nan)
        return qdd, lam, out[2, :N].copy(), out[3, :N].copy()

    def joint_torques(self, t: float, y: np.ndarray, mode: tuple[int, ...]) -> np.ndarray:
        """tau (N - 1) that the joints apply in ``mode`` at (t, y) (Eq. 14, shape rows)."""
        self.evaluate(t, y, mode)
        return self.out[4, :self.n_links - 1].copy()

    def constraint_rows(self, t: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(W_b, W_s qdot_s, M_bb) at (t, y): the wheels' rows on the body velocity, the shape's part of
        v, and the body block of M (what the Poincare section and the projection need)."""
        physics.terms(self.geo, self.gp, float(t), np.asarray(y, dtype=float), self.work)
        vec, W, M = self.work[0], self.work[2], self.work[3]
        N = self.n_links
        wsqd = W[:, 3:] @ vec[physics.ROW_PHID, :N - 1]
        return W[:, :3].copy(), wsqd, M[:3, :3].copy()
