"""Study parameters by name: how a gait is described (GaitSpec) and how one named parameter changes it.

The names are the command line's: omega, beta, alpha1, alpha2 (.. alphaJ), beta1, beta2, mu, eta, lag.
``GaitSpec`` holds a gait as the options give it - one of the paper's presets (Eq. 9, three links),
the travelling wave, or a Fourier gait read from a file - plus any overrides, so that a sweep or a map
can set one parameter and rebuild the gait exactly as `snake periodic` would from the same options.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from analytic.gaits import PRESETS, AnyGait, FourierGait, Gait, preset_gait, wave_gait
from analytic.robot import ChainParams, Robot, RobotParams

#: Parameters a map or a sweep may vary (the command line's names).
MAP_PARAMS = ("omega", "beta", "alpha1", "alpha2", "beta1", "beta2", "mu", "eta", "lag")


def axis_label(name: str) -> str:
    """A map parameter with its unit, for an axis: omega [rad/s], the angles [rad], mu and eta (= h / l) unitless."""
    if name == "omega":
        return "omega [rad/s]"
    if name in ("beta", "beta1", "beta2", "lag") or (name.startswith("alpha") and name[5:].isdigit()):
        return f"{name} [rad]"
    if name == "eta":
        return "eta = h / l"
    return name
#: Defaults of the wave gait: amplitude and phase lag between neighbouring joints [rad].
WAVE_BETA, WAVE_LAG = 0.3 * math.pi, 0.5 * math.pi
#: --gait choices: the paper's presets (Eq. 9, three links) and the travelling wave (any N).
GAITS = PRESETS + ("wave",)


@dataclass(frozen=True)
class GaitSpec:
    """A gait as named on the command line; ``gait(omega)`` builds it (ValueError names a bad option).

    kind: a preset of analytic.gaits.PRESETS, "wave", or "file" (then ``fourier`` is the gait read).
    n_links: the chain it drives (N - 1 joints). alphas: (joint, offset) overrides; beta1, beta2: Eq. 9
    amplitude overrides; beta: amplitude of the amplitude-* presets and of the wave; lag: the wave's.
    """

    kind: str = "shifted-circle"
    n_links: int = 3
    alphas: tuple[tuple[int, float], ...] = ()
    beta1: float | None = None
    beta2: float | None = None
    beta: float | None = None
    lag: float | None = None
    fourier: FourierGait | None = None

    def gait(self, omega: float) -> AnyGait:
        J = self.n_links - 1
        alphas = dict(self.alphas)
        if self.kind == "file":
            self._refuse(("beta1", "beta2", "beta", "lag"), "--gait-file")
            if alphas:
                raise ValueError("--alpha1 .. do not apply with --gait-file (the offsets are in the file)")
            if self.fourier.n_joints != J:
                raise ValueError(f"--gait-file drives {self.fourier.n_joints} joints, but --links {self.n_links} "
                                 f"has {J}")
            return self.fourier.with_omega(omega)
        if self.kind == "wave":
            self._refuse(("beta1", "beta2"), "--gait wave (its amplitude is --beta)")
            bad = sorted(j for j in alphas if not 1 <= j <= J)
            if bad:
                raise ValueError(f"--alpha{bad[0]}: --links {self.n_links} has joints 1 .. {J}")
            beta = WAVE_BETA if self.beta is None else self.beta
            lag = WAVE_LAG if self.lag is None else self.lag
            return wave_gait(J, beta, lag, omega, [alphas.get(j, 0.0) for j in range(1, J + 1)])
        if self.kind not in PRESETS:
            raise ValueError(f"unknown gait {self.kind!r}; choose one of {', '.join(GAITS)}")
        if self.n_links != 3:
            raise ValueError(f"--gait {self.kind} is a gait of the paper's three-link robot (Eq. 9); with --links "
                             f"{self.n_links} use --gait wave or --gait-file")
        if self.lag is not None:
            raise ValueError(f"--lag applies to --gait wave, not to --gait {self.kind}")
        bad = sorted(j for j in alphas if not 1 <= j <= 2)  # alpha0 too (issue 19: a TypeError from Gait)
        if bad:
            raise ValueError(f"--alpha{bad[0]}: the three-link robot has joints 1 and 2 (alpha1, alpha2)")
        base = preset_gait(self.kind, omega, beta=self.beta)
        over = {f"alpha{j}": v for j, v in alphas.items()}
        over.update({k: getattr(self, k) for k in ("beta1", "beta2") if getattr(self, k) is not None})
        if not over:
            return base
        vals = dict(alpha1=base.alpha1, alpha2=base.alpha2, beta1=base.beta1, beta2=base.beta2)
        vals.update(over)
        return Gait(omega=omega, name="custom", **vals)

    def _refuse(self, names: tuple[str, ...], where: str) -> None:
        for name in names:
            if getattr(self, name) is not None:
                raise ValueError(f"--{name} does not apply with {where}")

    def with_param(self, name: str, value: float) -> GaitSpec:
        """The spec with gait parameter ``name`` (alphaJ, beta1, beta2, beta, lag) set to ``value``."""
        if name.startswith("alpha") and name[5:].isdigit():
            j = int(name[5:])
            return replace(self, alphas=tuple((k, v) for k, v in self.alphas if k != j) + ((j, value),))
        if name in ("beta1", "beta2", "beta", "lag"):
            return replace(self, **{name: value})
        raise ValueError(f"{name!r} is not a gait parameter")

    def identity(self) -> dict:
        out = {"kind": self.kind, "n_links": self.n_links, "alphas": sorted(self.alphas), "beta1": self.beta1,
               "beta2": self.beta2, "beta": self.beta, "lag": self.lag}
        if self.fourier is not None:
            out["fourier"] = self.fourier.identity()
        return out


def with_robot_param(robot: Robot, name: str, value: float) -> Robot:
    """The robot with ``mu`` (every wheel) or ``eta`` (h = eta l: the body link's half-length) set."""
    if name == "mu":
        if isinstance(robot, RobotParams):
            return replace(robot, mu0=value, mu1=value, mu2=value)
        return ChainParams(tuple(replace(k, mu=value) for k in robot.links), robot.g)
    if name == "eta":
        if isinstance(robot, RobotParams):
            return replace(robot, h=value * robot.l)
        return robot.replace_link(0, half_length=value * robot.length_scale)
    raise ValueError(f"{name!r} is not a robot parameter")


def apply_params(robot: Robot, spec: GaitSpec, omega: float, values: dict[str, float]) -> tuple[Robot, AnyGait]:
    """(robot, gait) with the named parameters set (MAP_PARAMS; alphaJ for any joint J)."""
    for name, v in values.items():
        if name == "omega":
            omega = v
        elif name in ("mu", "eta"):
            robot = with_robot_param(robot, name, v)
        elif name in MAP_PARAMS or (name.startswith("alpha") and name[5:].isdigit()):
            spec = spec.with_param(name, v)
        else:
            raise ValueError(f"unknown parameter {name!r}; choose from {', '.join(MAP_PARAMS)}")
    return robot, spec.gait(omega)
