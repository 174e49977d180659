"""A prototype of the snake in MuJoCo: each idealisation of the paper switchable on its own.

The paper's robot (Sections 2-4) has massless point wheels, N_i = m_i g whatever the motion (centres
of mass on the ground, Delta z << l, Section 4) and a shape prescribed exactly (Eq. 9). The MuJoCo
model of models/snake.xml shares these idealisations (vertical slide per link, roll/pitch locked,
0.01 g wheels, stiff servos). :class:`PrototypeOptions` relaxes them one at a time:

* ``free_chain``: link 0 on a free joint, no vertical slides: the chain stands on its wheels and,
  its joints being vertical hinges, is one rigid body in roll and pitch, so the normal forces follow
  the accelerations of the centres of mass (the coupling the paper leaves out, its Section 6).
* ``track``: a wheel pair per link at +-track/2 along the link's lateral axis (wheels ``wheel{i}l``,
  ``wheel{i}r``: left = +y of the link frame), each with its own axle, contact pair and sensor.
* ``com_height``: Delta z, the link's centre of mass (wheels included) above its axle.
* ``wheel_radius``, ``wheel_mass``, ``wheel_spin_inertia``: real wheels; their spin inertia resists
  rolling accelerations along the link.
* ``servo_torque_limit``: the joint's total servo torque clamped (joint ``actfrcrange``).
* ``servo_bandwidth``: a finite tracker, kp = J w^2, kv = 2 zeta J w (zeta = SERVO_DAMPING_RATIO).

Each link's total mass m_i and yaw inertia I_i about the vertical through its centre stay the
robot's, so the hybrid model is compared like for like. :func:`build_prototype_model` edits today's
spec (model.load_spec + model.apply_robot) through MjSpec; the ideal preset is model.build_model
itself. :class:`ModelLayout` gives the addresses the runner needs for either kind of model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from analytic.robot import Robot, as_chain
from snake_mj.mujoco_engine.chain_model import (
    lift_joints,
    link_names,
    shape_joints,
    wheel_names,
)
from snake_mj.mujoco_engine.model import MODEL_PATH, ModelOptions, apply_robot, build_model, joint_inertias, load_spec
from snake_mj.prototype_options import (  # noqa: F401 (re-exported: the options are this module's input)
    FREE_CHAIN_IMPEDANCE,
    SERVO_DAMPING_RATIO,
    SERVO_STEP,
    PrototypeOptions,
    max_servo_bandwidth,
    xml_wheel_radius,
)

#: Name of link 0's free joint (free_chain).
ROOT_JOINT = "root"
#: Attributes copied from a wheel's contact pair / force sensor onto its pair partner's.
_PAIR_COPY = ("condim", "friction", "solref", "solreffriction", "solimp", "margin", "gap")
_SENSOR_COPY = ("type", "objtype", "reftype", "intprm", "datatype", "needstage", "dim", "cutoff", "noise")


def pair_wheel_names(n_links: int, paired: bool) -> list[list[str]]:
    """Per link, the names of its wheels (body, geom, pair; sensor ``{name}_force``; axle ``spin`` + suffix)."""
    return [[f"{w}l", f"{w}r"] if paired else [w] for w in wheel_names(n_links)]


def build_prototype_model(robot: Robot, prototype: PrototypeOptions | None = None,
                          options: ModelOptions | None = None, path: str | Path = MODEL_PATH) -> mujoco.MjModel:
    """Compile the MuJoCo model of ``robot`` with the idealisations ``prototype`` keeps (any N links).

    The ideal preset (or None) is model.build_model itself. Otherwise today's spec with the robot
    applied (model.load_spec, model.apply_robot) is edited: running gear (:func:`_running_gear`),
    then the servos (:func:`_servos`).
    """
    prototype = prototype if prototype is not None else PrototypeOptions()
    if not isinstance(prototype, PrototypeOptions):
        raise TypeError(f"prototype must be a PrototypeOptions, got {type(prototype).__name__}")
    if prototype.is_ideal:
        return build_model(robot, options, path)
    n = as_chain(robot).n_links
    spec = load_spec(path, n, True if options is not None and options.rebuild else None)
    apply_robot(spec, robot, options)
    if prototype.running_gear:
        _running_gear(spec, robot, prototype)
    _servos(spec, robot, prototype)
    model = spec.compile()
    if prototype.free_chain:
        _equal_tyres(spec, model)
        _split_solve_impedance(spec, model)
        model = spec.compile()
    return model


def _split_solve_impedance(spec: mujoco.MjSpec, model: mujoco.MjModel) -> None:
    """A free chain's wheel contacts at constant impedance d = FREE_CHAIN_IMPEDANCE, in place.

    The main solve is in effect frictionless (impratio 1e-6) and the noslip pass adds the friction with
    the normal forces held, so the roll/pitch moment of the friction about the raised centres of mass
    (H = r + Delta z) never reaches that step's normal forces. They catch up through the penetrations
    only: a soft row gives f = d (m a_ref - ...) (a_ref = -b v - k r), so a load transfer dN that the
    solve does not see needs a penetration difference dr ~ (dN / N) d / (1 - d) r_0 across the track
    (r_0: the rest penetration). At d = 0.95 that is 19 x dN / N: on the shifted circle at omega = 10
    (rung a, H = 0.02 m) the lighter wheels sat at 0.01 um of their 3-5 um, left the floor for a step
    now and then ("wheel_hops") and the others took their load (N_i / (m_i g) 0.46 .. 1.76 in one-step
    spikes; models/README.md, scripts/study_free_chain_contacts.py). At d = 0.5 the factor is 1: hops
    need dN ~ N. solreffriction's time constant is scaled by d_xml / d so b = 2 / (dmax tc) of the
    friction rows, and with it the noslip pass's deadbeat target, stays the XML's.
    """
    d = FREE_CHAIN_IMPEDANCE
    for k in range(model.npair):
        pair = spec.pair(model.pair(k).name)
        dmax = float(pair.solimp[1])
        pair.solimp = [d, d, *list(pair.solimp)[2:]]
        pair.solreffriction = [pair.solreffriction[0] * dmax / d, pair.solreffriction[1]]


def _equal_tyres(spec: mujoco.MjSpec, model: mujoco.MjModel) -> None:
    """Give every wheel contact of a free chain the same stiffness in force per penetration, in place.

    MuJoCo's soft contacts are mass-normalised: at rest the force is k r / R with k = 1 / (dmax tc zeta)^2
    from solref's timeconst tc and R ~ (1 - d) / d times the wheel body's inverse weight w (body_invweight0,
    the straight chain). A side wheel, far from the free joint, has a larger w than one of link 0, so equal
    solrefs made a softer tyre of it and a straight chain at rest put 1.18 m_0 g on link 0 and 0.91 m_i g on
    the others. tc_k = tc sqrt(w_max / w_k) makes k_k / w_k equal (never stiffer than the XML's tyre): the
    static load splits as on equal springs (tests/test_prototype.py).
    """
    layout = ModelLayout.of(model)
    w = model.body_invweight0[layout.wheel_body, 0]
    for k, name in enumerate(layout.wheels):
        pair = spec.pair(name)
        pair.solref = [pair.solref[0] * math.sqrt(w.max() / w[k]), pair.solref[1]]


def _running_gear(spec: mujoco.MjSpec, robot: Robot, p: PrototypeOptions) -> None:
    """Wheels, masses and root joints of the prototype, in place (after apply_robot placed the links).

    Wheel: mass m_w, spin inertia I_s about its axle (local y), I_d = I_s / 2 + m_w (r/2)^2 / 12 about a
    diameter (a disc r/2 wide); the contact geom stays a sphere of radius r (a point contact under the
    axle at any roll). Link i + its n_w wheels: mass m_i, centre of mass at the link's centre, Delta z
    above the axle, I_i about the vertical there (parallel axes: the rod's centre of mass balances offset
    wheels). The rod's roll inertia is a slab as wide as the track (only a free chain rolls).
    """
    ch = as_chain(robot)
    n, paired = ch.n_links, p.track is not None
    r = p.radius()
    names = pair_wheel_names(n, paired)
    offsets = [0.5 * p.track, -0.5 * p.track] if paired else [0.0]
    for i, (link, wheel) in enumerate(zip(link_names(n), wheel_names(n))):
        lb, wb = spec.body(link), spec.body(wheel)
        m_w = p.wheel_mass if p.wheel_mass is not None else wb.mass  # apply_robot wrote the XML's share
        i_s = p.wheel_spin_inertia if p.wheel_spin_inertia is not None else 0.5 * m_w * r * r
        i_d = 0.5 * i_s + m_w * (0.5 * r) ** 2 / 12.0
        axle_pos = np.array(wb.pos, dtype=float)  # (centre + axle, 0, 0) in the link frame (place_links)
        centre = axle_pos[0] - ch.axles[i]
        m_rod = ch.masses[i] - len(offsets) * m_w
        if m_rod <= 0:
            raise ValueError(f"wheel_mass: link {i} weighs {ch.masses[i]:g} kg, its {len(offsets)} wheel(s) "
                             f"{len(offsets) * m_w:g} kg")
        shift = len(offsets) * m_w * ch.axles[i] / m_rod
        z_rod = ch.masses[i] * p.com_height / m_rod
        i_rod = ch.inertias[i] - len(offsets) * i_d - m_w * sum(ch.axles[i] ** 2 + y * y for y in offsets) \
            - m_rod * shift ** 2
        if i_rod <= 0:
            raise ValueError(f"link {i} is too short for its wheels (I_i = {ch.inertias[i]:.3g} kg m^2 <= the "
                             f"wheels' share): lower wheel_mass or track")
        roll = m_rod * p.track ** 2 / 12.0 if paired else lb.inertia[0] / lb.inertia[2] * i_rod
        lb.mass, lb.inertia, lb.ipos = m_rod, [roll, i_rod, i_rod], [centre - shift, 0.0, z_rod]
        _wheels(spec, i, names[i], offsets, axle_pos, r, m_w, [i_d, i_s, i_d])
    if spec.body("link0").pos[2] != r:
        spec.body("link0").pos = [*spec.body("link0").pos[:2], r]  # wheels just touching at qpos = 0
    if p.free_chain:
        for j in ("x", "y", "theta") + lift_joints(n):
            spec.delete(spec.joint(j))
        spec.body("link0").add_freejoint(name=ROOT_JOINT)


def _wheels(spec: mujoco.MjSpec, i: int, names: list[str], offsets: list[float], axle_pos: np.ndarray,
            r: float, m_w: float, inertia: list[float]) -> None:
    """Link i's wheel(s): the XML's wheel{i} renamed (and moved) to the first, copies for the second."""
    old = f"wheel{i}"
    wb, geom, pair, sensor, spin = (spec.body(old), spec.geom(old), spec.pair(old), spec.sensor(f"{old}_force"),
                                    spec.joint(f"spin{i}"))
    pair_vals = {a: np.array(getattr(pair, a)) if isinstance(getattr(pair, a), np.ndarray) else getattr(pair, a)
                 for a in _PAIR_COPY}
    sensor_vals = {a: np.array(getattr(sensor, a)) if isinstance(getattr(sensor, a), np.ndarray)
                   else getattr(sensor, a) for a in _SENSOR_COPY}
    floor = pair.geomname1
    joint_class, geom_class = spin.classname.name, geom.classname.name
    for k, (name, y) in enumerate(zip(names, offsets)):
        if k == 0:
            body = wb
            body.name, geom.name, spin.name = name, name, f"spin{i}{name[len(old):]}"
            pair.name, pair.geomname2 = name, name
            sensor.name, sensor.refname = f"{name}_force", name
        else:
            body = spec.body(f"link{i}").add_body(name=name)
            body.childclass = wb.childclass
            body.add_joint(spec.find_default(joint_class), name=f"spin{i}{name[len(old):]}")
            g = body.add_geom(spec.find_default(geom_class), name=name)
            g.size = geom.size
            new_pair = spec.add_pair(name=name, geomname1=floor, geomname2=name)
            for a, v in pair_vals.items():
                setattr(new_pair, a, v)
            new_sensor = spec.add_sensor(name=f"{name}_force", objname=floor, refname=name)
            for a, v in sensor_vals.items():
                setattr(new_sensor, a, v)
        body.pos = [axle_pos[0], y, axle_pos[2]]
        body.mass, body.inertia, body.ipos = m_w, inertia, [0.0, 0.0, 0.0]
        spec.geom(name).size = [r, 0.0, 0.0]


def _servos(spec: mujoco.MjSpec, robot: Robot, p: PrototypeOptions) -> None:
    """Finite bandwidth (kp = J w^2, kv = 2 zeta J w per joint) and the joint torque limit, in place."""
    n = as_chain(robot).n_links
    for j, J in zip(shape_joints(n), joint_inertias(robot)):
        if p.servo_bandwidth is not None:
            w = p.servo_bandwidth
            kp, kv = J * w * w, 2.0 * SERVO_DAMPING_RATIO * J * w
            servo, rate = spec.actuator(f"{j}_servo"), spec.actuator(f"{j}_rate")
            servo.gainprm[0], servo.biasprm[1] = kp, -kp
            rate.gainprm[0], rate.biasprm[2] = kv, -kv
        if p.servo_torque_limit is not None:
            joint = spec.joint(j)
            joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
            joint.actfrcrange = [-p.servo_torque_limit, p.servo_torque_limit]


@dataclass(frozen=True)
class ModelLayout:
    """Addresses into a compiled snake model, ideal or prototype (N links, W wheels).

    free: whether link 0 hangs on a free joint (root_qpos: its 7 qpos, root_dof: its 6 dofs), else the
        planar slides (q_qpos, q_dof: x, y, theta). phi_qpos, phi_dof: the shape joints.
    lift_qpos: the vertical slides (empty on a free chain).
    wheel_link: (W,) the link each wheel belongs to; wheels, spin_dof, force_adr, wheel_radius,
        wheel_body: per wheel. link_body: per link. ctrl_pos, ctrl_vel: the servos; tau_adr: tau sensors.
    torque_limit: (N - 1,) the joints' actfrcrange upper bound, inf where unlimited.
    """

    n_links: int
    free: bool
    q_qpos: np.ndarray
    q_dof: np.ndarray
    root_qpos: np.ndarray
    root_dof: np.ndarray
    phi_qpos: np.ndarray
    phi_dof: np.ndarray
    lift_qpos: np.ndarray
    wheels: tuple[str, ...]
    wheel_link: np.ndarray
    spin_dof: np.ndarray
    force_adr: np.ndarray
    wheel_radius: np.ndarray
    wheel_body: np.ndarray
    link_body: np.ndarray
    ctrl_pos: np.ndarray
    ctrl_vel: np.ndarray
    tau_adr: np.ndarray
    torque_limit: np.ndarray

    @classmethod
    def of(cls, model: mujoco.MjModel) -> ModelLayout:
        n = model.nu // 2 + 1  # a position and a velocity servo per joint
        paired = model.npair == 2 * n
        free = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT) >= 0
        names = pair_wheel_names(n, paired)
        wheels = tuple(w for ws in names for w in ws)
        wheel_link = np.array([i for i, ws in enumerate(names) for _ in ws])
        spins = tuple(f"spin{i}{w[len(f'wheel{i}'):]}" for i, ws in enumerate(names) for w in ws)

        def qadr(xs):
            return np.array([model.joint(x).qposadr[0] for x in xs], dtype=int)

        def dadr(xs):
            return np.array([model.joint(x).dofadr[0] for x in xs], dtype=int)

        joints = shape_joints(n)
        root = model.joint(ROOT_JOINT) if free else None
        limit = np.array([model.jnt_actfrcrange[model.joint(j).id, 1] if model.jnt_actfrclimited[model.joint(j).id]
                          else math.inf for j in joints])
        return cls(
            n_links=n, free=free,
            q_qpos=np.array([], dtype=int) if free else qadr(("x", "y", "theta")),
            q_dof=np.array([], dtype=int) if free else dadr(("x", "y", "theta")),
            root_qpos=root.qposadr[0] + np.arange(7) if free else np.array([], dtype=int),
            root_dof=root.dofadr[0] + np.arange(6) if free else np.array([], dtype=int),
            phi_qpos=qadr(joints), phi_dof=dadr(joints),
            lift_qpos=np.array([], dtype=int) if free else qadr(lift_joints(n)),
            wheels=wheels, wheel_link=wheel_link, spin_dof=dadr(spins),
            force_adr=np.array([model.sensor(f"{w}_force").adr[0] for w in wheels]),
            wheel_radius=np.array([model.geom(w).size[0] for w in wheels]),
            wheel_body=np.array([model.body(w).id for w in wheels]),
            link_body=np.array([model.body(x).id for x in link_names(n)]),
            ctrl_pos=np.array([model.actuator(f"{j}_servo").id for j in joints]),
            ctrl_vel=np.array([model.actuator(f"{j}_rate").id for j in joints]),
            tau_adr=np.array([model.sensor(f"tau{j}").adr[0] for j in range(1, n)]),
            torque_limit=limit,
        )


def yaw_and_rate(quat: np.ndarray, omega_local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """theta = atan2(R_10, R_00), the heading of the body x-axis projected on the ground, and its rate.

    quat: (S, 4) MuJoCo (w, x, y, z); omega_local: (S, 3) angular velocity in the body frame (MuJoCo's
    free-joint qvel[3:6]). Rdot = R [omega]_x, so Rdot_00 = R_01 w_z - R_02 w_y, Rdot_10 = R_11 w_z - R_12 w_y,
    and d/dt atan2(R_10, R_00) = (R_00 Rdot_10 - R_10 Rdot_00) / (R_00^2 + R_10^2). Wrapped to (-pi, pi].
    """
    w, x, y, z = quat.T
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    wy, wz = omega_local[:, 1], omega_local[:, 2]
    d00, d10 = r01 * wz - r02 * wy, r11 * wz - r12 * wy
    return np.arctan2(r10, r00), (r00 * d10 - r10 * d00) / (r00 * r00 + r10 * r10)


__all__ = ["PrototypeOptions", "ModelLayout", "build_prototype_model", "pair_wheel_names", "yaw_and_rate",
           "xml_wheel_radius", "SERVO_DAMPING_RATIO", "SERVO_STEP", "max_servo_bandwidth", "ROOT_JOINT",
           "FREE_CHAIN_IMPEDANCE"]
