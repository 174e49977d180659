"""What the MuJoCo prototype keeps of the paper's idealisations (:class:`PrototypeOptions`), as plain data.

The model builder is snake_mj.mujoco_engine.prototype (which re-exports these names). They live here, outside the
engine's package, so that a command of the hybrid engines reads its --model options (the load geometry of a wheel
pair, Section 6's coupled normal forces) without importing mujoco: 0.2 s of every command's start (issue 21).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from analytic.robot import LoadGeometry
from analytic.validation import require_finite, require_positive

#: Damping ratio of the finite-bandwidth servo: critically damped, the fastest tracker without overshoot.
SERVO_DAMPING_RATIO = 1.0
#: The longest MuJoCo step a run takes [s] (sim.SimOptions.dt_max's default, which every command uses; written out
#: because sim imports this module): the step a torque-limited servo must be resolvable at.
SERVO_STEP = 2e-4


def max_servo_bandwidth(dt: float = SERVO_STEP, zeta: float = SERVO_DAMPING_RATIO) -> float:
    """The bandwidth [rad/s] a torque-limited servo must stay below at MuJoCo step ``dt``:
    2 / ((zeta + sqrt(zeta^2 + 1)) dt), 4142 rad/s for the critically damped servo at 2e-4 s.

    Why (models/README.md, "The torque limit and the implicit servo"): under the discrete integrator MuJoCo takes the
    servo's gains implicitly (M + h kv + h^2 kp), stable at any bandwidth - unless the joint's torque limit clamps.
    The clamp is decided on the law at the start of the step and a clamped step applies +-T with no implicit terms,
    so a servo working across its limit is stepped explicitly: v' = v + h (-kp x - kv v) / J, x' = x + h v' on the
    error x, whose characteristic polynomial z^2 - (2 - (kv h + kp h^2) / J) z + (1 - kv h / J) has both roots in the
    unit circle (Jury) iff kv h < 2 J and kp h^2 + 2 kv h < 4 J. With kp = J w^2, kv = 2 zeta J w the second binds:
    (w h)^2 + 4 zeta (w h) < 4, i.e. w h < 2 / (zeta + sqrt(zeta^2 + 1)) = 0.828 (zeta = 1).
    Measured (mujoco 4.0.1, the prototype's 0.18 N m limit, shifted circle at 3.6 rad/s, dt = 2.0e-4 s): w = 1e4
    (w h = 2) ran its 200 periods without converging (72 s; Delta d / l 0.45 against 0.47); 3000 and 3200 rad/s
    converge in 5 and 8 periods. Below the bound a stiff servo can still chatter where the limit binds (w h from 0.68
    at 3.6 rad/s, from 0.1 at 10 rad/s did not converge in 30 periods): that is reported as not converged. Without a
    limit w h = 20 converges in two periods (no clamp, the implicit servo), so no bound applies there.
    """
    require_positive("dt", dt)
    return 2.0 / ((zeta + math.sqrt(zeta * zeta + 1.0)) * dt)




@dataclass(frozen=True)
class PrototypeOptions:
    """Which idealisations of the paper the MuJoCo model keeps (defaults: all of them, today's model).

    free_chain: link 0 on a free joint instead of the x/y/theta slides and the per-link vertical
        slides (roll and pitch free; needs a track).
    track: None - one wheel per link on its centre line; else a wheel pair at +-track/2 [m].
    com_height: Delta z, the link's centre of mass (wheels included) above its axle [m] (needs a free chain).
    wheel_radius: [m]; None keeps the XML's 0.01 m.
    wheel_mass: per wheel [kg]; None keeps the XML's negligible share of m_i.
    wheel_spin_inertia: about the axle [kg m^2]; None: a uniform disc, m r^2 / 2.
    servo_torque_limit: bound on |tau_j|, the total (position + velocity servo) joint torque [N m]; None: unlimited.
    servo_bandwidth: w [rad/s] of a finite tracker kp = J_j w^2, kv = 2 zeta J_j w (J_j: model.joint_inertias,
        zeta = SERVO_DAMPING_RATIO); None: the XML's stiff servo.
    """

    free_chain: bool = False
    track: float | None = None
    com_height: float = 0.0
    wheel_radius: float | None = None
    wheel_mass: float | None = None
    wheel_spin_inertia: float | None = None
    servo_torque_limit: float | None = None
    servo_bandwidth: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.free_chain, bool):
            raise ValueError(f"free_chain must be True or False, got {self.free_chain!r}")
        for name in ("track", "wheel_radius", "wheel_mass", "wheel_spin_inertia", "servo_torque_limit",
                     "servo_bandwidth"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, require_positive(name, getattr(self, name)))
        dz = require_finite("com_height", self.com_height)
        if dz < 0:
            raise ValueError(f"com_height must be >= 0 (the centre of mass above the axle), got {dz!r}")
        object.__setattr__(self, "com_height", dz)
        if self.free_chain and self.track is None:
            raise ValueError("free_chain needs track (a wheel pair per link): on one wheel per link a straight "
                             "chain stands on collinear contacts and rolls over")
        if self.servo_torque_limit is not None and self.servo_bandwidth is None:
            raise ValueError("servo_torque_limit needs servo_bandwidth: MuJoCo clamps the servo law at the start of "
                             "a step and applies the implicit end-of-step law otherwise, so the stiff servo chatters "
                             "across the limit (measured: |tau| several times the limit)")
        if self.servo_torque_limit is not None and self.servo_bandwidth >= max_servo_bandwidth():
            raise ValueError(f"servo_bandwidth {self.servo_bandwidth:g} rad/s with a servo torque limit is more than "
                             f"the MuJoCo step of {SERVO_STEP:g} s resolves: a clamped step takes the servo "
                             f"explicitly, stable for bandwidth x step < 2 / (zeta + sqrt(zeta^2 + 1)) = "
                             f"{max_servo_bandwidth() * SERVO_STEP:.3f}; the largest resolvable bandwidth is "
                             f"{math.floor(max_servo_bandwidth()):d} rad/s (or drop the torque limit)")
        if dz > 0 and not self.free_chain:
            raise ValueError("com_height > 0 needs free_chain (and a track): on the vertical slides each link's "
                             "weight rests on its own wheel whatever the height, and on one wheel per link a "
                             "straight chain's collinear contacts cannot hold a raised centre of mass")

    @classmethod
    def ideal(cls) -> PrototypeOptions:
        """The paper's idealisations: today's model, bit for bit."""
        return cls()

    @classmethod
    def prototype(cls) -> PrototypeOptions:
        """A tabletop build of the paper's robot (0.2 m, 0.17 kg links); values justified in models/README.md."""
        return cls(free_chain=True, track=0.08, com_height=0.02, wheel_radius=0.02, wheel_mass=0.01,
                   servo_torque_limit=0.18, servo_bandwidth=30.0)

    @property
    def is_ideal(self) -> bool:
        return self == PrototypeOptions()

    @property
    def running_gear(self) -> bool:
        """Whether the chassis (joints, wheels, masses) differs from today's model; servos aside."""
        return (self.free_chain or self.track is not None or self.com_height > 0 or self.wheel_radius is not None
                or self.wheel_mass is not None or self.wheel_spin_inertia is not None)

    def identity(self) -> dict:
        """Plain JSON: what a result depends on (sweep caches), with the build's own settings that are not
        options (a free chain's contact impedance), so caches of an earlier build are not reused."""
        out = asdict(self)
        if self.free_chain:
            out["contact_impedance"] = FREE_CHAIN_IMPEDANCE
        return out

    def radius(self, path: str | Path | None = None) -> float:
        """The wheel radius [m]: the given one, else the XML's (``path``, default models/snake.xml)."""
        if self.wheel_radius is not None:
            return self.wheel_radius
        return xml_wheel_radius(None if path is None else str(path))

    def load_geometry(self, path: str | Path | None = None) -> LoadGeometry | None:
        """analytic.robot.LoadGeometry of this build (centre-of-mass height above the ground = wheel radius +
        com_height, the track), for the hybrid model's coupled normal forces; None without a track."""
        if self.track is None:
            return None
        return LoadGeometry(com_height=self.radius(path) + self.com_height, track=self.track)


#: solimp dmin = dmax of a free chain's wheel contacts (MuJoCo's default, kept by the XML: 0.9 .. 0.95).
FREE_CHAIN_IMPEDANCE = 0.5


@functools.cache
def xml_wheel_radius(path: str | None = None) -> float:
    """The wheel radius written in the XML [m] (``path``; default models/snake.xml), read through MuJoCo's spec (so
    defaults and classes apply): mujoco is imported only here, when a wheel pair asks for it."""
    from snake_mj.mujoco_engine.model import MODEL_PATH, load_spec

    return float(load_spec(str(path or MODEL_PATH)).geom("wheel0").size[0])
