"""The MuJoCo model of the snake: models/snake.xml with any robot applied, for chains of N links.

The XML is the one source of truth for the model's structure and for the paper's default robot.
N = 3 compiles the file itself; other N rebuild its structure for N links through ``mujoco.MjSpec``
(snake_mj.mujoco_engine.chain_model). :func:`build_model` then writes the robot's values (half-lengths, masses,
inertias, wheel axles, mu_i, g of Sections 2-4) and compiles. :class:`SnakeIndex` gives named
addresses into qpos/qvel/ctrl/sensordata so the simulator never hard-codes raw indices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from analytic.robot import Robot, RobotParams, as_chain
from analytic.validation import require_positive
from snake_mj.mujoco_engine.chain_model import (
    joint_distal_links,
    lift_joints,
    link_names,
    load_chain_spec,
    place_links,
    q_joints,
    shape_joints,
    spin_joints,
    wheel_names,
)


def _no_log_file() -> None:
    """MuJoCo appends its warnings to MUJOCO_LOG.TXT in the working directory: keep them on the console only."""
    config = getattr(mujoco, "MjLogConfig", None)
    if config is None:  # older bindings have no switch
        return
    c = config.get()
    c.logto_file = False
    config.set(c)


_no_log_file()

def _model_path() -> Path:
    """models/snake.xml of the repository (editable install), else the copy installed with the package."""
    repo = Path(__file__).resolve().parents[2] / "models" / "snake.xml"
    if repo.is_file():
        return repo
    from importlib.resources import files

    return Path(str(files("snake_mj.models") / "snake.xml"))


#: models/snake.xml, the one MJCF of the robot.
MODEL_PATH = _model_path()

#: The three-link names (models/snake.xml); chains: snake_mj.mujoco_engine.chain_model.q_joints(n) etc.
#: Joints whose qpos are the paper's q = (x, y, theta, phi1, phi2), in that order (Section 2).
Q_JOINTS = q_joints(3)
#: The vertical slides (one per link) and wheel axles: MuJoCo-only degrees of freedom.
LIFT_JOINTS = lift_joints(3)
SPIN_JOINTS = spin_joints(3)
#: Wheel geoms, contact pairs and force sensors, indexed by wheel i = 0, 1, 2.
WHEELS = wheel_names(3)
LINKS = link_names(3)


@dataclass(frozen=True)
class ModelOptions:
    """Solver and contact settings that override the XML (None keeps the XML's value).

    noslip_iterations: post-solve iterations that remove sticking-wheel creep (0 disables).
    impratio: ratio of frictional to normal constraint impedance.
    solref, solreffriction: (timeconst [s], dampratio) of the wheel contacts' normal and friction rows.
    kp, kv: servo gains [N m/rad], [N m s/rad] for the paper's robot; build_model scales them per
        joint by the inertia it swings (:func:`joint_inertias`), so bandwidth and damping ratio do
        not change with the robot.
    rebuild: build N = 3 with the MjSpec chain builder too, instead of from the file as written
        (the same model: a check of the builder; other N are always built).
    """

    noslip_iterations: int | None = None
    impratio: float | None = None
    solref: tuple[float, float] | None = None
    solreffriction: tuple[float, float] | None = None
    kp: float | None = None
    kv: float | None = None
    rebuild: bool = False

    def __post_init__(self) -> None:
        if self.noslip_iterations is not None and (
                not isinstance(self.noslip_iterations, int) or self.noslip_iterations < 0):
            raise ValueError(f"noslip_iterations must be an integer >= 0, got {self.noslip_iterations!r}")
        for name in ("impratio", "kp", "kv"):
            if getattr(self, name) is not None:
                require_positive(name, getattr(self, name))
        for name in ("solref", "solreffriction"):
            v = getattr(self, name)
            if v is not None:
                if len(v) != 2:
                    raise ValueError(f"{name} must be (timeconst, dampratio), got {v!r}")
                require_positive(f"{name}[0]", v[0])
                require_positive(f"{name}[1]", v[1])


def load_spec(path: str | Path = MODEL_PATH, n_links: int = 3, rebuild: bool | None = None) -> mujoco.MjSpec:
    """The MJCF of the paper's robot as an editable MjSpec, with the structure of ``n_links`` links
    (rebuild: see snake_mj.mujoco_engine.chain_model.load_chain_spec)."""
    return load_chain_spec(path, n_links, rebuild)


def joint_inertias(robot: Robot) -> np.ndarray:
    """J_j: the inertia joint j swings about its axis, the chain held straight (Table 1's M_ss for N = 3).

    Sum over the links beyond the joint (away from the body link) of I_k + m_k d_k^2, d_k the
    distance of link k's centre from the joint. A side link of the paper's robot: 4 m l^2 / 3.
    """
    ch = as_chain(robot)
    L, m, inertia = ch.half_lengths, ch.masses, ch.inertias
    out = []
    for links in joint_distal_links(ch.n_links).values():
        total, reach = 0.0, 0.0
        for k in links:
            total += inertia[k] + m[k] * (reach + L[k]) ** 2
            reach += 2.0 * L[k]
        out.append(total)
    return np.array(out)


# Gains in the XML are tuned for the paper's side link: J of its joint 1.
_J_REF = float(joint_inertias(RobotParams())[0])


def apply_robot(spec: mujoco.MjSpec, robot: Robot, options: ModelOptions | None = None) -> None:
    """Write a robot (and ModelOptions) into a spec of the same number of links, in place.

    Geometry (Eq. 1, analytic.robot.link_geometry): see snake_mj.mujoco_engine.chain_model.place_links. Mass: each
    link + its wheel weighs m_i with its centre of mass at the link's centre and I_i about the vertical
    there (uniform rods m_i L_i^2/3 unless given, Section 3), also when the wheel is offset by ``axle``.
    The wheels keep the XML's share of the link mass and their radius. Servo gains: kp, kv (given for
    the paper's robot) times J_j / J_ref per joint (:func:`joint_inertias`), so every joint keeps the
    paper's servo bandwidth and damping ratio.
    """
    options = options or ModelOptions()
    ch = as_chain(robot)
    n = ch.n_links
    if len(spec.pairs) != n:
        raise ValueError(f"the spec has {len(spec.pairs)} wheels, the robot {n} links")
    masses, inertias, axles = ch.masses, ch.inertias, ch.axles
    centre = place_links(spec, ch.half_lengths, axles)

    # Mass and inertia.
    for i, (link, wheel) in enumerate(zip(link_names(n), wheel_names(n))):
        lb, wb = spec.body(link), spec.body(wheel)
        frac = wb.mass / (lb.mass + wb.mass)  # the wheel's share, as written in the XML
        r = spec.geom(wheel).size[0]
        m_w = frac * masses[i]
        m_rod = masses[i] - m_w
        i_w = 0.4 * m_w * r * r  # solid sphere
        # The rod's centre of mass balances an offset wheel about the link's centre (parallel axes).
        shift = m_w * axles[i] / m_rod
        i_rod = inertias[i] - i_w - m_w * axles[i] ** 2 - m_rod * shift**2
        if i_rod <= 0:
            raise ValueError(f"link {i} is too short for its wheel (I = m L^2/3 <= wheel inertia)")
        wb.mass, wb.inertia = m_w, [i_w, i_w, i_w]
        roll = lb.inertia[0] / lb.inertia[2]  # roll is locked: Ixx only needs to be valid
        lb.mass, lb.inertia = m_rod, [roll * i_rod, i_rod, i_rod]
        lb.ipos = [centre[i] - shift, 0.0, 0.0]

    # Friction: isotropic mu_i on wheel i's pair (the axle makes the longitudinal direction free).
    for i, w in enumerate(wheel_names(n)):
        pair = spec.pair(w)
        pair.friction = [ch.mus[i], ch.mus[i], 0.0, 0.0, 0.0]
        if options.solref is not None:
            pair.solref = list(options.solref)
        if options.solreffriction is not None:
            pair.solreffriction = list(options.solreffriction)

    spec.option.gravity = [0.0, 0.0, -ch.g]
    if options.noslip_iterations is not None:
        spec.option.noslip_iterations = options.noslip_iterations
    if options.impratio is not None:
        spec.option.impratio = options.impratio

    # Servo gains: kp, kv given for the paper's robot, scaled with each joint's inertia.
    for j, J in zip(shape_joints(n), joint_inertias(ch)):
        scale = J / _J_REF
        servo, rate = spec.actuator(f"{j}_servo"), spec.actuator(f"{j}_rate")
        kp = (options.kp if options.kp is not None else servo.gainprm[0]) * scale
        kv = (options.kv if options.kv is not None else rate.gainprm[0]) * scale
        servo.gainprm[0], servo.biasprm[1] = kp, -kp  # position actuator: force = kp (u - q)
        rate.gainprm[0], rate.biasprm[2] = kv, -kv    # velocity actuator: force = kv (u - qdot)


def build_model(robot: Robot | None = None, options: ModelOptions | None = None,
                path: str | Path = MODEL_PATH) -> mujoco.MjModel:
    """Compile models/snake.xml for ``robot`` (default: the paper's robot, Section 5), any N links.

    N = 3 is the file as written, other N its structure rebuilt through MjSpec (ModelOptions.rebuild
    rebuilds N = 3 too).
    """
    robot = robot if robot is not None else RobotParams()
    n = as_chain(robot).n_links  # TypeError for anything but RobotParams / ChainParams
    spec = load_spec(path, n, True if options is not None and options.rebuild else None)
    apply_robot(spec, robot, options)
    return spec.compile()


@dataclass(frozen=True)
class SnakeIndex:
    """Named addresses into a compiled snake model of N links (dm_control-style, no magic numbers).

    n_links: N (wheels 0 .. N-1, joints phi_1 .. phi_{N-1}).
    q_qpos, q_dof: qpos / qvel addresses of (x, y, theta, phi_1 .. phi_{N-1}).
    lift_qpos, spin_dof: the vertical slides' qpos and wheel axles' qvel addresses (wheel order).
    ctrl_pos, ctrl_vel: ctrl indices of the phi_j position and velocity servos.
    force_adr: sensordata address of each wheel's (found, fx, fy, fz) block (world frame).
    tau_adr: sensordata addresses of tau_1 .. tau_{N-1}.
    wheel_radius: r of each wheel [m]. wheel_body, link_body: body ids, by link number.
    """

    n_links: int
    q_qpos: np.ndarray
    q_dof: np.ndarray
    lift_qpos: np.ndarray
    spin_dof: np.ndarray
    ctrl_pos: np.ndarray
    ctrl_vel: np.ndarray
    force_adr: np.ndarray
    tau_adr: np.ndarray
    wheel_radius: np.ndarray
    wheel_body: np.ndarray
    link_body: np.ndarray

    @classmethod
    def of(cls, model: mujoco.MjModel) -> SnakeIndex:
        n = model.npair  # one contact pair per wheel

        def qadr(names):
            return np.array([model.joint(x).qposadr[0] for x in names])

        def dadr(names):
            return np.array([model.joint(x).dofadr[0] for x in names])

        def ids(kind, names):
            return np.array([kind(x).id for x in names])

        joints, wheels = shape_joints(n), wheel_names(n)
        return cls(
            n_links=n, q_qpos=qadr(q_joints(n)), q_dof=dadr(q_joints(n)), lift_qpos=qadr(lift_joints(n)),
            spin_dof=dadr(spin_joints(n)),
            ctrl_pos=ids(model.actuator, [f"{j}_servo" for j in joints]),
            ctrl_vel=ids(model.actuator, [f"{j}_rate" for j in joints]),
            force_adr=np.array([model.sensor(f"{w}_force").adr[0] for w in wheels]),
            tau_adr=np.array([model.sensor(f"tau{j}").adr[0] for j in range(1, n)]),
            wheel_radius=np.array([model.geom(w).size[0] for w in wheels]),
            wheel_body=ids(model.body, wheels), link_body=ids(model.body, link_names(n)),
        )


def wheel_contact_forces(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The ground's force on each wheel in the world frame, (N, 3), from mj_contactForce.

    Independent of the sensors: used to check them. A wheel without contact gets zeros.
    """
    wheels = wheel_names(model.npair)
    out = np.zeros((len(wheels), 3))
    geom_to_wheel = {model.geom(w).id: i for i, w in enumerate(wheels)}
    f6 = np.zeros(6)
    for k in range(data.ncon):
        c = data.contact[k]
        i = geom_to_wheel.get(int(c.geom[1]), geom_to_wheel.get(int(c.geom[0])))
        if i is None:
            continue
        mujoco.mj_contactForce(model, data, k, f6)
        frame = c.frame.reshape(3, 3)  # rows: normal, tangent1, tangent2 (world)
        f = frame.T @ f6[:3]           # force of geom[0] on geom[1], world frame
        out[i] += f if int(c.geom[1]) in geom_to_wheel else -f
    return out


def steps_per_period(period: float, dt_max: float) -> int:
    """Smallest n with T / n <= dt_max, so a gait period is an integer number of steps."""
    require_positive("period", period)
    require_positive("dt_max", dt_max)
    return max(1, math.ceil(period / dt_max - 1e-9))
