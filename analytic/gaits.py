"""Gaits: the paper's harmonic gait (Eq. 9) and, for chains of N links, Fourier and travelling-wave gaits.

Every gait is a Fourier series per joint, phi_j(t) = a_j + sum_k (S_jk sin(k w t) + C_jk cos(k w t)),
k = 1 .. K; ``fourier()`` gives (a, S, C), the one form the hybrid model's kernels evaluate. Eq. 9 is
the case J = 2, K = 1: phi1 = alpha1 + beta1 sin(omega t), phi2 = alpha2 + beta2 cos(omega t).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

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
        object.__setattr__(self, "omega", require_omega(self.omega))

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

    @property
    def n_joints(self) -> int:
        return 2

    def fourier(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(a, S, C) of the module docstring: Eq. 9 is a first-order series, sine on phi1, cosine on phi2."""
        return (np.array([self.alpha1, self.alpha2]), np.array([[self.beta1], [0.0]]),
                np.array([[0.0], [self.beta2]]))

    def identity(self) -> dict:
        """The gait's parameters as plain JSON (cache identities)."""
        return {"name": self.name, "alpha1": self.alpha1, "alpha2": self.alpha2, "beta1": self.beta1,
                "beta2": self.beta2, "omega": self.omega}

    def shape_scalars(self, t: float) -> tuple[float, float, float, float, float, float]:
        """(phi1, phi2, phi1dot, phi2dot, phi1ddot, phi2ddot) as floats: the hot-loop form of shape()."""
        w = self.omega
        s, c = math.sin(w * t), math.cos(w * t)
        b1, b2 = self.beta1, self.beta2
        return (self.alpha1 + b1 * s, self.alpha2 + b2 * c, b1 * w * c, -b2 * w * s,
                -b1 * w * w * s, -b2 * w * w * c)


PI = math.pi
#: Bounds on a gait's omega [rad/s] that keep its period 2 pi / omega and omega^2 finite (--omega 5e-324 made the
#: period inf; the engines then named an internal field).
OMEGA_BOUNDS = (1e-100, 1e100)


def require_omega(omega: float) -> float:
    """``omega`` as float; ValueError unless it is finite and within OMEGA_BOUNDS [rad/s]."""
    w = require_positive("omega", omega)
    if not OMEGA_BOUNDS[0] <= w <= OMEGA_BOUNDS[1]:
        raise ValueError(f"omega must be within {OMEGA_BOUNDS[0]:g} .. {OMEGA_BOUNDS[1]:g} rad/s (its period "
                         f"2 pi / omega and omega^2 finite), got {omega!r}")
    return w

#: Named presets (docs/design.md). The two amplitude families of Section 5.3 take beta.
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


@dataclass(frozen=True)
class FourierGait:
    """phi_j(t) = offsets_j + sum_k (sin_jk sin(k omega t) + cos_jk cos(k omega t)), k = 1 .. K, for
    J = len(offsets) joints (a chain of J + 1 links). Angles in radians, omega in rad/s.

    sin, cos: J rows of K coefficients each (the series order K >= 1 is the same for every joint;
    pad with zeros). ``from_harmonics`` takes amplitudes and phases instead.
    """

    offsets: tuple[float, ...]
    sin: tuple[tuple[float, ...], ...]
    cos: tuple[tuple[float, ...], ...]
    omega: float
    name: str = "fourier"

    def __post_init__(self) -> None:
        offsets = tuple(require_finite(f"offset of joint {j + 1}", a) for j, a in enumerate(self.offsets))
        J = len(offsets)
        if J < 1:
            raise ValueError("a gait needs at least one joint")
        rows = []
        for label, coef in (("sin", self.sin), ("cos", self.cos)):
            coef = tuple(tuple(r) for r in coef)
            if len(coef) != J:
                raise ValueError(f"{label} coefficients: {len(coef)} rows for {J} joints")
            rows.append(tuple(tuple(require_finite(f"{label} coefficient (joint {j + 1}, k = {k + 1})", c)
                                    for k, c in enumerate(r)) for j, r in enumerate(coef)))
        K = {len(r) for r in rows[0] + rows[1]}
        if len(K) != 1 or K == {0}:
            raise ValueError(f"every joint needs the same number K >= 1 of sin and cos coefficients, got {sorted(K)}")
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "sin", rows[0])
        object.__setattr__(self, "cos", rows[1])
        object.__setattr__(self, "omega", require_omega(self.omega))

    @classmethod
    def from_harmonics(cls, offsets, amplitudes, phases, omega: float, name: str = "fourier") -> FourierGait:
        """phi_j = offsets_j + sum_k amplitudes_jk sin(k omega t + phases_jk)."""
        A, P = np.atleast_2d(np.asarray(amplitudes, float)), np.atleast_2d(np.asarray(phases, float))
        if A.shape != P.shape:
            raise ValueError(f"amplitudes {A.shape} and phases {P.shape} differ in shape")
        return cls(tuple(offsets), tuple(map(tuple, A * np.cos(P))), tuple(map(tuple, A * np.sin(P))), omega, name)

    @property
    def n_joints(self) -> int:
        return len(self.offsets)

    @property
    def order(self) -> int:
        return len(self.sin[0])

    @property
    def period(self) -> float:
        return 2.0 * math.pi / self.omega

    def with_omega(self, omega: float) -> FourierGait:
        return replace(self, omega=omega)

    def fourier(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array(self.offsets), np.array(self.sin), np.array(self.cos)

    def identity(self) -> dict:
        return {"name": self.name, "offsets": list(self.offsets), "sin": [list(r) for r in self.sin],
                "cos": [list(r) for r in self.cos], "omega": self.omega}

    def shape(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_s, qdot_s, qddot_s) at time t; each has shape (J,) or (J, len(t))."""
        a, S, C = self.fourier()
        t = np.asarray(t, dtype=float)
        k = np.arange(1, self.order + 1) * self.omega
        arg = np.multiply.outer(k, t)  # (K, ...)
        s, c = np.sin(arg), np.cos(arg)
        q = a.reshape((-1,) + (1,) * t.ndim) + np.tensordot(S, s, 1) + np.tensordot(C, c, 1)
        qd = np.tensordot(S * k, c, 1) - np.tensordot(C * k, s, 1)
        qdd = -(np.tensordot(S * k * k, s, 1) + np.tensordot(C * k * k, c, 1))
        return q, qd, qdd


AnyGait = Gait | FourierGait


def wave_gait(n_joints: int, beta: float, lag: float, omega: float, alphas=None, name: str = "wave") -> FourierGait:
    """Travelling wave: phi_j(t) = alpha_j + beta sin(omega t - (j - 1) lag), j = 1 .. J (alpha_j = 0 unless set)."""
    beta, lag = require_finite("beta", beta), require_finite("lag", lag)
    alphas = [0.0] * n_joints if alphas is None else list(alphas)
    if len(alphas) != n_joints:
        raise ValueError(f"wave gait: {len(alphas)} offsets alpha_j for {n_joints} joints")
    j = np.arange(n_joints)
    # beta sin(wt - j lag) = beta cos(j lag) sin(wt) - beta sin(j lag) cos(wt)
    return FourierGait(tuple(alphas), tuple((beta * math.cos(x * lag),) for x in j),
                       tuple((-beta * math.sin(x * lag),) for x in j), omega, name)


#: The largest gait file read (a gait is a few lines; anything larger is not one).
GAIT_FILE_MAX_BYTES = 1 << 20


def _is_number(v) -> bool:
    """A JSON/TOML number (true and false are not, though float() takes them)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numbers(v, name: str) -> list[float]:
    """A gait file's list of coefficients as floats; ValueError for anything else (a string "05" was read one
    character at a time, as [0.0, 5.0])."""
    if not isinstance(v, list) or not all(_is_number(x) for x in v):
        raise ValueError(f"{name} must be a list of numbers, got {v!r}")
    return [float(x) for x in v]


def gait_from_file(path: str | Path, omega: float | None = None) -> FourierGait:
    """A Fourier gait from a JSON (or TOML, Python >= 3.11) file:

        {"omega": 4.0,                        # optional when ``omega`` is given (which wins)
         "joints": [{"offset": 0.0, "sin": [0.3], "cos": [0.0]},                       # per joint, either
                    {"offset": 0.1, "amplitude": [0.3, 0.05], "phase": [1.57, 0.0]}]}  # or amplitude/phase

    A joint's series are padded with zeros to the longest one. Errors name the file and the field.
    """
    gait, file_omega = read_gait_file(path)
    w = omega if omega is not None else file_omega
    if w is None:
        raise ValueError(f"--gait-file {path}: no 'omega' in the file and none given (give --omega)")
    try:
        return gait.with_omega(w)
    except ValueError as exc:
        raise ValueError(f"--gait-file {path}: {exc}") from None


def read_gait_file(path: str | Path) -> tuple[FourierGait, float | None]:
    """(the gait of the file at omega = 1 rad/s, the file's own "omega" [rad/s] or None): :func:`gait_from_file`'s
    reading, for a caller that takes omega from the file only where it is not given otherwise."""
    path = Path(path)
    try:
        # A bounded read of a regular file: /dev/zero or a huge file is refused, not read until memory runs out.
        if not path.is_file():
            raise ValueError(f"--gait-file {path}: not a regular file")
        with path.open("rb") as f:
            raw = f.read(GAIT_FILE_MAX_BYTES + 1)
    except OSError as exc:
        raise ValueError(f"--gait-file {path}: cannot read it ({exc.strerror or exc})") from None
    if len(raw) > GAIT_FILE_MAX_BYTES:
        raise ValueError(f"--gait-file {path}: larger than {GAIT_FILE_MAX_BYTES // 1024} KiB; a gait file is a few "
                         "lines of JSON or TOML")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"--gait-file {path}: not UTF-8 text (byte {exc.start})") from None
    try:
        if path.suffix.lower() == ".toml":
            import tomllib

            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except ImportError:
        raise ValueError(f"--gait-file {path}: TOML needs Python >= 3.11; use JSON") from None
    except RecursionError:  # the parsers recurse per level (issue 19: "simulation failed: RecursionError", exit 4)
        raise ValueError(f"--gait-file {path}: nested too deeply to be a gait file (a gait file is two levels "
                         f"deep: joints, then each joint's offset and harmonics)") from None
    except ValueError as exc:
        raise ValueError(f"--gait-file {path}: not valid {path.suffix.lstrip('.') or 'JSON'}: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("joints"), list) or not data["joints"]:
        raise ValueError(f"--gait-file {path}: needs a non-empty list 'joints'")
    unknown = set(data) - {"omega", "joints"}
    if unknown:  # a misspelled "omgea" was ignored, and the gait ran at the command's omega
        raise ValueError(f"--gait-file {path}: unknown field(s) {sorted(unknown)} (a gait file has omega and joints)")
    w = data.get("omega")
    if w is not None and not _is_number(w):  # a list or true went through float() (or raised a bare TypeError)
        raise ValueError(f"--gait-file {path}: omega must be a number, got {w!r}")
    if w is not None:
        try:
            w = require_positive("omega", float(w))
        except (ValueError, OverflowError) as exc:
            raise ValueError(f"--gait-file {path}: {exc}") from None
    offs, sins, coss = [], [], []
    for j, jt in enumerate(data["joints"]):
        where = f"--gait-file {path}: joints[{j}]"
        if not isinstance(jt, dict):
            raise ValueError(f"{where} must be an object")
        unknown = set(jt) - {"offset", "sin", "cos", "amplitude", "phase"}
        if unknown:
            raise ValueError(f"{where}: unknown field(s) {sorted(unknown)}")
        try:
            if "amplitude" in jt or "phase" in jt:
                if "sin" in jt or "cos" in jt:
                    raise ValueError("give sin/cos or amplitude/phase, not both")
                A = np.asarray(jt.get("amplitude", []), float)
                P = np.asarray(jt.get("phase", np.zeros_like(A)), float)
                if A.shape != P.shape or A.ndim != 1:
                    raise ValueError("amplitude and phase must be lists of the same length")
                s_, c_ = list(A * np.cos(P)), list(A * np.sin(P))
            else:
                s_, c_ = _numbers(jt.get("sin", []), "sin"), _numbers(jt.get("cos", []), "cos")
            if not _is_number(jt.get("offset", 0.0)):
                raise ValueError(f"offset must be a number, got {jt['offset']!r}")
            offs.append(float(jt.get("offset", 0.0)))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from None
        sins.append(s_)
        coss.append(c_)
    K = max(1, max(len(r) for r in sins + coss))

    def padded(rows: list[list[float]]) -> tuple[tuple[float, ...], ...]:
        return tuple(tuple(r) + (0.0,) * (K - len(r)) for r in rows)

    try:
        return FourierGait(tuple(offs), padded(sins), padded(coss), 1.0, name=f"file:{path.name}"), w
    except ValueError as exc:
        raise ValueError(f"--gait-file {path}: {exc}") from None
