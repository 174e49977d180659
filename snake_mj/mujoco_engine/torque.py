"""The MuJoCo snake driven by joint torques (Appendix C): motors instead of the gait servos.

:func:`torque_spec` loads models/snake.xml through the same MjSpec path as the gait model
(model.load_spec, model.apply_robot: geometry, masses, mu_i, g, solver options), then replaces each
joint's position + velocity servo pair by one motor actuator, ``phi{j}_motor`` (gain 1, no bias,
gear 1, no control limits), so ctrl_j IS the joint torque tau_j of Eq. 13 in the paper's sign (the
hinges' axes follow it: models/README.md). Everything else - the vertical slide per link
(N_i = m_i g), the wheels on free axles, the Coulomb contact pairs, the noslip pass - is the gait
model's, unchanged.

:func:`simulate_torque` starts from (q0, qdot0) - Appendix C's start by default - settled onto the
floor as the gait runner does (each link resting at its contact's static penetration), steps
tau_j(t) (analytic.torque_hybrid.TorqueInput: constant or A_j sin(omega t + p_j)) with
``mujoco.rollout`` and records analytic.torque_hybrid.TorqueTrajectory: q, qdot, lambda_i (the
ground's horizontal force on wheel i projected on u_i, Eq. 2), N_i (its vertical force), the slip
flags (|F_t,i| >= (1 - slip_eps) mu_i N_i, the gait runner's rule) and t_singular, the first time
phi1 = phi2, interpolated linearly between the two steps around it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout

from analytic.kinematics import lateral_directions, lateral_velocities
from analytic.robot import Robot, RobotParams, as_chain
from analytic.torque_hybrid import TorqueInput, TorqueTrajectory, appendix_c_start
from analytic.validation import require_positive
from snake_mj.mujoco_engine.chain_model import (
    lift_joints,
    link_names,
    q_joints,
    shape_joints,
    spin_joints,
    wheel_names,
)
from snake_mj.mujoco_engine.model import MODEL_PATH, ModelOptions, apply_robot, load_spec
from snake_mj.mujoco_engine.sim import RECORDED_STATE, check_recording

#: Most steps of one torque run (memory: ~200 B a step and a rollout holds them all).
MAX_STEPS = 5_000_000
#: Largest impratio of the motor variant (the file's value if smaller). Under torque input the wheels slide
#: far faster (Appendix C at mu = 0.2: lateral slip up to 1.3 m/s, against ~0.1 m/s for the gaits), and
#: at 1e-4 the main solve's residual friction then inflates a sliding wheel's normal force (+4 % of
#: m_i g at t = 0.32 s) until the wheel lifts off the floor; at 1e-5 N_i = m_i g holds to 1e-9.
TORQUE_IMPRATIO = 1e-5
#: Largest physics step of a torque run [s]: Delta d of Appendix C's run is first order in dt, 0.3 % off the dt -> 0
#: limit at 1e-3 s (1.3999 against 1.3954 at 1e-4, 1.4231 at 5e-3); --dt 1 gave 27.1 against 1.39.
MAX_DT = 1e-3


def motor_name(joint: str) -> str:
    """The motor actuator of joint ``joint`` (phi1 -> phi1_motor)."""
    return f"{joint}_motor"


def torque_spec(robot: Robot | None = None, options: ModelOptions | None = None,
                path: str | Path = MODEL_PATH) -> mujoco.MjSpec:
    """snake.xml for ``robot`` (any N links) with one motor per joint in place of the servo pair, and
    impratio at most TORQUE_IMPRATIO unless ``options`` sets one."""
    robot = robot if robot is not None else RobotParams()
    n = as_chain(robot).n_links
    spec = load_spec(path, n, True if options is not None and options.rebuild else None)
    apply_robot(spec, robot, options)  # also writes the servo gains, which are deleted next
    if options is None or options.impratio is None:
        spec.option.impratio = min(spec.option.impratio, TORQUE_IMPRATIO)
    for act in list(spec.actuators):
        spec.delete(act)
    for j in shape_joints(n):
        act = spec.add_actuator(name=motor_name(j), target=j)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.gaintype, act.biastype, act.dyntype = (mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_NONE,
                                                   mujoco.mjtDyn.mjDYN_NONE)
        act.gear[0] = 1.0
        act.gainprm[0] = 1.0
        act.biasprm[:] = 0.0
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    return spec


def build_torque_model(robot: Robot | None = None, options: ModelOptions | None = None,
                       path: str | Path = MODEL_PATH) -> mujoco.MjModel:
    """The compiled motor variant of snake.xml (:func:`torque_spec`)."""
    return torque_spec(robot, options, path).compile()


@dataclass(frozen=True)
class TorqueIndex:
    """Named addresses into a compiled motor model of N links (the gait model's SnakeIndex, for motors).

    q_qpos, q_dof: qpos / qvel addresses of (x, y, theta, phi_1 ..); lift_qpos, spin_dof: the vertical
    slides and wheel axles; motor: ctrl index of each joint's motor; force_adr: sensordata address of
    each wheel's (found, fx, fy, fz); wheel_body, link_body: body ids; wheel_radius [m].
    """

    n_links: int
    q_qpos: np.ndarray
    q_dof: np.ndarray
    lift_qpos: np.ndarray
    spin_dof: np.ndarray
    motor: np.ndarray
    force_adr: np.ndarray
    wheel_body: np.ndarray
    link_body: np.ndarray
    wheel_radius: np.ndarray

    @classmethod
    def of(cls, model: mujoco.MjModel) -> TorqueIndex:
        n = model.npair

        def adr(names, attr):
            return np.array([getattr(model.joint(x), attr)[0] for x in names])

        return cls(
            n_links=n, q_qpos=adr(q_joints(n), "qposadr"), q_dof=adr(q_joints(n), "dofadr"),
            lift_qpos=adr(lift_joints(n), "qposadr"), spin_dof=adr(spin_joints(n), "dofadr"),
            motor=np.array([model.actuator(motor_name(j)).id for j in shape_joints(n)]),
            force_adr=np.array([model.sensor(f"{w}_force").adr[0] for w in wheel_names(n)]),
            wheel_body=np.array([model.body(w).id for w in wheel_names(n)]),
            link_body=np.array([model.body(x).id for x in link_names(n)]),
            wheel_radius=np.array([model.geom(w).size[0] for w in wheel_names(n)]),
        )


@dataclass(frozen=True)
class TorqueSimOptions:
    """Settings of :func:`simulate_torque`.

    dt: physics timestep [s]; slip_eps: slip rule slack (|F_t,i| >= (1 - slip_eps) mu_i N_i);
    settle_steps: steps of the still start pose that find the contacts' rest penetration;
    model: solver / contact overrides (snake_mj.mujoco_engine.model.ModelOptions). Unless it sets
        solreffriction, the wheels' friction time constant follows dt as the model card prescribes
        (2 dt / dmax: the noslip pass deadbeat, zero slip at the end of each step; the file's 0.00042 s
        is that for dt = 2e-4). With the file's value at a smaller dt a sticking wheel keeps a residual
        lateral velocity that no longer shrinks with dt.
    """

    dt: float = 2e-4
    slip_eps: float = 1e-3
    settle_steps: int = 400
    model: ModelOptions | None = None

    def __post_init__(self) -> None:
        require_positive("dt", self.dt)
        if self.dt > MAX_DT:
            raise ValueError(f"dt = {self.dt:g} s is too long a MuJoCo step for the torque runs (at most {MAX_DT:g} s: "
                             f"Delta d is then within 0.3 % of the dt -> 0 limit; the default is 2e-4 s)")
        check_recording(self.slip_eps, self.settle_steps)


def initial_state(model: mujoco.MjModel, data: mujoco.MjData, ix: TorqueIndex, robot: Robot, q0: np.ndarray,
                  qd0: np.ndarray, settle_steps: int) -> np.ndarray:
    """(q0, qdot0) as a full-physics state at t = 0, each link resting at its contact's static penetration.

    The pose is held still (no torque, at rest) for settle_steps to find the vertical slides' rest
    positions, then set exactly, with qdot0 and the wheels rolling without longitudinal slip.
    """
    mujoco.mj_resetData(model, data)
    data.qpos[ix.q_qpos] = q0
    for _ in range(settle_steps):
        mujoco.mj_step(model, data)
    lift = data.qpos[ix.lift_qpos].copy()
    mujoco.mj_resetData(model, data)
    data.qpos[ix.q_qpos] = q0
    data.qpos[ix.lift_qpos] = lift
    data.qvel[ix.q_dof] = qd0
    mujoco.mj_forward(model, data)
    vel = np.zeros(6)
    for i in range(ix.n_links):  # rolling: spin = (v_centre . x_link) / r, the axle along the link's local y
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, int(ix.wheel_body[i]), vel, 0)
        x_axis = data.xmat[ix.link_body[i]].reshape(3, 3)[:, 0]
        data.qvel[ix.spin_dof[i]] = vel[3:] @ x_axis / ix.wheel_radius[i]
    data.time = 0.0
    mujoco.mj_forward(model, data)
    state = np.empty(mujoco.mj_stateSize(model, RECORDED_STATE))
    mujoco.mj_getState(model, data, state, RECORDED_STATE)
    return state


#: dmax of the wheel contacts' solimp (MuJoCo's default, as in snake.xml).
_DMAX = 0.95


def _with_deadbeat_friction(options: ModelOptions | None, dt: float) -> ModelOptions:
    """``options`` with solreffriction = (2 dt / dmax, 1) unless it sets one (TorqueSimOptions.model)."""
    options = options or ModelOptions()
    if options.solreffriction is not None:
        return options
    return replace(options, solreffriction=(2.0 * dt / _DMAX, 1.0))


def first_crossing(t: np.ndarray, gap: np.ndarray) -> tuple[float | None, int | None]:
    """(time, index k) of the first sign change of gap between samples k and k + 1, interpolated linearly."""
    s = np.sign(gap)
    idx = np.flatnonzero(s[:-1] * s[1:] <= 0)
    idx = idx[gap[idx] != gap[idx + 1]] if len(idx) else idx
    if not len(idx):
        return None, None
    k = int(idx[0])
    return float(t[k] + (t[k + 1] - t[k]) * gap[k] / (gap[k] - gap[k + 1])), k


#: Most seconds one torque run may be projected to take (its steps measured as it goes): an absurd input (a torque of
#: 1e6 N m on this 1 kg robot: MuJoCo's solver then needs ~0.3 s a step) is a failed run with the reason, not a run
#: without end (issue 19). Appendix C's run takes ~0.15 s.
WALL_BUDGET_S = 30.0


def _bounded_rollout(model: mujoco.MjModel, data: mujoco.MjData, s0: np.ndarray, ctrl: np.ndarray, dt: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """mujoco.rollout of every control row from s0, in stretches (each continued from the last one's state and
    warm start, so the same bits as one rollout), checked after each: MujocoInstabilityError where MuJoCo left its
    valid range, RuntimeError where the measured cost per step projects the run past WALL_BUDGET_S."""
    from snake_mj.mujoco_engine.sim import UNSTABLE_WARNINGS, MujocoInstabilityError, mujoco_messages

    nstep, states, sens = len(ctrl), [], []
    state, warm, k, chunk, t0 = s0, None, 0, 50, time.perf_counter()
    messages: list[str] = []
    while k < nstep:
        n = min(chunk, nstep - k)
        with mujoco_messages(messages):
            st, sd = rollout.rollout(model, data, state[None, :], ctrl[None, k:k + n], nstep=n,
                                     initial_warmstart=None if warm is None else warm[None, :])
        bad = {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(data.warning)
               if w.number and mujoco.mjtWarning(i).name in UNSTABLE_WARNINGS}
        if bad or not np.isfinite(st).all():
            said = f"; MuJoCo: {' | '.join(messages)}" if messages else ""
            raise MujocoInstabilityError(f"the MuJoCo torque run became unstable between t = {k * dt:.6g} and "
                                         f"{(k + n) * dt:.6g} s (warnings {bad or 'none'}{said}): no result")
        states.append(st[0])
        sens.append(sd[0])
        state, warm, k = st[0, -1].copy(), data.qacc_warmstart.copy(), k + n
        took = time.perf_counter() - t0
        if k < nstep and took / k * nstep > WALL_BUDGET_S:
            raise RuntimeError(f"the MuJoCo torque run would take ~{took / k * nstep:.0f} s ({took / k * 1e3:.3g} ms "
                               f"a step over {nstep:,} steps; the budget is {WALL_BUDGET_S:g} s): the input drives "
                               f"the model far outside its range (check the torques)")
        chunk = max(50, min(nstep, int(2.0 * k / max(took, 1e-9))))  # about 2 s of steps per stretch
    return np.concatenate(states), np.concatenate(sens)


def simulate_torque(robot: Robot, torques: TorqueInput, t_end: float, q0: np.ndarray | None = None,
                    qd0: np.ndarray | None = None, options: TorqueSimOptions | None = None) -> TorqueTrajectory:
    """Run the motor model under tau(t) for t_end seconds (module docstring); every step recorded.

    q0, qd0 default to Appendix C's start (three links). The torque of step k is tau at its midpoint
    t_k + dt / 2.
    """
    opts = options or TorqueSimOptions()
    ch = as_chain(robot)
    N = ch.n_links
    if torques.n_joints != N - 1:
        raise ValueError(f"torques drive {torques.n_joints} joints but the robot has {N - 1}")
    if q0 is None or qd0 is None:
        dq0, dqd0 = appendix_c_start(N)
        q0 = dq0 if q0 is None else q0
        qd0 = dqd0 if qd0 is None else qd0
    q0, qd0 = np.asarray(q0, dtype=float), np.asarray(qd0, dtype=float)
    if q0.shape != (N + 2,) or qd0.shape != (N + 2,):
        raise ValueError(f"q0 and qd0 must have {N + 2} entries for {N} links")
    t_end = require_positive("t_end", t_end)
    nstep = max(1, math.ceil(t_end / opts.dt - 1e-9))
    if nstep > MAX_STEPS:
        raise ValueError(f"t_end = {t_end:g} s needs {nstep:,} steps of dt = {opts.dt:g} s (cap {MAX_STEPS:,})")
    start = time.perf_counter()
    model = build_torque_model(robot, _with_deadbeat_friction(opts.model, opts.dt))
    model.opt.timestep = opts.dt
    data = mujoco.MjData(model)
    ix = TorqueIndex.of(model)
    s0 = initial_state(model, data, ix, robot, q0, qd0, opts.settle_steps)
    t = opts.dt * np.arange(nstep + 1)
    ctrl = np.zeros((nstep, model.nu))
    ctrl[:, ix.motor] = torques.at(t[:-1] + 0.5 * opts.dt)
    st, sd = _bounded_rollout(model, data, s0, ctrl, opts.dt)
    # The end sample's sensors: forward dynamics at the end state.
    mujoco.mj_setState(model, data, st[-1], RECORDED_STATE)
    data.ctrl[ix.motor] = torques.at(t[-1])
    mujoco.mj_forward(model, data)
    states = np.vstack([s0[None, :], st])
    sens = np.vstack([sd, data.sensordata[None, :]])
    q = states[:, 1 + ix.q_qpos]
    qd = states[:, 1 + model.nq + ix.q_dof]
    force = sens[:, ix.force_adr[:, None] + np.arange(1, 4)[None, :]]
    found = sens[:, ix.force_adr]
    if np.any(found < 1):
        k = int(np.argmax(np.any(found < 1, axis=1)))
        raise RuntimeError(f"a wheel lost contact with the floor at t = {t[k]:.6g} s")
    u = lateral_directions(q, robot)
    fxy = force[:, :, :2]
    lam = np.einsum("nij,nij->ni", fxy, u)
    normal = force[:, :, 2]
    slipping = np.linalg.norm(fxy, axis=2) >= (1.0 - opts.slip_eps) * ch.mus[None, :] * normal
    t_sing, qd_sing = None, None
    if N == 3:
        t_sing, k = first_crossing(t, q[:, 3] - q[:, 4])
        if k is not None:
            a = (t_sing - t[k]) / (t[k + 1] - t[k])
            qd_sing = (1 - a) * qd[k] + a * qd[k + 1]
    warnings = {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(data.warning) if w.number}
    return TorqueTrajectory(
        t=t, q=q, qd=qd, lam=lam, normal=normal, slipping=slipping, v=lateral_velocities(q, qd, robot),
        tau=np.vstack([ctrl[:, ix.motor], torques.at(t[-1])[None, :]]), mus=ch.mus, t_singular=t_sing,
        qd_singular=qd_sing, engine="mujoco",
        info={"dt": opts.dt, "steps": nstep, "slip_eps": opts.slip_eps, "wall_s": time.perf_counter() - start,
              "slip_rule": "|F_t,i| >= (1 - slip_eps) mu_i N_i", "warnings": warnings},
    )


__all__ = ["torque_spec", "build_torque_model", "TorqueIndex", "TorqueSimOptions", "initial_state",
           "simulate_torque", "first_crossing", "motor_name", "MAX_STEPS", "MAX_DT", "TORQUE_IMPRATIO", "WALL_BUDGET_S"]
