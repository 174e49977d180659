"""Harmonic gaits (Eq. 9): phi1 = alpha1 + beta1 sin(omega t), phi2 = alpha2 + beta2 cos(omega t)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from analytic.validation import require_finite, require_positive


@dataclass(frozen=True)
class Gait:
    """Prescribed shape input q_s(t) = (phi1, phi2) of Eq. 9, with exact derivatives.

    Angles in radians, omega in rad/s. ``name`` is informational (the preset it came from).
    """

    alpha1: float
    alpha2: float
    beta1: float
    beta2: float
    omega: float
    name: str = "custom"

    def __post_init__(self) -> None:
        for n in ("alpha1", "alpha2", "beta1", "beta2"):
            object.__setattr__(self, n, require_finite(n, getattr(self, n)))
        object.__setattr__(self, "omega", require_positive("omega", self.omega))

    @property
    def period(self) -> float:
        """T = 2 pi / omega."""
        return 2.0 * math.pi / self.omega

    def with_omega(self, omega: float) -> Gait:
        return replace(self, omega=omega)

    def shape(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_s, qdot_s, qddot_s) at time t; each has shape (2,) or (2, len(t))."""
        w = self.omega
        s, c = np.sin(w * t), np.cos(w * t)
        q = np.array([self.alpha1 + self.beta1 * s, self.alpha2 + self.beta2 * c])
        qd = np.array([self.beta1 * w * c, -self.beta2 * w * s])
        qdd = np.array([-self.beta1 * w * w * s, -self.beta2 * w * w * c])
        return q, qd, qdd

    def shape_scalars(self, t: float) -> tuple[float, float, float, float, float, float]:
        """(phi1, phi2, phi1dot, phi2dot, phi1ddot, phi2ddot) as floats: the hot-loop form of shape()."""
        w = self.omega
        s, c = math.sin(w * t), math.cos(w * t)
        b1, b2 = self.beta1, self.beta2
        return (self.alpha1 + b1 * s, self.alpha2 + b2 * c, b1 * w * c, -b2 * w * s,
                -b1 * w * w * s, -b2 * w * w * c)


PI = math.pi

#: Named presets (DESIGN.md). The two amplitude families of Section 5.3 take beta.
PRESETS = ("shifted-circle", "ellipse", "circle", "amplitude-shifted-circle", "amplitude-ellipse")


def preset_gait(name: str, omega: float, beta: float | None = None) -> Gait:
    """A named gait of the paper.

    shifted-circle: alpha2 = -alpha1 = 0.2 pi, beta1 = beta2 = 0.1 pi (Fig. 5a, Section 5.1)
    ellipse: alpha = 0, beta1 = 0.25 pi, beta2 = 0.3 pi (Fig. 3a dashed, Section 5.2)
    circle: alpha = 0, beta1 = beta2 = 0.3 pi (Fig. 3a solid)
    amplitude-shifted-circle: alpha2 = -alpha1 = 0.45 pi, beta1 = beta2 = beta (Section 5.3)
    amplitude-ellipse: alpha = 0, beta2 = 1.2 beta1 = beta (Section 5.3)
    """
    if name in ("amplitude-shifted-circle", "amplitude-ellipse"):
        if beta is None:
            raise ValueError(f"gait {name!r} needs an amplitude beta")
        beta = require_positive("beta", beta)
        if name == "amplitude-shifted-circle":
            return Gait(-0.45 * PI, 0.45 * PI, beta, beta, omega, name)
        return Gait(0.0, 0.0, beta / 1.2, beta, omega, name)
    if beta is not None:
        raise ValueError(f"gait {name!r} has fixed amplitudes; beta applies to the amplitude-* presets")
    if name == "shifted-circle":
        return Gait(-0.2 * PI, 0.2 * PI, 0.1 * PI, 0.1 * PI, omega, name)
    if name == "ellipse":
        return Gait(0.0, 0.0, 0.25 * PI, 0.3 * PI, omega, name)
    if name == "circle":
        return Gait(0.0, 0.0, 0.3 * PI, 0.3 * PI, omega, name)
    raise ValueError(f"unknown gait {name!r}; choose one of {', '.join(PRESETS)}")
