"""Wheeled chains of N links as MjSpecs: the structure of models/snake.xml, generalised to any N.

:func:`chain_spec` keeps everything in snake.xml that does not depend on N (options, default
classes, floor, light, the body link ``link0`` with its planar root joints and ``wheel0``), deletes
the side links, contact pairs, actuators and sensors, and adds them again for N links from the
file's own elements as templates. Nothing numeric is restated here: a change to snake.xml reaches
every chain. For N = 3 the rebuilt spec compiles to the file's model (tests/test_mujoco_chain.py),
so the programmatic path is checked against the readable one.

Numbering is analytic.robot's: link 0 is the body link, links 1 .. N-1 the others head to tail,
joint phi_j (j = 1 .. N-1) joins the j-th and (j+1)-th link counted from the head. Each non-body
link hangs off its neighbour towards the body link: a link ahead of it has its frame at its rear
joint and extends along +x on a hinge about -z (heading = parent's - phi_j), a link behind it has
its frame at its front joint and extends along -x on a hinge about +z (heading = parent's + phi_j).
For N = 3 this is snake.xml: link1 in front on phi1 (-z), link2 behind on phi2 (+z).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from analytic.robot import MAX_LINKS, body_spatial_index, spatial_order


def q_joints(n_links: int) -> tuple[str, ...]:
    """Joints whose qpos are q = (x, y, theta, phi_1 .. phi_{N-1}), in that order."""
    return ("x", "y", "theta") + shape_joints(n_links)


def shape_joints(n_links: int) -> tuple[str, ...]:
    return tuple(f"phi{j}" for j in range(1, n_links))


def lift_joints(n_links: int) -> tuple[str, ...]:
    return tuple(f"z{i}" for i in range(n_links))


def spin_joints(n_links: int) -> tuple[str, ...]:
    return tuple(f"spin{i}" for i in range(n_links))


def wheel_names(n_links: int) -> tuple[str, ...]:
    """Wheel i's body, geom and contact pair; its force sensor is ``wheel{i}_force``."""
    return tuple(f"wheel{i}" for i in range(n_links))


def link_names(n_links: int) -> tuple[str, ...]:
    return tuple(f"link{i}" for i in range(n_links))


@dataclass(frozen=True)
class SideLink:
    """A non-body link's place in the kinematic tree.

    link: its number i; parent: the neighbouring link towards the body link; joint: j of phi_j
    between them; sign: +1 for a link ahead of the body link (extends along its frame's +x from its
    rear joint), -1 for one behind it (extends along -x from its front joint).
    """

    link: int
    parent: int
    joint: int
    sign: float


def chain_layout(n_links: int) -> list[SideLink]:
    """The non-body links in build order (parents first): the ones ahead outwards, then the ones behind."""
    if not 2 <= n_links <= MAX_LINKS:
        raise ValueError(f"a chain needs 2 to {MAX_LINKS} links, got {n_links!r}")
    order, b = spatial_order(n_links), body_spatial_index(n_links)
    ahead = [SideLink(order[s], order[s + 1], s + 1, 1.0) for s in range(b - 1, -1, -1)]
    behind = [SideLink(order[s], order[s - 1], s, -1.0) for s in range(b + 1, n_links)]
    return ahead + behind


def joint_distal_links(n_links: int) -> dict[int, list[int]]:
    """For each joint j, the links it swings (away from the body link), nearest first."""
    order, b = spatial_order(n_links), body_spatial_index(n_links)
    out = {}
    for j in range(1, n_links):
        out[j] = [order[s] for s in range(j - 1, -1, -1)] if j <= b else [order[s] for s in range(j, n_links)]
    return out


# Attributes copied from snake.xml's elements onto the ones added for other links.
_PAIR_ATTRS = ("condim", "friction", "solref", "solreffriction", "solimp", "margin", "gap")
_SENSOR_ATTRS = ("type", "objtype", "reftype", "intprm", "datatype", "needstage", "dim", "cutoff", "noise")
_ACTUATOR_ATTRS = ("gaintype", "gainprm", "biastype", "biasprm", "dyntype", "dynprm", "trntype", "gear",
                   "ctrllimited", "ctrlrange", "forcelimited", "forcerange")
_INERTIAL_ATTRS = ("mass", "ipos", "iquat", "inertia", "explicitinertial")


def _snapshot(element, attrs: tuple[str, ...]) -> dict:
    """Values of ``attrs`` (arrays copied, so they outlive the element's deletion)."""
    return {a: np.array(v) if isinstance(v := getattr(element, a), np.ndarray) else v for a in attrs}


def _restore(element, values: dict) -> None:
    for a, v in values.items():
        setattr(element, a, v)


def _classname(element) -> str:
    return element.classname.name


def chain_spec(spec: mujoco.MjSpec, n_links: int) -> mujoco.MjSpec:
    """Rebuild snake.xml's spec (as loaded, unedited) as a chain of ``n_links``, in place; returns it.

    The structure of every added link copies link1/wheel1 of the file (same classes, element order
    and inertial template as link0/wheel0); values (positions, masses, gains, friction) are left to
    snake_mj.mujoco_engine.model.apply_robot. Elements come in the file's order, so N = 3 reproduces it exactly.
    """
    layout = chain_layout(n_links)
    tmpl = {
        "pair": _snapshot(spec.pair("wheel0"), _PAIR_ATTRS),
        "force": _snapshot(spec.sensor("wheel0_force"), _SENSOR_ATTRS),
        "tau": _snapshot(spec.sensor("tau1"), _SENSOR_ATTRS),
        "servo": (_classname(spec.actuator("phi1_servo")), _snapshot(spec.actuator("phi1_servo"), _ACTUATOR_ATTRS)),
        "rate": (_classname(spec.actuator("phi1_rate")), _snapshot(spec.actuator("phi1_rate"), _ACTUATOR_ATTRS)),
        "link": _snapshot(spec.body("link0"), _INERTIAL_ATTRS),
        "wheel": _snapshot(spec.body("wheel0"), _INERTIAL_ATTRS),
        "classes": {k: _classname(e) for k, e in (("yaw", spec.joint("phi1")), ("lift", spec.joint("z1")),
                                                    ("spin", spec.joint("spin1")), ("rod", spec.geom("rod1")),
                                                    ("wheel", spec.geom("wheel1")))},
        "childclass": spec.body("link0").childclass,
        "floor": spec.sensor("wheel0_force").objname,
        "side_half_length": 0.5 * float(np.linalg.norm(spec.geom("rod1").fromto[3:] - spec.geom("rod1").fromto[:3])),
    }
    for name in ("link1", "link2"):
        spec.delete(spec.body(name))
    for elements in (spec.pairs, spec.sensors, spec.actuators):
        for e in list(elements):
            spec.delete(e)

    cls = {k: spec.find_default(v) for k, v in tmpl["classes"].items()}
    for side in layout:
        i = side.link
        body = spec.body(f"link{side.parent}").add_body(name=f"link{i}")
        body.childclass = tmpl["childclass"]
        body.add_joint(cls["yaw"], name=f"phi{side.joint}", axis=[0.0, 0.0, -side.sign])
        body.add_joint(cls["lift"], name=f"z{i}")
        _restore(body, tmpl["link"])
        body.add_geom(cls["rod"], name=f"rod{i}")
        wheel = body.add_body(name=f"wheel{i}")
        wheel.childclass = tmpl["childclass"]
        wheel.add_joint(cls["spin"], name=f"spin{i}")
        _restore(wheel, tmpl["wheel"])
        wheel.add_geom(cls["wheel"], name=f"wheel{i}")

    for w in wheel_names(n_links):
        _restore(spec.add_pair(name=w, geomname1=tmpl["floor"], geomname2=w), tmpl["pair"])
    for kind in ("servo", "rate"):
        default, values = tmpl[kind]
        for j in shape_joints(n_links):
            _restore(spec.add_actuator(spec.find_default(default), name=f"{j}_{kind}", target=j), values)
    for w in wheel_names(n_links):
        _restore(spec.add_sensor(name=f"{w}_force", objname=tmpl["floor"], refname=w), tmpl["force"])
    for j in range(1, n_links):
        _restore(spec.add_sensor(name=f"tau{j}", objname=f"phi{j}"), tmpl["tau"])
    # The file's own lengths until apply_robot writes a robot's: the body link's and link1's.
    h, l = spec.geom("rod0").fromto[3], tmpl["side_half_length"]
    place_links(spec, np.r_[h, np.full(n_links - 1, l)], np.zeros(n_links))
    return spec


def place_links(spec: mujoco.MjSpec, half_lengths: np.ndarray, axles: np.ndarray) -> np.ndarray:
    """Joint positions, rods, wheels and inertial frames of a chain spec (analytic.robot.link_geometry).

    A side link's frame sits at its joint, at the parent's end (the body link's at +-h from its
    centre, another side link's at 2 L from its frame); its centre is sign L along x, its wheel
    ``axle`` further towards the head (+x in every link frame). The inertial frame goes to the
    centre (apply_robot shifts it for an offset wheel). Returns each link's centre x in its frame.
    """
    L = np.asarray(half_lengths, dtype=float)
    centre = np.zeros(len(L))
    spec.geom("rod0").fromto = [-L[0], 0.0, 0.0, L[0], 0.0, 0.0]
    for side in chain_layout(len(L)):
        i, sign = side.link, side.sign
        centre[i] = sign * L[i]
        reach = L[0] if side.parent == 0 else 2.0 * L[side.parent]
        spec.body(f"link{i}").pos = [sign * reach, 0.0, 0.0]
        spec.geom(f"rod{i}").fromto = [0.0, 0.0, 0.0, 2.0 * centre[i], 0.0, 0.0]
    for i in range(len(L)):
        spec.body(f"link{i}").ipos = [centre[i], 0.0, 0.0]
        spec.body(f"wheel{i}").pos = [centre[i] + axles[i], 0.0, 0.0]
    return centre


def load_chain_spec(path: str | Path, n_links: int, rebuild: bool | None = None) -> mujoco.MjSpec:
    """snake.xml as an MjSpec with the structure of ``n_links`` links.

    rebuild: None (default) uses the file as it is for N = 3 and rebuilds otherwise; True rebuilds
    also for N = 3 (the programmatic builder, for checking it against the file).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"MuJoCo model not found: {path}")
    spec = mujoco.MjSpec.from_file(str(path))
    if rebuild or (rebuild is None and n_links != 3):
        chain_spec(spec, n_links)
    return spec
