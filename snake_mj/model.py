"""The MuJoCo model of the three-link snake: models/snake.xml with any RobotParams applied.

The XML is the one source of truth for the model's structure and for the paper's default robot;
:func:`build_model` edits its values (h, l, m_i, mu_i, g of Sections 2-4) through ``mujoco.MjSpec``
and compiles. :class:`SnakeIndex` gives named addresses into qpos/qvel/ctrl/sensordata so the
simulator never hard-codes raw indices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from analytic.robot import RobotParams
from analytic.validation import require_positive


def _model_path() -> Path:
    """models/snake.xml of the repository (editable install), else the copy installed with the package."""
    repo = Path(__file__).resolve().parent.parent / "models" / "snake.xml"
    if repo.is_file():
        return repo
    from importlib.resources import files

    return Path(str(files("snake_mj.models") / "snake.xml"))


#: models/snake.xml, the one MJCF of the robot.
MODEL_PATH = _model_path()

#: Joints whose qpos are the paper's q = (x, y, theta, phi1, phi2), in that order (Section 2).
Q_JOINTS = ("x", "y", "theta", "phi1", "phi2")
#: The vertical slides (one per link) and wheel axles: MuJoCo-only degrees of freedom.
LIFT_JOINTS = ("z0", "z1", "z2")
SPIN_JOINTS = ("spin0", "spin1", "spin2")
#: Wheel geoms, contact pairs and force sensors, indexed by wheel i = 0, 1, 2.
WHEELS = ("wheel0", "wheel1", "wheel2")
LINKS = ("link0", "link1", "link2")

# The paper's robot as written in the XML: gains there are tuned for its side-link inertia.
_DEFAULT = RobotParams()


@dataclass(frozen=True)
class ModelOptions:
    """Solver and contact settings that override the XML (None keeps the XML's value).

    noslip_iterations: post-solve iterations that remove sticking-wheel creep (0 disables).
    impratio: ratio of frictional to normal constraint impedance.
    solref, solreffriction: (timeconst [s], dampratio) of the wheel contacts' normal and friction rows.
    kp, kv: servo gains [N m/rad], [N m s/rad] for the paper's robot; build_model scales them by
        the side links' joint inertia so bandwidth and damping ratio do not change with RobotParams.
    """

    noslip_iterations: int | None = None
    impratio: float | None = None
    solref: tuple[float, float] | None = None
    solreffriction: tuple[float, float] | None = None
    kp: float | None = None
    kv: float | None = None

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


def load_spec(path: str | Path = MODEL_PATH) -> mujoco.MjSpec:
    """The MJCF of the paper's robot as an editable MjSpec."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"MuJoCo model not found: {path}")
    return mujoco.MjSpec.from_file(str(path))


def _joint_inertia(robot: RobotParams) -> float:
    """Mean side-link inertia about its joint, m l^2/3 + m l^2 = 4 m l^2/3 (Table 1, M_ss)."""
    return 4.0 / 3.0 * 0.5 * (robot.m1 + robot.m2) * robot.l**2


def apply_robot(spec: mujoco.MjSpec, robot: RobotParams, options: ModelOptions | None = None) -> None:
    """Write RobotParams (and ModelOptions) into the spec, in place.

    Geometry (Eq. 1): joint 1 at +h on link 0's axis, joint 2 at -h; side-link centres and wheels
    at l from their joint. Mass: each link + its wheel weighs m_i; the link's inertia about the
    vertical is set so that link + wheel have I_i = m_i L^2/3 (L = h or l, uniform rods, Section 3).
    The wheels keep the XML's share of the link mass and their radius.
    """
    options = options or ModelOptions()
    h, l = robot.h, robot.l  # noqa: E741 - the paper's symbol
    masses, halves = robot.masses, (h, l, l)

    # Geometry. Link 1 extends along +x of its frame, link 2 along -x (models/snake.xml).
    spec.body("link1").pos = [h, 0.0, 0.0]
    spec.body("link2").pos = [-h, 0.0, 0.0]
    spec.geom("rod0").fromto = [-h, 0.0, 0.0, h, 0.0, 0.0]
    for i, sign in ((1, 1.0), (2, -1.0)):
        spec.geom(f"rod{i}").fromto = [0.0, 0.0, 0.0, sign * 2 * l, 0.0, 0.0]
        spec.body(f"link{i}").ipos = [sign * l, 0.0, 0.0]
        spec.body(f"wheel{i}").pos = [sign * l, 0.0, 0.0]

    # Mass and inertia.
    for i, (link, wheel) in enumerate(zip(LINKS, WHEELS)):
        lb, wb = spec.body(link), spec.body(wheel)
        frac = wb.mass / (lb.mass + wb.mass)  # the wheel's share, as written in the XML
        r = spec.geom(wheel).size[0]
        m_w = frac * masses[i]
        i_w = 0.4 * m_w * r * r  # solid sphere
        i_rod = masses[i] * halves[i] ** 2 / 3.0 - i_w
        if i_rod <= 0:
            raise ValueError(f"link {i} is too short for its wheel (I = m L^2/3 <= wheel inertia)")
        wb.mass, wb.inertia = m_w, [i_w, i_w, i_w]
        roll = lb.inertia[0] / lb.inertia[2]  # roll is locked: Ixx only needs to be valid
        lb.mass, lb.inertia = masses[i] - m_w, [roll * i_rod, i_rod, i_rod]

    # Friction: isotropic mu_i on wheel i's pair (the axle makes the longitudinal direction free).
    for i, w in enumerate(WHEELS):
        pair = spec.pair(w)
        pair.friction = [robot.mus[i], robot.mus[i], 0.0, 0.0, 0.0]
        if options.solref is not None:
            pair.solref = list(options.solref)
        if options.solreffriction is not None:
            pair.solreffriction = list(options.solreffriction)

    spec.option.gravity = [0.0, 0.0, -robot.g]
    if options.noslip_iterations is not None:
        spec.option.noslip_iterations = options.noslip_iterations
    if options.impratio is not None:
        spec.option.impratio = options.impratio

    # Servo gains: kp, kv given for the paper's robot, scaled with the joint inertia.
    scale = _joint_inertia(robot) / _joint_inertia(_DEFAULT)
    for j in ("phi1", "phi2"):
        servo, rate = spec.actuator(f"{j}_servo"), spec.actuator(f"{j}_rate")
        kp = (options.kp if options.kp is not None else servo.gainprm[0]) * scale
        kv = (options.kv if options.kv is not None else rate.gainprm[0]) * scale
        servo.gainprm[0], servo.biasprm[1] = kp, -kp  # position actuator: force = kp (u - q)
        rate.gainprm[0], rate.biasprm[2] = kv, -kv    # velocity actuator: force = kv (u - qdot)


def build_model(robot: RobotParams | None = None, options: ModelOptions | None = None,
                path: str | Path = MODEL_PATH) -> mujoco.MjModel:
    """Compile models/snake.xml for ``robot`` (default: the paper's robot, Section 5)."""
    robot = robot if robot is not None else RobotParams()
    if not isinstance(robot, RobotParams):
        raise TypeError(f"robot must be a RobotParams, got {type(robot).__name__}")
    spec = load_spec(path)
    apply_robot(spec, robot, options)
    return spec.compile()


@dataclass(frozen=True)
class SnakeIndex:
    """Named addresses into a compiled snake model (dm_control-style, no magic numbers).

    q_qpos, q_dof: qpos / qvel addresses of (x, y, theta, phi1, phi2).
    lift_qpos, spin_dof: the vertical slides' qpos and wheel axles' qvel addresses (wheel order).
    ctrl_pos, ctrl_vel: ctrl indices of the phi1/phi2 position and velocity servos.
    force_adr: sensordata address of each wheel's (found, fx, fy, fz) block (world frame).
    tau_adr: sensordata addresses of tau1, tau2.
    wheel_radius: r of each wheel [m].
    """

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

    @classmethod
    def of(cls, model: mujoco.MjModel) -> SnakeIndex:
        def qadr(names):
            return np.array([model.joint(n).qposadr[0] for n in names])

        def dadr(names):
            return np.array([model.joint(n).dofadr[0] for n in names])

        def sadr(name):
            return int(model.sensor(name).adr[0])

        return cls(
            q_qpos=qadr(Q_JOINTS), q_dof=dadr(Q_JOINTS), lift_qpos=qadr(LIFT_JOINTS),
            spin_dof=dadr(SPIN_JOINTS),
            ctrl_pos=np.array([model.actuator(f"{j}_servo").id for j in ("phi1", "phi2")]),
            ctrl_vel=np.array([model.actuator(f"{j}_rate").id for j in ("phi1", "phi2")]),
            force_adr=np.array([sadr(f"{w}_force") for w in WHEELS]),
            tau_adr=np.array([sadr("tau1"), sadr("tau2")]),
            wheel_radius=np.array([model.geom(w).size[0] for w in WHEELS]),
            wheel_body=np.array([model.body(w).id for w in WHEELS]),
        )


def wheel_contact_forces(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The ground's force on each wheel in the world frame, (3, 3), from mj_contactForce.

    Independent of the sensors: used to check them. A wheel without contact gets zeros.
    """
    out = np.zeros((3, 3))
    geom_to_wheel = {model.geom(w).id: i for i, w in enumerate(WHEELS)}
    f6 = np.zeros(6)
    for k in range(data.ncon):
        c = data.contact[k]
        i = geom_to_wheel.get(int(c.geom[1]), geom_to_wheel.get(int(c.geom[0])))
        if i is None:
            continue
        mujoco.mj_contactForce(model, data, k, f6)
        frame = c.frame.reshape(3, 3)  # rows: normal, tangent1, tangent2 (world)
        f = frame.T @ f6[:3]           # force of geom[0] on geom[1], world frame
        out[i] += f if model.geom(int(c.geom[1])).name in WHEELS else -f
    return out


def steps_per_period(period: float, dt_max: float) -> int:
    """Smallest n with T / n <= dt_max, so a gait period is an integer number of steps."""
    require_positive("period", period)
    require_positive("dt_max", dt_max)
    return max(1, math.ceil(period / dt_max - 1e-9))
