"""Run a gait on the MuJoCo snake (N links) and record it as an analytic.trajectory.Trajectory.

The shape q_s(t) of Eq. 9 is open-loop (the servos track it), so a whole stretch of controls is
known in advance and stepped in C by ``mujoco.rollout``; recording and post-processing are
vectorised numpy. Every physics step is recorded. The timestep is dt = T / n (n integer), so the
samples t = kT of period boundaries are exact.

Quantities recorded, in the paper's coordinates and sign conventions (Section 2, Eq. 1-4):
  q = (x, y, theta, phi_1 .. phi_{N-1}) and qd: the joints' qpos/qvel (the model maps them 1:1).
  lam_i = F_i . u_i: the ground's horizontal force on wheel i (contact sensor, world frame)
          projected on the lateral direction u_i of Eq. 2.
  v_i = w_i(q) . qd (Eq. 3): the lateral velocity of wheel i.
  slipping_i: motion above the common floor, |v_i| > COMMON_SLIP_FLOOR l omega (``slip_percent_common``).
  friction_at_bound_i: the friction force has reached the Coulomb cone (see :func:`slip_flags`): MuJoCo's
          force count, ``slip_percent_force``.
The result's slip % is analytic.slip_estimate's, from both signals (docs/design.md, "Slip %: one meaning").
  tau = (tau_1 .. tau_{N-1}): the servos' total joint torques (Eq. 13) applied over each step.
  normal: N_i, the ground's vertical force on wheel i (m_i g up to solver noise on the ideal model).
On a prototype (SimOptions.prototype, snake_mj.mujoco_engine.prototype) with wheel pairs, lam_i, N_i and
the slip flag are those of the axle's total force; on a free chain, (x, y) is link 0's centre projected
on the ground and theta the heading of its axis projected on the ground, unwrapped (continuous).
Sensor values of step k are evaluated at the state of t_k (before the step), so sample k's force
and slip flag hold on [t_k, t_k+1), the Trajectory convention. The torque of step k is the servo law
at the end-of-step state, where the discrete integrator applies it (:meth:`Runner.servo_torques`);
the model's tau sensors read it at the start state against the next target, off by kp phidot dt.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np
from mujoco import rollout

from analytic.gaits import AnyGait, FourierGait, Gait
from analytic.kinematics import initial_body_velocity, lateral_directions, lateral_velocities
from analytic.metrics import COMMON_SLIP_FLOOR, cycle_metrics, force_percent, normal_force_ratio
from analytic.robot import Robot, as_chain
from analytic.slip_estimate import trajectory_slip
from analytic.trajectory import CycleMetrics, PeriodicResult, Trajectory
from analytic.validation import require_positive
from snake_mj.mujoco_engine.model import ModelOptions, steps_per_period
from snake_mj.mujoco_engine.prototype import (
    ModelLayout,
    PrototypeOptions,
    build_prototype_model,
    max_servo_bandwidth,
    yaw_and_rate,
)

#: The MuJoCo state a runner records and restarts from (time, qpos, qvel, act, ...: full physics).
RECORDED_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS
#: One period is stepped and recorded in one rollout; ~200 B per recorded step.
MAX_STEPS_PER_PERIOD = 2_000_000
#: A free chain's wheel out of contact is lifted off (tip-over) once its lowest point is this far above the
#: floor [m], about 10 x the free chain's rest penetration (~1.1e-5 m); closer, it is a hop of the compliant contact
#: (counted in Trajectory.info["wheel_hops"]), e.g. for one step after a stick-slip switch.
LIFTOFF_CLEARANCE = 1e-4
#: MuJoCo warnings that mean the simulation left its valid range (MuJoCo then resets or patches the state and
#: steps on): a point that raises one is a failed point with the reason, never a result (issue 19).
UNSTABLE_WARNINGS = ("mjWARN_INERTIA", "mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC")
#: MuJoCo's own warning texts kept per runner (the rest are counted): they go into a failed point's reason.
MAX_MESSAGES = 5


class MujocoInstabilityError(RuntimeError):
    """The MuJoCo simulation left its valid range (NaN or inf, a singular inertia, MuJoCo's unstable-state
    warnings): no result can be read off it."""


class GaitNotFollowedError(RuntimeError):
    """The servos did not follow the gait (a joint missed it by its whole swing, :data:`SHAPE_ERROR_LIMIT`): the run
    is not of the gait asked for, so no result of that gait can be read off it."""


#: A run whose joints miss the gait by this fraction of its largest half-swing (max over joints of (max - min) / 2)
#: has servos that do not follow it, e.g. a torque limit far below the gait's torques (issue 19: --servo-torque-limit
#: 1e-12 ran its 200 periods and reported a motion; it now misses by 5.1 swings in its first period). A finite servo
#: lags by design, a result the assumption ladder measures: the whole prototype (30 rad/s, 0.18 N m) misses by 0.02 rad
#: at omega = 10 (0.06 of the shifted circle's 0.31 rad half-swing), the ideal model's stiff servo by 1.4e-6 rad.
SHAPE_ERROR_LIMIT = 1.0


def half_swing(gait: AnyGait) -> float:
    """The gait's largest half-swing [rad]: max over joints of (max - min) / 2 over a period."""
    phi = np.asarray(gait.shape(np.linspace(0.0, gait.period, 257))[0])
    return float(np.max(phi.max(axis=1) - phi.min(axis=1))) / 2.0


def shape_error(traj: Trajectory, gait: AnyGait, swing: float | None = None) -> tuple[float, float]:
    """(max_j max_t |phi_j(t) - phi_j,gait(t)| [rad] over ``traj``, that over the gait's largest half-swing
    (``swing``, default :func:`half_swing`); nan for a gait that does not move)."""
    err = float(np.max(np.abs(traj.q[:, 3:] - np.asarray(gait.shape(traj.t)[0]).T)))
    swing = half_swing(gait) if swing is None else swing
    return err, (err / swing if swing > 0.0 else math.nan)


@contextmanager
def mujoco_messages(sink: list[str]) -> Iterator[None]:
    """MuJoCo's warning texts (mju_warning: "Inertia matrix is too close to singular", ...) collected into ``sink``
    (the first MAX_MESSAGES; the count in ``sink``'s last place) instead of printed: a diverging model printed
    thousands of lines into stdout, the JSON's stream, and lost them in the noise."""
    old = mujoco.get_mju_user_warning()
    seen = [0]

    def keep(msg: str) -> None:
        seen[0] += 1
        if len(sink) < MAX_MESSAGES:
            sink.append(" ".join(str(msg).split()))

    mujoco.set_mju_user_warning(keep)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(old)
        if seen[0] > MAX_MESSAGES:
            sink.append(f"... {seen[0] - MAX_MESSAGES} more")


#: Fewest steps of dt_max one gait period must span: below that the step does not resolve the gait
#: (and the servos' implicit update turns unstable: NaN accelerations at omega = 1e6).
MIN_STEPS_PER_PERIOD = 20


def max_resolved_omega(dt_max: float = 2e-4) -> float:
    """Highest gait frequency [rad/s] whose period spans MIN_STEPS_PER_PERIOD steps of ``dt_max``."""
    return 2.0 * math.pi / (MIN_STEPS_PER_PERIOD * dt_max)


def check_resolved(omega: float, dt_max: float = 2e-4) -> None:
    """ValueError (naming the limit in rad/s) when the MuJoCo step cannot resolve a gait at ``omega``."""
    limit = max_resolved_omega(dt_max)
    if omega > limit:
        raise ValueError(f"omega = {omega:g} rad/s is beyond what the MuJoCo step resolves: a period must span "
                         f"at least {MIN_STEPS_PER_PERIOD} steps of dt_max = {dt_max:g} s, i.e. omega <= "
                         f"{limit:.0f} rad/s")


@dataclass(frozen=True)
class SimOptions:
    """Settings of the MuJoCo runner.

    dt_max: largest physics timestep [s]; the actual dt = T / ceil(T / dt_max).
    slip_eps: a wheel's friction is "at the bound" (the force count, ``slip_percent_force``) while it is within a
        fraction slip_eps of the Coulomb bound, |F_t,i| >= (1 - slip_eps) mu_i N_i (N_i the measured normal
        force). Slip % itself is motion (MOVING_FLOOR).
    settle_steps: steps of the static initial pose used to find the contacts' rest penetration.
    model: solver/contact overrides passed to build_model.
    prototype: which of the paper's idealisations the model keeps (default: all, today's model).
    """

    dt_max: float = 2e-4
    slip_eps: float = 1e-3
    settle_steps: int = 400
    model: ModelOptions | None = None
    prototype: PrototypeOptions = PrototypeOptions()

    def __post_init__(self) -> None:
        require_positive("dt_max", self.dt_max)
        check_recording(self.slip_eps, self.settle_steps)
        if not isinstance(self.prototype, PrototypeOptions):
            raise ValueError(f"prototype must be a PrototypeOptions, got {type(self.prototype).__name__}")
        p = self.prototype
        # PrototypeOptions checks its torque-limited servo against the command's step, SERVO_STEP; a longer dt_max
        # given here resolves less (issue 19: the bound assumed 2e-4 s whatever the runner's step)
        if p.servo_torque_limit is not None and p.servo_bandwidth >= max_servo_bandwidth(self.dt_max):
            raise ValueError(f"servo_bandwidth {p.servo_bandwidth:g} rad/s with a servo torque limit is more than "
                             f"dt_max = {self.dt_max:g} s resolves (a clamped step takes the servo explicitly): the "
                             f"largest is {math.floor(max_servo_bandwidth(self.dt_max)):d} rad/s at this step, or "
                             f"shorten dt_max below {max_servo_bandwidth(1.0) / p.servo_bandwidth:.3g} s")


def check_recording(slip_eps: float, settle_steps: int) -> None:
    """ValueError unless 0 < slip_eps < 1 and settle_steps is an integer >= 0 (every MuJoCo runner's settings)."""
    if not (0.0 < slip_eps < 1.0):
        raise ValueError(f"slip_eps must be in (0, 1), got {slip_eps!r}")
    if not isinstance(settle_steps, int) or settle_steps < 0:
        raise ValueError(f"settle_steps must be an integer >= 0, got {settle_steps!r}")


def slip_flags(friction: np.ndarray, normal: np.ndarray, mus: np.ndarray, eps: float) -> np.ndarray:
    """Coulomb slip rule: |F_t,i| >= (1 - eps) mu_i N_i (Eq. 18-19 with a relative slack eps).

    A sticking wheel's force lies strictly inside the cone; a sliding one's sits on it (up to the
    solver's tolerance). friction: (S, N) tangential force magnitudes, normal: (S, N), N wheels.
    """
    return friction >= (1.0 - eps) * mus[None, :] * normal


@dataclass
class _Raw:
    """Per-sample arrays of one stretch: samples at steps k0 .. k0 + n (both ends included).

    S samples, N links, W wheels (W = N, or 2 N with wheel pairs)."""

    k: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    force: np.ndarray       # (S, W, 3) world-frame ground force on each wheel
    found: np.ndarray       # (S, W) number of matched contacts per wheel
    tau: np.ndarray         # (S, N - 1)
    lift: np.ndarray        # (S, N) vertical slide positions ((S, 0) on a free chain)
    clearance: np.ndarray   # (S, W) height of a wheel's lowest point where it has no contact, else 0


@dataclass
class Runner:
    """One compiled model, its data and the rollout bookkeeping for one (robot, gait) pair."""

    robot: Robot
    gait: AnyGait
    options: SimOptions = field(default_factory=SimOptions)

    def __post_init__(self) -> None:
        n_links = as_chain(self.robot).n_links  # TypeError for anything but RobotParams / ChainParams
        if not isinstance(self.gait, (Gait, FourierGait)):
            raise TypeError(f"gait must be a Gait or FourierGait, got {type(self.gait).__name__}")
        if self.gait.n_joints != n_links - 1:
            raise ValueError(f"the gait drives {self.gait.n_joints} joints but the robot has {n_links} links "
                             f"({n_links - 1} joints)")
        check_resolved(self.gait.omega, self.options.dt_max)
        self.model = build_prototype_model(self.robot, self.options.prototype, self.options.model)
        self.n = steps_per_period(self.gait.period, self.options.dt_max)
        if self.n > MAX_STEPS_PER_PERIOD:
            raise ValueError(f"omega = {self.gait.omega:g} rad/s needs {self.n:,} MuJoCo steps per period at "
                             f"dt <= {self.options.dt_max:g} s (cap {MAX_STEPS_PER_PERIOD:,}, memory): raise omega")
        self.dt = self.gait.period / self.n
        self.model.opt.timestep = self.dt
        self.data = mujoco.MjData(self.model)
        self.ix = ModelLayout.of(self.model)
        self.nstate = mujoco.mj_stateSize(self.model, RECORDED_STATE)
        q = self.ix
        # Column slices of the full-physics state (time, qpos, qvel, ...).
        self._qpos = 1 + np.r_[q.q_qpos, q.phi_qpos]
        self._qvel = 1 + self.model.nq + np.r_[q.q_dof, q.phi_dof]
        self._lift = 1 + q.lift_qpos
        self._force = (q.force_adr[:, None] + np.arange(1, 4)[None, :])
        self._found = q.force_adr
        self._theta_end = 0.0  # a free chain's unwrapped heading at the end of the last stretch
        self.start_messages: list[str] = []  # MuJoCo's warnings while the initial state settled

    def coordinates(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q, qd) of full-physics state rows in the paper's coordinates (Section 2).

        Planar root: the joints' qpos/qvel. Free chain: x, y of link 0's frame origin (its centre) and
        xdot, ydot from MuJoCo's free-joint qvel[0:3] (world frame); theta, thetadot from the orientation and
        qvel[3:6] (body frame; prototype.yaw_and_rate), theta unwrapped continuously from the last stretch.
        """
        if not self.ix.free:
            return states[:, self._qpos], states[:, self._qvel]
        qpos = states[:, 1 + self.ix.root_qpos]
        qvel = states[:, 1 + self.model.nq + self.ix.root_dof]
        yaw, rate = yaw_and_rate(qpos[:, 3:], qvel[:, 3:])
        theta = np.unwrap(np.r_[self._theta_end, yaw])[1:]  # no 2 pi jumps, also across stretches
        q = np.column_stack([qpos[:, :2], theta, states[:, self._qpos]])
        qd = np.column_stack([qvel[:, :2], rate, states[:, self._qvel]])
        return q, qd

    # -- controls and initial state -------------------------------------------------------------

    def times(self, k: np.ndarray) -> np.ndarray:
        """t_k = k T / n: exact multiples of T at period boundaries."""
        return self.gait.period * (np.asarray(k, dtype=float) / self.n)

    def controls(self, k0: int, nstep: int) -> np.ndarray:
        """ctrl rows for steps k0 .. k0+nstep-1: (phi_i, phidot_i) of Eq. 9 at the time the servo acts.

        The discrete integrator evaluates the servo at the end-of-step state (implicit in position
        and velocity), so step k gets the gait at t_k+1; the other integrators use t_k.
        """
        lead = 1 if self.model.opt.integrator == mujoco.mjtIntegrator.mjINT_DISCRETE else 0
        qs, qds, _ = self.gait.shape(self.times(np.arange(k0, k0 + nstep) + lead))
        ctrl = np.zeros((nstep, self.model.nu))
        ctrl[:, self.ix.ctrl_pos] = qs.T
        ctrl[:, self.ix.ctrl_vel] = qds.T
        return ctrl

    def initial_state(self, body_velocity: np.ndarray | None = None, *, k0: int = 0,
                      servo_torque: np.ndarray | None = None) -> np.ndarray:
        """The paper's initial condition (Section 3) as a MuJoCo full-physics state at t = 0.

        q_b(0) = 0, the shape and its rate from the gait, qdot_b from the no-slip constraints
        (Eq. 6; other N: analytic.kinematics.initial_body_velocity) or ``body_velocity`` (xdot, ydot,
        thetadot: e.g. the hybrid model's periodic orbit at its section, :func:`hybrid_start`), wheels rolling without
        longitudinal slip, each link resting at its contact's static penetration (found by holding
        the initial pose still for settle_steps). A free chain keeps the settled height and tilt,
        its heading reset to theta = 0 and its centre to x = y = 0.

        k0: the state is that of step k0 (t = k0 T / n; negative: a lead-in before t = 0, :func:`orbit_start`).
        servo_torque: (N - 1,) the joint torques tau_j the servos deliver at t (e.g. the hybrid orbit's, Eq. 13):
            the shape is then the servos' discrete tracking state instead of the gait's exact phi_j, phidot_j:
            phidot_j = (phi_j(t) - phi_j(t - dt)) / dt (the integrator's velocity is the step's backward
            difference) and phi_j = phi_j(t) + e_j with kp e_j + kv (phidot_j - gait rate) = -tau_j (the servo law
            at the end-of-step state, :meth:`controls`), so the servos start on their own steady tracking.
        """
        m, d, ix = self.model, self.data, self.ix
        t0 = float(self.times(k0))
        qs, qds, _ = self.gait.shape(t0)
        mujoco.mj_resetData(m, d)
        d.qpos[ix.phi_qpos] = qs
        d.ctrl[ix.ctrl_pos] = qs
        with mujoco_messages(self.start_messages):  # a model that cannot stand still says so in the first run
            for _ in range(self.options.settle_steps):
                mujoco.mj_step(m, d)
        lift = d.qpos[ix.lift_qpos].copy()
        root = d.qpos[ix.root_qpos].copy()
        mujoco.mj_resetData(m, d)
        phi, phid = qs, qds
        if servo_torque is not None:
            phi, phid = self.servo_tracking(t0, np.asarray(servo_torque, dtype=float))
        d.qpos[ix.phi_qpos] = phi
        d.qpos[ix.lift_qpos] = lift
        d.qvel[ix.phi_dof] = phid
        qd_b = (initial_body_velocity(np.r_[0.0, 0.0, 0.0, qs], qds, self.robot) if body_velocity is None
                else np.asarray(body_velocity, dtype=float))
        if qd_b.shape != (3,) or not np.all(np.isfinite(qd_b)):
            raise ValueError(f"body_velocity must be three finite numbers (xdot, ydot, thetadot), got "
                             f"{body_velocity!r}")
        if ix.free:
            d.qpos[ix.root_qpos] = _level_root(root)
            d.qvel[ix.root_dof[:3]] = [qd_b[0], qd_b[1], 0.0]  # world frame
            omega = np.zeros(3)  # thetadot about the world vertical, in the body frame
            mujoco.mju_rotVecQuat(omega, np.array([0.0, 0.0, qd_b[2]]), _conjugate(d.qpos[ix.root_qpos[3:]]))
            d.qvel[ix.root_dof[3:]] = omega
        else:
            d.qvel[ix.q_dof] = qd_b
        mujoco.mj_forward(m, d)
        for k in range(len(ix.wheels)):
            # Rolling: wheel spin s = (v_centre . x_link) / r (axle along the link's local y).
            vel = np.zeros(6)
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, int(ix.wheel_body[k]), vel, 0)
            x_axis = d.xmat[ix.link_body[ix.wheel_link[k]]].reshape(3, 3)[:, 0]
            d.qvel[ix.spin_dof[k]] = vel[3:] @ x_axis / ix.wheel_radius[k]
        self._theta_end = 0.0
        d.time = t0
        mujoco.mj_forward(m, d)
        state = np.empty(self.nstate)
        mujoco.mj_getState(m, d, state, RECORDED_STATE)
        return state

    def servo_tracking(self, t: float, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(phi_j, phidot_j) of the servos tracking the gait at time t while delivering the torques ``tau``.

        The discrete integrator's phidot is the backward difference of phi over a step; the servo law at the
        end-of-step state, kp (phi_gait - phi) + kv (phidot_gait - phidot) = tau, gives the position error (the
        error's own rate, of order omega e, is left out)."""
        m, ix = self.model, self.ix
        if tau.shape != (ix.phi_dof.size,) or not np.all(np.isfinite(tau)):
            raise ValueError(f"servo_torque must be {ix.phi_dof.size} finite numbers, got {tau!r}")
        qs, qds, _ = self.gait.shape(t)
        qs_prev, _, _ = self.gait.shape(t - self.dt)
        phid = (np.asarray(qs) - np.asarray(qs_prev)) / self.dt
        kp, kv = m.actuator_gainprm[ix.ctrl_pos, 0], m.actuator_gainprm[ix.ctrl_vel, 0]
        return np.asarray(qs) - (tau + kv * (phid - np.asarray(qds))) / kp, phid

    # -- stepping -------------------------------------------------------------------------------

    def run(self, state: np.ndarray, warmstart: np.ndarray | None, k0: int, nstep: int
            ) -> tuple[_Raw, np.ndarray, np.ndarray]:
        """Step nstep steps from ``state`` at step index k0.

        Returns the samples at k0 .. k0+nstep, the end state and the end warm-start (pass both to
        the next call to continue exactly as one long rollout would).
        """
        ctrl = self.controls(k0, nstep)
        messages: list[str] = []
        with mujoco_messages(messages):
            st, sd = rollout.rollout(self.model, self.data, state[None, :], ctrl[None], nstep=nstep,
                                     initial_warmstart=None if warmstart is None else warmstart[None, :])
            return self.record(state, ctrl, st[0], sd[0], self.data.qacc_warmstart.copy(), k0, messages=messages)

    def record(self, state: np.ndarray, ctrl: np.ndarray, st: np.ndarray, sd: np.ndarray, ws: np.ndarray, k0: int,
               rollout_warnings: np.ndarray | None = None, messages: list[str] | None = None
               ) -> tuple[_Raw, np.ndarray, np.ndarray]:
        """The samples of a stepped stretch: what :meth:`run` returns, from the rollout's outputs.

        state: the start state; ctrl (nstep, nu) the controls the rollout applied; st, sd (nstep, .) the states
        after each step and the sensor values of each step, as mujoco.rollout returns them for one trajectory;
        ws: the warm start (qacc_warmstart) the rollout ended with. rollout_warnings: the rollout's warning
        counts (mjNWARNING,) where it ran on another MjData (snake_mj.mujoco_engine.batch); they replace this
        data's counters, as mujoco.rollout clears and counts them on the data it steps. Uses this runner's
        MjData for the end sample, so a stretch stepped elsewhere gives the same bits as :meth:`run`.
        MujocoInstabilityError where the stretch left MuJoCo's valid range (UNSTABLE_WARNINGS, or a state that is
        not finite); ``messages``: MuJoCo's warning texts of the stretch, for its reason.
        """
        m, d = self.model, self.data
        nstep = len(st)
        if rollout_warnings is not None:
            for i, count in enumerate(rollout_warnings):
                d.warning[i].number = int(count)
        self.check_stable(st, k0, messages or [])
        end = st[-1].copy()
        # The end sample's forces: forward dynamics at the end state with the rollout's warm start,
        # exactly what the next step will compute first.
        mujoco.mj_setState(m, d, end, RECORDED_STATE)
        d.qacc_warmstart[:] = ws
        d.ctrl[:] = self.controls(k0 + nstep, 1)[0]  # the next step's servo targets
        mujoco.mj_forward(m, d)
        states = np.vstack([state[None, :], st])
        sens = np.vstack([sd, d.sensordata[None, :]])
        # The end sample's torque needs the state after the next step: take that step as the next
        # rollout will (same warm start), then throw it away.
        next_ctrl = d.ctrl.copy()
        d.qacc_warmstart[:] = ws
        mujoco.mj_step(m, d)
        phi, phid = self._qpos[-self.ix.phi_qpos.size:], self._qvel[-self.ix.phi_dof.size:]
        after = np.vstack([st[:, phi], d.qpos[None, self.ix.phi_qpos]])
        after_d = np.vstack([st[:, phid], d.qvel[None, self.ix.phi_dof]])
        all_ctrl = np.vstack([ctrl, next_ctrl])
        tau = self.servo_torques(all_ctrl, after, after_d)
        if np.isfinite(self.ix.torque_limit).any():
            tau = self.clamp_torques(tau, self.servo_torques(all_ctrl, states[:, phi], states[:, phid]))
        q, qd = self.coordinates(states)
        self._theta_end = float(q[-1, 2])
        found = sens[:, self._found]
        raw = _Raw(
            k=np.arange(k0, k0 + nstep + 1), q=q, qd=qd,
            force=sens[:, self._force], found=found, tau=tau,
            lift=states[:, self._lift], clearance=self.clearance(states, found),
        )
        return raw, end, ws

    def clearance(self, states: np.ndarray, found: np.ndarray) -> np.ndarray:
        """(S, W): the height of each wheel's lowest point above the floor where it has no contact, else 0."""
        out = np.zeros(found.shape)
        off = np.argwhere(found < 1)
        if not len(off):
            return out
        m = self.model
        d = mujoco.MjData(m)
        for s in np.unique(off[:, 0]):
            mujoco.mj_setState(m, d, states[s], RECORDED_STATE)
            mujoco.mj_kinematics(m, d)
            for w in off[off[:, 0] == s, 1]:
                out[s, w] = d.xpos[self.ix.wheel_body[w], 2] - self.ix.wheel_radius[w]
        return out

    def servo_torques(self, ctrl: np.ndarray, phi: np.ndarray, phid: np.ndarray) -> np.ndarray:
        """tau_j of each servo pair: MuJoCo's affine law gain u + b0 + b1 phi_j + b2 phidot_j summed over
        joint j's position and velocity servo. ctrl (S, nu); phi, phid (S, N - 1) where it acts."""
        m, ix = self.model, self.ix
        tau = np.zeros_like(phi)
        for act in (ix.ctrl_pos, ix.ctrl_vel):
            b = m.actuator_biasprm[act]
            tau += m.actuator_gainprm[act, 0] * ctrl[:, act] + b[:, 0] + b[:, 1] * phi + b[:, 2] * phid
        return tau

    def clamp_torques(self, implicit: np.ndarray, start: np.ndarray) -> np.ndarray:
        """The torque a joint with a torque limit T (actfrcrange) gets over a step.

        MuJoCo clamps the servo law at the start-of-step state; a clamped joint then gets sgn T with no
        implicit servo terms, an unclamped one the implicit (end-of-step) law, which can pass T on the step
        that enters the limit (measured with mujoco 4.0.1: J dqdot / dt of a lone hinge equals this to 1e-15).
        implicit, start: the law at the end- and start-of-step state, (S, N - 1).
        """
        T = self.ix.torque_limit[None, :]
        return np.where(np.abs(start) >= T, np.clip(start, -T, T), implicit)

    def check_stable(self, st: np.ndarray, k0: int, messages: list[str]) -> None:
        """MujocoInstabilityError naming when and how, if the stepped states ``st`` (from step k0) are not all finite
        or MuJoCo counted one of UNSTABLE_WARNINGS on this data."""
        bad = {k: v for k, v in self.warnings().items() if k in UNSTABLE_WARNINGS}
        finite = np.isfinite(st).all(axis=1)
        if bad or not finite.all():
            where = (f"a non-finite state at t = {self.times(k0 + 1 + int(np.argmin(finite))):.6g} s"
                     if not finite.all() else f"within t = {self.times(k0):.6g} .. {self.times(k0 + len(st)):.6g} s")
            messages = self.start_messages + messages
            said = f"; MuJoCo: {' | '.join(messages[:MAX_MESSAGES + 1])}" if messages else ""
            raise MujocoInstabilityError(f"the MuJoCo simulation became unstable ({where}; warnings "
                                         f"{', '.join(f'{k} x{v}' for k, v in bad.items()) or 'none'}{said}): "
                                         f"no result; check the model options (a prototype knob far outside its "
                                         f"range, or a time step too long for its servo or contact)")

    def warnings(self) -> dict[str, int]:
        """MuJoCo warning counters of the data (non-zero ones only)."""
        out = {}
        for i, w in enumerate(self.data.warning):
            if w.number:
                out[mujoco.mjtWarning(i).name] = int(w.number)
        return out

    # -- recording ------------------------------------------------------------------------------

    def trajectory(self, raw: _Raw, slip_eps: float | None = None) -> Trajectory:
        """The Trajectory of a stretch of samples (paper's coordinates, Section 2)."""
        eps = self.options.slip_eps if slip_eps is None else slip_eps
        lost = raw.found < 1
        if self.ix.free:  # standing on its wheels: lost contact below LIFTOFF_CLEARANCE is a hop
            lost = raw.clearance > LIFTOFF_CLEARANCE
        if np.any(lost):
            s, w = np.argwhere(lost)[0]
            what = (f" ({1e3 * raw.clearance[s, w]:.3g} mm above the floor: the prototype tips over)"
                    if self.ix.free else "")
            raise RuntimeError(f"wheel {self.ix.wheels[w]} (link {self.ix.wheel_link[w]}) lost contact with the "
                               f"floor at t = {self.times(int(raw.k[s])):.6g} s{what}")
        force = raw.force
        if len(self.ix.wheels) != self.ix.n_links:  # wheel pairs: the axle's total force
            force = np.stack([force[:, self.ix.wheel_link == i].sum(axis=1) for i in range(self.ix.n_links)], axis=1)
        u = lateral_directions(raw.q, self.robot)
        fxy = force[:, :, :2]
        lam = np.einsum("nij,nij->ni", fxy, u)
        normal = force[:, :, 2]
        friction = np.linalg.norm(fxy, axis=2)
        v = lateral_velocities(raw.q, raw.qd, self.robot)
        return Trajectory(
            t=self.times(raw.k), q=raw.q, qd=raw.qd, lam=lam, slip_velocity=v,
            slipping=np.abs(v) > MOVING_FLOOR * self.robot.length_scale * self.gait.omega,
            period=self.gait.period, tau=raw.tau, engine="mujoco",
            info={"dt": self.dt, "steps_per_period": self.n, "slip_eps": eps,
                  "slip_rule": f"|v_i| > {MOVING_FLOOR:g} l omega",
                  "force_rule": "|F_t,i| >= (1 - slip_eps) mu_i N_i",
                  "prototype": self.options.prototype.identity(),
                  "contact_timeconst": float(self.model.pair_solref[:, 0].min()),
                  "friction_timeconst": float(self.model.pair_solreffriction[:, 0].min()),
                  "wheel_hops": {self.ix.wheels[w]: int(c) for w, c in enumerate((raw.found < 1).sum(axis=0)) if c}},
            normal=normal.copy(), friction_at_bound=slip_flags(friction, normal, self.robot.mus, eps),
        )


def resolve_options(options: SimOptions | None, prototype: PrototypeOptions | None) -> SimOptions:
    """``options`` (default SimOptions()) with ``prototype`` in place of its own, if given."""
    options = options or SimOptions()
    return options if prototype is None else replace(options, prototype=prototype)


def _conjugate(quat: np.ndarray) -> np.ndarray:
    return np.array([quat[0], -quat[1], -quat[2], -quat[3]])


def _level_root(root: np.ndarray) -> np.ndarray:
    """A settled free joint's qpos moved to x = y = 0 and turned to heading 0, height and tilt kept."""
    yaw, _ = yaw_and_rate(root[None, 3:], np.zeros((1, 3)))
    turn = np.array([math.cos(-0.5 * yaw[0]), 0.0, 0.0, math.sin(-0.5 * yaw[0])])
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, turn, root[3:])
    return np.r_[0.0, 0.0, root[2], quat]


def simulate(robot: Robot, gait: AnyGait, periods: float, *, options: SimOptions | None = None,
             prototype: PrototypeOptions | None = None) -> Trajectory:
    """Run ``gait`` for ``periods`` periods from the paper's initial condition; every step recorded.

    The run has round(periods * n) steps of dt = T / n, so whole periods end exactly at t = kT.
    prototype: overrides options.prototype (snake_mj.mujoco_engine.prototype.PrototypeOptions).
    """
    periods = require_positive("periods", periods)
    runner = Runner(robot, gait, resolve_options(options, prototype))
    nstep = max(1, round(periods * runner.n))
    raw, _, _ = runner.run(runner.initial_state(), None, 0, nstep)
    traj = runner.trajectory(raw)
    traj.info["warnings"] = runner.warnings()
    return traj


#: Where a MuJoCo periodic run starts (:func:`start_state`): "hybrid" (the default) the hybrid model's periodic orbit
#: as a whole state after a lead-in, "paper" the paper's initial condition (Section 3), "hybrid-velocity" the paper's
#: initial condition with the orbit's body velocity only (the hybrid start before issue 21; kept for the benchmark).
STARTS = ("hybrid", "paper", "hybrid-velocity")
DEFAULT_START = "hybrid"
#: What "hybrid" means, in the cache identity of MuJoCo results (snake_mj.studies.engines.engine_identity): 2, the
#: orbit's whole state after a lead-in (issue 21); before, its body velocity only (results differ by ~1e-6).
START_VERSION = 2
#: The fewest periods :func:`periodic` runs by start: from the paper's start, three; from the hybrid orbit, two (the
#: convergence test needs two periods to compare).
MIN_PERIODS = {"paper": 3, "hybrid": 2, "hybrid-velocity": 2}
#: The hybrid start's lead-in [periods]: MuJoCo starts this long before t = 0 from the hybrid orbit's state there and
#: steps to t = 0 before the first period (the servos' and contacts' own transients, ~3 ms, die out on the way).
LEAD_IN = 0.02


def hybrid_orbit(robot: Robot, gait: AnyGait) -> PeriodicResult:
    """The hybrid model's periodic orbit of ``gait`` (analytic.poincare.periodic_fixed_point, ideal normal forces, no
    Floquet multipliers: the start needs the orbit only). RuntimeError if it finds no converged orbit."""
    from dataclasses import replace as _replace

    from analytic.poincare import periodic_fixed_point

    res = periodic_fixed_point(_replace(robot, load=None), gait, floquet=False)
    if not res.converged:
        raise RuntimeError(f"no hybrid periodic orbit to start MuJoCo from: {res.info.get('reason', 'not converged')}")
    return res


def hybrid_start(robot: Robot, gait: AnyGait) -> np.ndarray:
    """The body velocity (xdot, ydot, thetadot) at t = 0 of the hybrid model's periodic orbit, in the frame of
    q_b(0) = 0: where MuJoCo lands after its transient if the two models agree (issue 10: fewer transient
    periods). Raises RuntimeError if the hybrid model finds no converged orbit."""
    traj = hybrid_orbit(robot, gait).trajectory
    return _heading_zero(traj.q[0], traj.qd[0])


def _heading_zero(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """(xdot, ydot, thetadot) of one sample rotated to heading 0 (the body frame)."""
    c, s_ = math.cos(q[2]), math.sin(q[2])
    return np.array([c * qd[0] + s_ * qd[1], -s_ * qd[0] + c * qd[1], qd[2]])


def orbit_sample(traj: Trajectory, t: float) -> tuple[np.ndarray, np.ndarray | None]:
    """(body velocity in the body frame (xdot, ydot, thetadot), joint torques tau or None) of a recorded period at
    time t in [traj.t[0], traj.t[-1]], each linearly interpolated between the samples (both are continuous along
    the orbit but at stick-slip events, where the torque jumps)."""
    c, s_ = np.cos(traj.q[:, 2]), np.sin(traj.q[:, 2])
    xi = np.column_stack([c * traj.qd[:, 0] + s_ * traj.qd[:, 1], -s_ * traj.qd[:, 0] + c * traj.qd[:, 1],
                          traj.qd[:, 2]])
    v = np.array([np.interp(t, traj.t, xi[:, j]) for j in range(3)])
    tau = None if traj.tau is None else np.array([np.interp(t, traj.t, traj.tau[:, j])
                                                  for j in range(traj.tau.shape[1])])
    return v, tau


def lead_in_steps(n: int) -> int:
    """Steps of the hybrid start's lead-in for a period of n steps (LEAD_IN periods, at least one step)."""
    return max(1, math.ceil(LEAD_IN * n))


def start_state(runner: Runner, start: str = DEFAULT_START) -> tuple[np.ndarray, np.ndarray | None, str]:
    """(state at t = 0, its warm start or None, info["start"]) of :func:`periodic`'s ``start`` on ``runner``.

    "paper": Runner.initial_state (Section 3). "hybrid-velocity": the same with the hybrid orbit's body velocity.
    "hybrid": the hybrid orbit's state m = lead_in_steps(n) steps before t = 0 (the time T - m dt of its recorded
    period): its body velocity, the shape as the servos track it delivering the orbit's joint torques
    (Runner.servo_tracking; the stiff servos of the ideal model only: a finite-bandwidth or torque-limited servo lags
    by more than the quasi-static error, and gets the gait's exact shape), wheels rolling, contacts at rest
    penetration; then MuJoCo steps the m steps to t = 0 (its servo and contact transients die out there) and the
    first period starts from where it got, with the solver's warm start. Where the hybrid model has no orbit, the
    paper's start, said in the returned string."""
    robot, gait = runner.robot, runner.gait
    if start == "paper":
        return runner.initial_state(), None, start
    try:
        orbit = hybrid_orbit(robot, gait)
    except (RuntimeError, ArithmeticError) as exc:  # no hybrid orbit: MuJoCo still runs, from the paper's start
        return runner.initial_state(), None, f"paper (no hybrid orbit to start from: {exc})"
    traj = orbit.trajectory
    if start == "hybrid-velocity":
        return runner.initial_state(_heading_zero(traj.q[0], traj.qd[0])), None, start
    m = lead_in_steps(runner.n)
    v, tau = orbit_sample(traj, float(traj.t[-1]) - m * runner.dt)
    p = runner.options.prototype
    stiff = p.servo_bandwidth is None and p.servo_torque_limit is None
    state = runner.initial_state(v, k0=-m, servo_torque=tau if stiff and tau is not None else None)
    _, state, ws = runner.run(state, None, -m, m)
    return state, ws, start


def periodic(robot: Robot, gait: AnyGait, *, tol: float = 1e-6, max_periods: int = 200,
             min_periods: int | None = None, options: SimOptions | None = None,
             prototype: PrototypeOptions | None = None, start: str = DEFAULT_START) -> PeriodicResult:
    """Periodic steady state: run period after period until the per-period metrics repeat.

    Converged when two consecutive periods agree: |change of Delta d / l|, |change of Delta theta|
    [rad] and |change of slip %| / 100 all below ``tol``, after at least ``min_periods`` periods
    (default MIN_PERIODS[start]: 3 from the paper's start, 2 from the hybrid orbit).
    The metrics reported are those of the last period simulated; if ``max_periods`` runs out first,
    ``converged`` is False and info["residual"] says how far the last two periods disagree.
    info["normal_force_ratio"]: [min, max] of N_i / (m_i g) over the measured period, per link.
    prototype: overrides options.prototype (snake_mj.mujoco_engine.prototype.PrototypeOptions).
    start: "hybrid" (default; :func:`start_state`: the hybrid model's periodic orbit as a whole state, after a
        lead-in of LEAD_IN periods), "paper" (the paper's initial condition, Section 3) or "hybrid-velocity" (the
        paper's with the orbit's body velocity, :func:`hybrid_start`). The same criterion decides from any start,
        so a different attractor still shows; where the hybrid model has no orbit, the paper's start, said in
        info["start"].
    """
    tol, min_periods = check_periodic(tol, max_periods, min_periods, start)
    t_start = time.perf_counter()
    runner = Runner(robot, gait, resolve_options(options, prototype))
    state, ws, started = start_state(runner, start)
    loop = PeriodLoop(tol, min_periods, robot.length_scale, gait=runner.gait)
    while loop.periods < max_periods:
        raw, state, ws = runner.run(state, ws, loop.periods * runner.n, runner.n)
        if loop.add(runner.trajectory(raw)):
            break
    return periodic_result(runner, loop, started, time.perf_counter() - t_start)


@dataclass
class PeriodLoop:
    """:func:`periodic`'s convergence test, period by period (also the batch's, snake_mj.mujoco_engine.batch).

    Converged when two consecutive periods agree to ``tol`` (:func:`metric_change`) after at least
    ``min_periods``; ``traj`` and ``cur`` are the last period and its metrics, ``history`` every period's."""

    tol: float
    min_periods: int
    length_scale: float
    gait: AnyGait | None = None  # given: each period's shape checked against it (GaitNotFollowedError)
    periods: int = 0
    prev: CycleMetrics | None = None
    cur: CycleMetrics | None = None
    traj: Trajectory | None = None
    history: list[dict] = field(default_factory=list)
    residual: float = math.inf
    converged: bool = False
    shape_error: float | None = None  # of the last period [rad], where the gait is given
    _swing: float | None = field(default=None, repr=False)

    def add(self, traj: Trajectory) -> bool:
        """Take the next period's trajectory; True once converged."""
        self.traj, self.cur = traj, cycle_metrics(traj, traj.t[0], self.length_scale)
        self.periods += 1
        if self.gait is not None:
            if self._swing is None:  # the gait's, once: every period is held against the same swing
                self._swing = half_swing(self.gait)
            self.shape_error, rel = shape_error(traj, self.gait, self._swing)
            if rel >= SHAPE_ERROR_LIMIT:
                raise GaitNotFollowedError(
                    f"the servos do not follow the gait: in period {self.periods} a joint misses it by "
                    f"{self.shape_error:.3g} rad, {rel:.2g} of its largest half-swing (limit {SHAPE_ERROR_LIMIT:g}); "
                    f"a servo torque limit or bandwidth too low for the gait")
        self.history.append({"delta_d_over_l": self.cur.delta_d_over_l, "delta_theta": self.cur.delta_theta,
                             "slip_percent": list(self.cur.slip_percent)})
        if self.prev is not None:
            self.residual = metric_change(self.prev, self.cur)
            self.converged = self.periods >= self.min_periods and self.residual < self.tol
        self.prev = self.cur
        return self.converged


def check_periodic(tol: float, max_periods: int, min_periods: int | None, start: str) -> tuple[float, int]:
    """Validate :func:`periodic`'s settings (ValueError / TypeError naming them); returns (tol, min_periods), the
    latter MIN_PERIODS[start] where None."""
    if start not in STARTS:
        raise ValueError(f"start must be one of {', '.join(STARTS)}, got {start!r}")
    tol = require_positive("tol", tol)
    if min_periods is None:
        min_periods = MIN_PERIODS[start]
    if not isinstance(max_periods, int) or not isinstance(min_periods, int):
        raise TypeError("max_periods and min_periods must be integers")
    if min_periods < 2 or max_periods < min_periods:
        raise ValueError(f"need 2 <= min_periods <= max_periods, got {min_periods}, {max_periods}")
    return tol, min_periods


#: The motion count's floor (Trajectory.slipping, ``slip_percent_common``, the convergence test's slip %): |v_i|
#: above the common floor (analytic.metrics.COMMON_SLIP_FLOOR). The result's slip % is analytic.slip_estimate's,
#: whose floor follows the run's measured creep (``slip_floor``); the friction-at-the-cone count is
#: ``slip_percent_force``.
MOVING_FLOOR = COMMON_SLIP_FLOOR


def periodic_result(runner: Runner, loop: PeriodLoop, started: str, wall_s: float) -> PeriodicResult:
    """:func:`periodic`'s result after ``loop.periods`` periods (the last one ``loop.traj``). Its slip % is
    analytic.slip_estimate's (None where unresolved, with slip_unresolved's reason); the convergence test ran on the
    motion count (slip_percent_common), so the periods, and every other result, do not depend on the estimate."""
    traj, tol = loop.traj, loop.tol
    robot, gait = runner.robot, runner.gait
    traj.info["warnings"] = runner.warnings()
    est, slip_keys = trajectory_slip(traj, robot.mus, robot.length_scale, gait.omega)
    return PeriodicResult(
        metrics=replace(loop.cur, slip_percent=tuple(est.percent)), periods=loop.periods, converged=loop.converged,
        trajectory=traj, engine="mujoco",
        omega=gait.omega, wall_s=wall_s,
        info={"residual": loop.residual, "tol": tol, "method": "transient",
              "criterion": "max(|d(delta_d/l)|, |d(delta_theta)|, |d(slip %)|/100) between periods",
              "dt": runner.dt, "steps_per_period": runner.n, "slip_eps": runner.options.slip_eps,
              "history": loop.history, "warnings": runner.warnings(), "start": started,
              "normal_force_ratio": normal_force_ratio(traj, robot),
              **slip_keys, "slip_percent_common": list(loop.cur.slip_percent),
              "slip_percent_force": force_percent(traj), "shape_error": loop.shape_error,
              "prototype": runner.options.prototype.identity()},
    )


#: A sample whose N_i / (m_i g) is this far from its running median is a spike (:func:`normal_force_summary`).
SPIKE_THRESHOLD = 0.05


@dataclass(frozen=True)
class NormalForceSummary:
    """N_i(t) / (m_i g) over a trajectory, per link (axle), read robustly (:func:`normal_force_summary`).

    raw: [min, max] of the recorded samples (analytic.metrics.normal_force_ratio).
    filtered: [min, max] of the centred running median over ``window_steps`` samples (the contacts' time
        constant): the rigid-body load transfer, without the one-step spikes of the compliant contact.
    spikes: samples farther than ``threshold`` from that median.
    hops: steps with a wheel of the link out of contact (Trajectory.info["wheel_hops"]).
    """

    raw: list[list[float]]
    filtered: list[list[float]]
    spikes: list[int]
    hops: list[int]
    window_steps: int
    threshold: float

    def as_dict(self) -> dict:
        return {"raw": self.raw, "filtered": self.filtered, "spikes": self.spikes, "hops": self.hops,
                "window_steps": self.window_steps, "threshold": self.threshold}


def normal_force_summary(traj: Trajectory, robot: Robot, window: float | None = None,
                         threshold: float = SPIKE_THRESHOLD) -> NormalForceSummary:
    """The range of N_i(t) / (m_i g) over a trajectory, robust to isolated one-step spikes.

    A rigid chain's normal forces follow its centre-of-mass accelerations, smooth on the scale of the
    contacts' time constant between stick-slip events; a compliant contact can add spikes a step long
    where a wheel leaves or regains the floor. The range is read off the centred running median over
    ``window`` seconds (default: the contacts' solref time constant, Trajectory.info["contact_timeconst"],
    else 2 ms; edges padded with the end values), which ignores a spike shorter than half the window and
    keeps any step of the load; the spikes and hops are counted apart. [1, 1], no spikes, where the
    engine keeps N_i = m_i g (``traj.normal`` is None).
    """
    threshold = require_positive("threshold", threshold)
    n = traj.n_links
    if traj.normal is None:
        return NormalForceSummary([[1.0, 1.0]] * n, [[1.0, 1.0]] * n, [0] * n, [0] * n, 1, threshold)
    window = traj.info.get("contact_timeconst", 2e-3) if window is None else require_positive("window", window)
    dt = float(np.median(np.diff(traj.t))) if len(traj.t) > 1 else window
    w = max(1, int(round(window / dt)))
    r = traj.normal / (robot.masses * robot.g)[None, :]
    med = np.empty_like(r)
    for i in range(n):  # column by column: (S, w) windows of one link at a time
        col = np.pad(r[:, i], (w // 2, w - 1 - w // 2), mode="edge")
        med[:, i] = np.median(np.lib.stride_tricks.sliding_window_view(col, w), axis=1)
    hops = [0] * n
    for name, count in traj.info.get("wheel_hops", {}).items():  # wheel{i}, wheel{i}l, wheel{i}r
        hops[int(name[len("wheel"):].rstrip("lr"))] += int(count)
    return NormalForceSummary(
        raw=[[float(lo), float(hi)] for lo, hi in zip(r.min(axis=0), r.max(axis=0))],
        filtered=[[float(lo), float(hi)] for lo, hi in zip(med.min(axis=0), med.max(axis=0))],
        spikes=[int(x) for x in (np.abs(r - med) > threshold).sum(axis=0)], hops=hops, window_steps=w,
        threshold=threshold)


def metric_change(a: CycleMetrics, b: CycleMetrics) -> float:
    """max(|d(Delta d / l)|, |d(Delta theta)|, max_i |d(slip_i %)| / 100) between two periods."""
    ds = max(abs(x - y) for x, y in zip(a.slip_percent, b.slip_percent)) / 100.0
    return max(abs(a.delta_d_over_l - b.delta_d_over_l), abs(a.delta_theta - b.delta_theta), ds)
