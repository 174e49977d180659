"""Robot parameters: the paper's three-link snake (Sections 2-3) and wheeled chains of N links.

Link numbering (both engines, every output): link 0 is the *body link*, whose centre and heading
are the body frame (x, y, theta) that Delta d, Delta theta and d_p refer to; links 1 .. N-1 are the
others, from head to tail. For N = 3 this is the paper's numbering: 0 the middle link, 1 the front
link, 2 the rear link. The body link is the middle one for odd N and the one just ahead of the
middle for even N: spatial index b = (N - 1) // 2 counted from the head.

Joints are numbered from head to tail: joint j (angle phi_j, j = 1 .. N-1) joins the j-th and the
(j+1)-th link counted from the head, and heading(j+1-th) = heading(j-th) + phi_j. For N = 3 this is
Eq. 1: link 1 heads at theta - phi1, link 2 at theta + phi2.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields

import numpy as np

from analytic.validation import require_finite, require_positive

#: Longest chain the tools accept: mode selection enumerates 3^k stick/slip choices at an event.
MAX_LINKS = 8


def body_spatial_index(n_links: int) -> int:
    """b: the body link's position counted from the head (0-based), (N - 1) // 2."""
    return (n_links - 1) // 2


def spatial_order(n_links: int) -> list[int]:
    """Link numbers from head to tail: body link 0 at spatial index b, the others 1 .. N-1 in order."""
    b = body_spatial_index(n_links)
    return [s + 1 if s < b else (0 if s == b else s) for s in range(n_links)]


@dataclass(frozen=True)
class LinkParams:
    """One link of a chain and its wheel.

    half_length: half the link's length [m] (h or l in the paper).
    mass: link + wheel mass [kg].
    mu: Coulomb friction coefficient of its wheel's lateral contact (Eq. 18-19).
    inertia: moment of inertia about the vertical through the link's centre [kg m^2]; None gives a
        uniform rod, m L^2 / 3 (Section 3).
    axle: where the wheel axle sits along the link, from its centre towards the head [m]
        (0: at the centre, as in the paper; |axle| <= half_length).
    """

    half_length: float
    mass: float
    mu: float
    inertia: float | None = None
    axle: float = 0.0

    def __post_init__(self) -> None:
        for name in ("half_length", "mass", "mu"):
            object.__setattr__(self, name, require_positive(name, getattr(self, name)))
        if self.inertia is not None:
            object.__setattr__(self, "inertia", require_positive("inertia", self.inertia))
        axle = require_finite("axle", self.axle)
        if abs(axle) > self.half_length:
            raise ValueError(f"axle must lie on the link, |axle| <= half_length = {self.half_length}, got {axle!r}")
        object.__setattr__(self, "axle", axle)

    @property
    def rod_inertia(self) -> float:
        """I about the link's centre: the given one, or the uniform rod's m L^2 / 3."""
        return self.inertia if self.inertia is not None else self.mass * self.half_length**2 / 3.0


@dataclass(frozen=True)
class LoadGeometry:
    """How the weight reaches the ground when N_i = m_i g is not assumed (the paper's Section 6).

    The paper takes N_i = m_i g, exact when every centre of mass is on the ground (Delta z << l,
    Section 4). With its centres of mass at a height above the ground, the chain is one rigid body
    for roll and pitch (its joints are vertical hinges), and the normal forces follow its
    centre-of-mass accelerations.

    com_height: height of every link's centre of mass above the ground [m] (a prototype: wheel
        radius + Delta z, the centre of mass above the axle).
    track: distance between the two wheels of each link's axle [m] (a wheel pair centred on the
        link's wheel point w_i, along its lateral direction u_i). Must be > 0: on one wheel per
        link a straight chain stands on collinear contacts and cannot carry a roll moment.
    """

    com_height: float
    track: float

    def __post_init__(self) -> None:
        h = require_finite("com_height", self.com_height)
        if h < 0:
            raise ValueError(f"com_height must be >= 0 (above the ground), got {h!r}")
        object.__setattr__(self, "com_height", h)
        object.__setattr__(self, "track", require_positive("track", self.track))


class _ChainProperties:
    """Per-link arrays shared by RobotParams and ChainParams (link numbering of the module docstring)."""

    links: tuple[LinkParams, ...]
    g: float
    load: LoadGeometry | None

    @property
    def n_links(self) -> int:
        return len(self.links)

    @property
    def n_joints(self) -> int:
        return len(self.links) - 1

    def per_link(self, field: str) -> np.ndarray:
        """One LinkParams field (or property) of every link, in link order."""
        return np.array([getattr(k, field) for k in self.links])

    half_lengths = property(lambda self: self.per_link("half_length"), doc="Half-lengths [m].")
    masses = property(lambda self: self.per_link("mass"), doc="Link + wheel masses [kg].")
    inertias = property(lambda self: self.per_link("rod_inertia"),
                        doc="Moments of inertia about the vertical through each link's centre [kg m^2].")
    mus = property(lambda self: self.per_link("mu"), doc="Friction coefficients of the wheels.")
    axles = property(lambda self: self.per_link("axle"), doc="Wheel axle positions along the links [m].")

    @property
    def normal_forces(self) -> np.ndarray:
        """N_i = m_i g (Section 4: each link's weight rests on its own wheel). With a ``load`` the normal forces
        are the hybrid model's axle loads (analytic.physics.axle_loads): a rigid chain splits its weight by
        the contact geometry, m_i g only for equal masses and centred axles, and they follow the accelerations."""
        return self.masses * self.g

    @property
    def friction_bounds(self) -> np.ndarray:
        """mu_i N_i, the Coulomb bound on |lambda_i| (Eq. 18)."""
        return self.mus * self.normal_forces

    @property
    def length_scale(self) -> float:
        """l: half-length of link 1 (the paper's side link), the unit of Delta d / l and d_p / l."""
        return self.links[1].half_length


@functools.lru_cache(maxsize=1024)
def _paper_links(h: float, l: float, m0: float, m1: float, m2: float, mu0: float, mu1: float,  # noqa: E741
                 mu2: float) -> tuple[LinkParams, ...]:
    """RobotParams.links, built (and checked) once per robot: a sweep asked for them ~30 times a point
    (10,000 LinkParams a 321-point sweep). Frozen, so one tuple serves every caller."""
    return LinkParams(h, m0, mu0), LinkParams(l, m1, mu1), LinkParams(l, m2, mu2)


@dataclass(frozen=True)
class RobotParams(_ChainProperties):
    """Physical parameters of the paper's three-link snake.

    h: half-length of the middle link (its length is 2h) [m].
    l: half-length of each side link [m].
    m0, m1, m2: link masses [kg]; each wheel sits at its link's centre (Fig. 1b).
    mu0, mu1, mu2: Coulomb friction coefficients of the wheels' lateral contact (Eq. 18-19).
    g: gravitational acceleration [m/s^2]; normal forces are N_i = m_i g (Section 4).
    load: None (the paper's N_i = m_i g) or a LoadGeometry (see ChainParams).

    Defaults are the paper's robot (Section 3, 5): h = l = 0.1 m, 0.17 kg links, mu = 0.2.
    Links are uniform rods: I0 = m0 h^2/3, I1 = m1 l^2/3, I2 = m2 l^2/3 (Section 3).
    ``chain()`` gives the same robot as a ChainParams; the physics treats both alike.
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
    load: LoadGeometry | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != "load":
                object.__setattr__(self, f.name, require_positive(f.name, getattr(self, f.name)))
        _check_load(self.load)
        _check_scales(self.links, self.g, ("m0", "m1", "m2"))

    @property
    def links(self) -> tuple[LinkParams, ...]:
        return _paper_links(self.h, self.l, self.m0, self.m1, self.m2, self.mu0, self.mu1, self.mu2)

    @property
    def eta(self) -> float:
        """Length ratio eta = h / l (Section 2)."""
        return self.h / self.l

    def chain(self) -> ChainParams:
        return ChainParams(self.links, self.g, self.load)

    @classmethod
    def with_mu(cls, mu: float, **kw: float) -> RobotParams:
        """Parameters with the same friction coefficient on all three wheels."""
        return cls(mu0=mu, mu1=mu, mu2=mu, **kw)


@dataclass(frozen=True)
class ChainParams(_ChainProperties):
    """A wheeled chain of N >= 2 links (N - 1 actuated joints), one wheel per link.

    links: LinkParams in link order (0 = body link, then head to tail; module docstring).
    g: gravitational acceleration [m/s^2].
    load: None for N_i = m_i g (the paper's assumption), or the LoadGeometry of centres of mass above
        the ground (normal forces coupled to the accelerations).
    """

    links: tuple[LinkParams, ...]
    g: float = 9.81
    load: LoadGeometry | None = None

    def __post_init__(self) -> None:
        _check_load(self.load)
        links = tuple(self.links)
        if not 2 <= len(links) <= MAX_LINKS:
            raise ValueError(f"a chain needs 2 to {MAX_LINKS} links, got {len(links)}")
        if not all(isinstance(k, LinkParams) for k in links):
            raise TypeError("links must be LinkParams")
        object.__setattr__(self, "links", links)
        object.__setattr__(self, "g", require_positive("g", self.g))
        _check_scales(links, self.g, tuple(f"links[{i}].mass" for i in range(len(links))))

    @property
    def h(self) -> float:
        """Half-length of the body link (the paper's h)."""
        return self.links[0].half_length

    @property
    def l(self) -> float:  # noqa: E743 - the paper's symbol
        return self.length_scale

    @classmethod
    def uniform(cls, n_links: int, half_length: float = 0.1, mass: float = 0.17, mu: float = 0.2,
                g: float = 9.81) -> ChainParams:
        """N equal links; the defaults are the paper's side link (0.1 m, 0.17 kg, mu = 0.2)."""
        if not isinstance(n_links, (int, np.integer)) or isinstance(n_links, bool):
            raise ValueError(f"links must be an integer, got {n_links!r}")
        if not 2 <= n_links <= MAX_LINKS:
            raise ValueError(f"links must be 2 .. {MAX_LINKS}, got {n_links}")
        return cls(tuple(LinkParams(half_length, mass, mu) for _ in range(int(n_links))), g)

    def replace_link(self, i: int, **kw: float) -> ChainParams:
        """A copy with link i's fields changed (e.g. ``replace_link(2, mu=0.3)``)."""
        from dataclasses import replace

        links = list(self.links)
        links[i] = replace(links[i], **kw)
        return ChainParams(tuple(links), self.g, self.load)


Robot = RobotParams | ChainParams


#: Bounds on a link's weight m g [N], friction bound mu m g [N] and inertia m L^2 [kg m^2]: far beyond any robot, and
#: so that the dynamics' products of them (squares in the mass matrix's solves) stay finite. --m0 1e308 made m g inf,
#: and the run still "converged" (issue 30).
SCALE_BOUNDS = (1e-100, 1e100)


def _check_scales(links: tuple[LinkParams, ...], g: float, names: tuple[str, ...]) -> None:
    """ValueError naming the link's mass where m g, mu m g or m L^2 leaves SCALE_BOUNDS (overflow or underflow)."""
    lo, hi = SCALE_BOUNDS
    for name, k in zip(names, links):
        for what, v in (("m g", k.mass * g), ("mu m g", k.mu * k.mass * g), ("m L^2", k.mass * k.half_length ** 2)):
            if not lo <= v <= hi:
                raise ValueError(f"{name} = {k.mass!r} kg gives {what} = {v:g}, outside {lo:g} .. {hi:g} (SI): the "
                                 "dynamics would overflow or underflow")


def _check_load(load) -> None:
    if load is not None and not isinstance(load, LoadGeometry):
        raise TypeError(f"load must be a LoadGeometry or None, got {type(load).__name__}")


def as_chain(robot: Robot) -> ChainParams:
    """The ChainParams of either parameter type."""
    if isinstance(robot, ChainParams):
        return robot
    if isinstance(robot, RobotParams):
        return robot.chain()
    raise TypeError(f"robot must be RobotParams or ChainParams, got {type(robot).__name__}")


def robot_identity(robot: Robot) -> dict:
    """What results depend on, as plain JSON (cache identities): the 3-link fields, or per-link lists."""
    if isinstance(robot, RobotParams):
        out = {k: v for k, v in robot.__dict__.items() if k != "load"}
    else:
        out = {"links": [dict(k.__dict__, inertia=k.rod_inertia) for k in robot.links], "g": robot.g}
    if robot.load is not None:  # absent for the paper's N_i = m_i g, so earlier caches stay valid
        out["load"] = dict(robot.load.__dict__)
    return out


def link_geometry(robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P, Pw, H): the chain's shape as constant coefficients (link numbering of the module docstring).

    Read-only arrays, computed once per robot (robots are frozen, so hashable; an unhashable robot-like object is
    computed afresh): every kinematic quantity of every sample asks for them (the report's cached rebuild called
    this 38,694 times, 2.6 s).

    Link centre  r_i = r_0 + sum_k P[i, k] e(psi_k)  and wheel  w_i = r_0 + sum_k Pw[i, k] e(psi_k),
    with e(psi) = (cos psi, sin psi) and the link headings psi_i = theta + sum_j H[i, j] phi_j.
    For N = 3 this is Eq. 1: r_1 = r_0 + h e_0 + l e_1, r_2 = r_0 - h e_0 - l e_2,
    psi_1 = theta - phi_1, psi_2 = theta + phi_2.
    """
    try:
        return _link_geometry(robot)
    except TypeError:  # unhashable
        return _link_geometry.__wrapped__(robot)


@functools.lru_cache(maxsize=64)
def _link_geometry(robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ch = as_chain(robot)
    n = ch.n_links
    order = spatial_order(n)  # link number at each spatial position, head first
    b = body_spatial_index(n)
    L = ch.half_lengths
    P = np.zeros((n, n))
    H = np.zeros((n, n - 1))
    for s in range(n):
        i = order[s]
        if s < b:  # ahead of the body link: forward along the body link, then each link in between
            P[i, 0] += L[0]
            for m in range(s + 1, b):
                P[i, order[m]] += 2.0 * L[order[m]]
            P[i, i] += L[i]
            H[i, s:b] = -1.0  # psi_s = theta - phi_{s+1} - ... - phi_b
        elif s > b:
            P[i, 0] -= L[0]
            for m in range(b + 1, s):
                P[i, order[m]] -= 2.0 * L[order[m]]
            P[i, i] -= L[i]
            H[i, b:s] = 1.0   # psi_s = theta + phi_{b+1} + ... + phi_s
    Pw = P.copy()
    Pw[np.arange(n), np.arange(n)] += ch.axles
    for a in (P, Pw, H):
        a.setflags(write=False)
    return P, Pw, H


__all__ = ["LinkParams", "LoadGeometry", "RobotParams", "ChainParams", "Robot", "as_chain", "link_geometry",
           "robot_identity", "spatial_order", "body_spatial_index", "MAX_LINKS"]
