"""Robot parameters (Section 2-3): link half-lengths, masses, friction coefficients, gravity."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from analytic.validation import require_positive


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the three-link snake.

    h: half-length of the middle link (its length is 2h) [m].
    l: half-length of each side link [m].
    m0, m1, m2: link masses [kg]; each wheel sits at its link's centre (Fig. 1b).
    mu0, mu1, mu2: Coulomb friction coefficients of the wheels' lateral contact (Eq. 18-19).
    g: gravitational acceleration [m/s^2]; normal forces are N_i = m_i g (Section 4).

    Defaults are the paper's robot (Section 3, 5): h = l = 0.1 m, 0.17 kg links, mu = 0.2.
    Links are uniform rods: I0 = m0 h^2/3, I1 = m1 l^2/3, I2 = m2 l^2/3 (Section 3).
    """

    h: float = 0.1
    l: float = 0.1  # noqa: E741 - the paper's symbol
    m0: float = 0.17
    m1: float = 0.17
    m2: float = 0.17
    mu0: float = 0.2
    mu1: float = 0.2
    mu2: float = 0.2
    g: float = 9.81

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, require_positive(f.name, getattr(self, f.name)))

    @property
    def eta(self) -> float:
        """Length ratio eta = h / l (Section 2)."""
        return self.h / self.l

    @property
    def masses(self) -> np.ndarray:
        return np.array([self.m0, self.m1, self.m2])

    @property
    def inertias(self) -> np.ndarray:
        """Moments of inertia about the vertical through each link's centre (uniform rods)."""
        return np.array([self.m0 * self.h**2 / 3.0, self.m1 * self.l**2 / 3.0, self.m2 * self.l**2 / 3.0])

    @property
    def mus(self) -> np.ndarray:
        return np.array([self.mu0, self.mu1, self.mu2])

    @property
    def normal_forces(self) -> np.ndarray:
        """N_i = m_i g (Section 4)."""
        return self.masses * self.g

    @property
    def friction_bounds(self) -> np.ndarray:
        """mu_i N_i, the Coulomb bound on |lambda_i| (Eq. 18)."""
        return self.mus * self.normal_forces

    @classmethod
    def with_mu(cls, mu: float, **kw: float) -> RobotParams:
        """Parameters with the same friction coefficient on all three wheels."""
        return cls(mu0=mu, mu1=mu, mu2=mu, **kw)
