"""Command-line arguments shared by the `snake` commands: robot, chain length, gait, method.

A leaf module (it imports no other command module), so every command builds its parser from here.
Robots: ``--links N`` (default 3, the paper's robot). For N = 3 the paper's parameters apply
(--h, --l, --m0..--m2, --mu, --mu0..--mu2); for N != 3 every link takes the paper's side-link
values (half-length --l, 0.17 kg, mu 0.2) unless set, the body link's half-length --h, and
--mI / --muI set link I. Gaits: the paper's presets (three links only), ``--gait wave`` (any N),
or ``--gait-file F`` (a Fourier gait from JSON/TOML; analytic.gaits.gait_from_file).
"""

from __future__ import annotations

import argparse

from analytic.gaits import AnyGait, gait_from_file, read_gait_file
from analytic.robot import MAX_LINKS, ChainParams, LinkParams, Robot, RobotParams
from analytic.validation import require_positive
from snake_mj.studies.engines import ENGINES, METHODS
from snake_mj.studies.params import GAITS, WAVE_BETA, GaitSpec

__all__ = ["ENGINES", "METHODS", "GAITS", "add_robot_args", "add_gait_args", "add_method_arg", "robot_from_args",
           "gait_from_args", "gait_spec_from_args", "add_smooth_args", "smooth_options_from_args", "add_timestep_args",
           "timestep_options_from_args", "engine_options_from_args", "omega_from_args", "file_omega",
           "add_mujoco_start_arg", "mujoco_options_from_args", "MUJOCO_STARTS", "EXIT_BAD_INPUT",
           "EXIT_NOT_CONVERGED", "EXIT_SIMULATION_FAILED", "add_model_args", "prototype_from_args", "model_from_args"]

#: Exit codes: 2 bad input, 3 ran but did not converge / some points failed, 4 a simulation failed.
EXIT_BAD_INPUT, EXIT_NOT_CONVERGED, EXIT_SIMULATION_FAILED = 2, 3, 4


def add_robot_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("robot (SI units; defaults: the paper's robot, and its side link for longer chains)")
    g.add_argument("--links", type=int, default=3, help="number of links N (3: the paper's robot)")
    g.add_argument("--h", type=float, default=0.1, help="half-length of the body link (link 0) [m]")
    g.add_argument("--l", type=float, default=0.1, help="half-length of every other link [m]")
    g.add_argument("--g", type=float, default=9.81, help="gravitational acceleration [m/s^2]")
    g.add_argument("--mu", type=float, default=0.2, help="friction coefficient of every wheel (unitless)")
    for i in range(MAX_LINKS):
        chain = "" if i < 3 else f"; chains of --links {i + 1} or more"
        g.add_argument(f"--m{i}", type=float, default=None, metavar="KG",
                       help=f"mass of link {i} [kg] (default 0.17{chain})")
        g.add_argument(f"--mu{i}", type=float, default=None, metavar="MU",
                       help=f"friction coefficient of wheel {i} (default --mu{chain})")


def add_gait_args(p: argparse.ArgumentParser, omega: bool = True) -> None:
    g = p.add_argument_group("gait (radians, rad/s)")
    g.add_argument("--gait", default="shifted-circle", choices=GAITS,
                   help="a preset of the paper (Eq. 9, three links) or wave: phi_j = alpha_j + beta sin(omega t - "
                        "(j - 1) lag), any number of links")
    g.add_argument("--gait-file", default=None, metavar="F",
                   help="a Fourier gait from a JSON/TOML file (analytic.gaits.gait_from_file); overrides --gait")
    for name, what in (("alpha1", "offset of joint 1"), ("alpha2", "offset of joint 2"),
                       ("beta1", "amplitude of joint 1"), ("beta2", "amplitude of joint 2")):
        g.add_argument(f"--{name}", type=float, default=None, metavar="RAD",
                       help=f"{what} [rad], overriding the preset's (Eq. 9)" +
                       ("; also the wave gait's offsets" if name.startswith("alpha") else ""))
    for j in range(3, MAX_LINKS):
        g.add_argument(f"--alpha{j}", type=float, default=None, metavar="RAD",
                       help=f"wave gait: offset of joint {j} [rad] (chains of --links {j + 1} or more)")
    g.add_argument("--beta", type=float, default=None, metavar="RAD",
                   help=f"amplitude [rad] of the amplitude-* presets and of the wave gait (default {WAVE_BETA:.4f})")
    g.add_argument("--lag", type=float, default=None, metavar="RAD",
                   help="wave gait: phase lag between neighbouring joints [rad] (default pi/2)")
    if omega:
        g.add_argument("--omega", type=float, default=None,
                       help="gait frequency [rad/s] (default: the --gait-file's omega; needed otherwise)")
        p.set_defaults(omega_from_gait=True)  # main resolves --omega (omega_from_args) before the command runs


def file_omega(a: argparse.Namespace) -> float | None:
    """The omega [rad/s] the --gait-file gives, or None (no file, or none in it)."""
    if getattr(a, "gait_file", None) is None:
        return None
    return read_gait_file(a.gait_file)[1]


def omega_from_args(a: argparse.Namespace) -> float:
    """--omega, else the --gait-file's omega; ValueError (exit 2) where neither gives one."""
    if a.omega is not None:
        return a.omega
    w = file_omega(a)
    if w is not None:
        from snake_mj.cli.ranges import ranged

        try:  # the file's omega keeps --omega's range (the parser checks only the option)
            ranged("--omega")(repr(w))
        except argparse.ArgumentTypeError as exc:
            raise ValueError(f"the omega of the gait file {a.gait_file} (standing in for --omega) {exc}") from None
        return w
    if a.gait_file is not None:
        raise ValueError(f"--omega is needed: the gait file {a.gait_file} gives no omega")
    raise ValueError("--omega is needed: the gait frequency [rad/s] (a --gait-file may give it instead)")


def add_method_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method", choices=METHODS, default="fixed-point",
                   help="the hybrid model (analytic) and the smooth-friction engine (smooth): Newton on the "
                        "Poincare map with Floquet multipliers (default), or the transient method (period after "
                        "period; the checked reference)")


#: --friction-law choices and the defaults of --engine smooth (analytic.smooth's LAWS, DEFAULT_SLIP_VELOCITY,
#: DEFAULT_CORNERING_STIFFNESS; written out so that building the parser does not import numba; tested equal).
FRICTION_LAWS = ("coulomb", "slip-angle")
SMOOTH_DEFAULTS = {"slip_velocity": 1e-4, "cornering_stiffness": 20.0}


def add_smooth_args(p: argparse.ArgumentParser) -> None:
    """The smooth-friction engine's options (--engine smooth; analytic.smooth)."""
    g = p.add_argument_group("smooth-friction engine (--engine smooth: no stick-slip modes, a stiff integrator)")
    g.add_argument("--friction-law", choices=FRICTION_LAWS, default=None,
                   help="coulomb: lambda = -mu N v / sqrt(v^2 + VS^2) (default); slip-angle: cornering stiffness "
                        "C times the slip angle, saturated at mu N")
    g.add_argument("--slip-velocity", type=float, default=None, metavar="VS",
                   help=f"regularisation velocity v_s [m/s] (default {SMOOTH_DEFAULTS['slip_velocity']:g}; the "
                        "slip-angle law's floor on the rolling speed)")
    g.add_argument("--cornering-stiffness", type=float, default=None, metavar="C",
                   help=f"slip-angle law: C [N/rad] (default {SMOOTH_DEFAULTS['cornering_stiffness']:g})")


def smooth_options_from_args(a: argparse.Namespace) -> tuple:
    """PeriodicPoint.options of --engine smooth, every value written out (so it enters the cache identity), or
    () for another engine; ValueError names a bad or misplaced flag."""
    given = {k: getattr(a, k, None) for k in ("friction_law", "slip_velocity", "cornering_stiffness")}
    if getattr(a, "engine", None) != "smooth":
        for k, v in given.items():
            if v is not None:
                raise ValueError(f"--{k.replace('_', '-')} applies to --engine smooth only")
        return ()
    law = given["friction_law"] or "coulomb"
    if law not in FRICTION_LAWS:
        raise ValueError(f"--friction-law must be one of {', '.join(FRICTION_LAWS)}, got {law!r}")
    if law == "coulomb" and given["cornering_stiffness"] is not None:
        raise ValueError("--cornering-stiffness applies to --friction-law slip-angle only")
    out = [("law", law)]
    for k in ("slip_velocity", "cornering_stiffness"):
        if k == "cornering_stiffness" and law == "coulomb":
            continue
        v = given[k] if given[k] is not None else SMOOTH_DEFAULTS[k]
        out.append((k, require_positive(f"--{k.replace('_', '-')}", v)))
    return tuple(out)


#: The time-stepping engine's defaults (analytic.timestep.TimestepOptions; written out so that building the parser
#: does not import numba; tested equal). Studies converge by default; `snake periodic` takes one n unless --converge.
TIMESTEP_DEFAULTS = {"steps_per_period": 4096, "converge_rtol": 1e-4}


def add_timestep_args(p: argparse.ArgumentParser) -> None:
    """The time-stepping engine's options (--engine timestep; analytic.timestep)."""
    g = p.add_argument_group("time-stepping engine (--engine timestep: Moreau-Jean, Coulomb's law solved at each step)")
    g.add_argument("--steps-per-period", type=int, default=None, metavar="N",
                   help=f"grid steps per period (default {TIMESTEP_DEFAULTS['steps_per_period']}; with --converge "
                        "the first level)")
    g.add_argument("--converge", action="store_true", default=None,
                   help="N, 2N, 4N, ... steps until Richardson's extrapolation of Delta d settles; the result "
                        "carries the extrapolated values, an error estimate and the observed order")
    g.add_argument("--converge-rtol", type=float, default=None, metavar="R",
                   help=f"--converge's tolerance on Delta d, relative (default {TIMESTEP_DEFAULTS['converge_rtol']:g})")


def timestep_options_from_args(a: argparse.Namespace) -> tuple:
    """PeriodicPoint.options of --engine timestep, every value written out (it enters the cache identity), or ()
    for another engine; ValueError names a bad or misplaced flag."""
    given = {k: getattr(a, k, None) for k in ("steps_per_period", "converge", "converge_rtol")}
    if getattr(a, "engine", None) != "timestep":
        for k, v in given.items():
            if v is not None:
                raise ValueError(f"--{k.replace('_', '-')} applies to --engine timestep only")
        return ()
    n = given["steps_per_period"] if given["steps_per_period"] is not None else TIMESTEP_DEFAULTS["steps_per_period"]
    if not 8 <= n <= 1 << 18:  # TimestepOptions.max_steps_per_period
        raise ValueError(f"--steps-per-period must be an integer in 8 .. {1 << 18}, got {n!r}")
    converge = bool(given["converge"])
    if given["converge_rtol"] is not None and not converge:
        raise ValueError("--converge-rtol applies with --converge only")
    out = [("steps_per_period", int(n)), ("converge", converge)]
    if converge:
        r = given["converge_rtol"] if given["converge_rtol"] is not None else TIMESTEP_DEFAULTS["converge_rtol"]
        out.append(("converge_rtol", require_positive("--converge-rtol", r)))
    return tuple(out)


#: --mujoco-start choices (snake_mj.mujoco_engine.sim.STARTS but the benchmark's "hybrid-velocity"; written out so
#: that building the parser does not import mujoco), the first the default.
MUJOCO_STARTS = ("hybrid", "paper")


def add_mujoco_start_arg(p: argparse.ArgumentParser) -> None:
    """--mujoco-start: where a MuJoCo periodic run starts (snake_mj.mujoco_engine.sim.start_state)."""
    p.add_argument("--mujoco-start", choices=MUJOCO_STARTS, default=None,
                   help="--engine mujoco: start from the hybrid model's periodic orbit (default; the paper's start "
                        "where it has none) or from the paper's initial condition (cold)")


def mujoco_options_from_args(a: argparse.Namespace) -> tuple:
    """PeriodicPoint.options of --engine mujoco: (("start", S),), S written out (it enters the cache identity), or
    () for another engine; ValueError where --mujoco-start is given for another engine or is not a choice."""
    start = getattr(a, "mujoco_start", None)
    if getattr(a, "engine", None) != "mujoco":
        if start is not None:
            raise ValueError("--mujoco-start applies to --engine mujoco only")
        return ()
    start = MUJOCO_STARTS[0] if start is None else start
    if start not in MUJOCO_STARTS:
        raise ValueError(f"--mujoco-start must be one of {', '.join(MUJOCO_STARTS)}, got {start!r}")
    return (("start", start),)


def engine_options_from_args(a: argparse.Namespace) -> tuple:
    """PeriodicPoint.options of the engine's own flags: the smooth engine's, the time stepper's or MuJoCo's start."""
    return smooth_options_from_args(a) + timestep_options_from_args(a) + mujoco_options_from_args(a)


#: The prototype knobs (--model ...; snake_mj.mujoco_engine.prototype.PrototypeOptions field each sets).
MODEL_KNOBS = {"com_height": "com_height", "wheel_pairs": "track", "wheel_radius": "wheel_radius",
               "wheel_mass": "wheel_mass", "servo_torque_limit": "servo_torque_limit",
               "servo_bandwidth": "servo_bandwidth"}
#: Knobs the hybrid model has no counterpart of (--engine analytic / smooth refuse them).
MUJOCO_ONLY_KNOBS = ("wheel_mass", "servo_torque_limit", "servo_bandwidth")


def add_model_args(p: argparse.ArgumentParser) -> None:
    """The MuJoCo model's idealisations (snake_mj.mujoco_engine.prototype; models/README.md)."""
    g = p.add_argument_group("model idealisations (--engine mujoco; --com-height, --wheel-pairs, --wheel-radius also "
                             "set the hybrid model's load geometry)")
    g.add_argument("--model", choices=("ideal", "prototype"), default="ideal",
                   help="ideal: the paper's assumptions (N_i = m_i g, point wheels, exact servos); prototype: a "
                        "tabletop build (free chain on wheel pairs, raised centre of mass, real wheels, hobby servos)")
    g.add_argument("--com-height", type=float, default=None, metavar="DZ",
                   help="centre of mass above the axle [m] (needs wheel pairs)")
    g.add_argument("--wheel-pairs", type=float, default=None, metavar="TRACK",
                   help="a wheel pair per link, TRACK apart [m]: the chain stands free on its wheels")
    g.add_argument("--wheel-radius", type=float, default=None, metavar="R", help="wheel radius [m]")
    g.add_argument("--wheel-mass", type=float, default=None, metavar="M", help="mass of each wheel [kg]")
    g.add_argument("--servo-torque-limit", type=float, default=None, metavar="T",
                   help="bound on each joint's servo torque [N m] (needs a servo bandwidth)")
    g.add_argument("--servo-bandwidth", type=float, default=None, metavar="W",
                   help="servo bandwidth [rad/s]: kp = J W^2, kv = 2 zeta J W")


def prototype_from_args(a: argparse.Namespace):
    """The PrototypeOptions of --model and its knobs (each overriding the preset); ValueError names a bad option."""
    from dataclasses import replace

    from snake_mj.prototype_options import PrototypeOptions

    model = getattr(a, "model", "ideal")
    if model not in ("ideal", "prototype"):
        raise ValueError(f"--model must be ideal or prototype, got {model!r}")
    p = PrototypeOptions.prototype() if model == "prototype" else PrototypeOptions.ideal()
    changes = {}
    for knob, fld in MODEL_KNOBS.items():
        v = getattr(a, knob, None)
        if v is None:
            continue
        flag = f"--{knob.replace('_', '-')}"
        v = require_positive(flag, v) if knob != "com_height" else v
        if knob == "com_height" and not v >= 0:
            raise ValueError(f"{flag} must be >= 0, got {v!r}")
        changes[fld] = v
    if "track" in changes:
        changes["free_chain"] = True
    try:
        return replace(p, **changes)
    except ValueError as exc:
        given = ", ".join(f"--{k.replace('_', '-')}" for k in MODEL_KNOBS if getattr(a, k, None) is not None)
        raise ValueError(f"--model {model}{' with ' + given if given else ''}: {exc}") from None


def model_from_args(a: argparse.Namespace, robot: Robot) -> tuple[Robot, tuple]:
    """(robot, PeriodicPoint options) of the --model options for the engine: --engine mujoco gets
    (("prototype", P),) unless P is the ideal model (then (), so default runs keep their identity); the
    hybrid engines get P's load geometry (analytic.robot.LoadGeometry) on the robot and refuse the
    MuJoCo-only knobs (no servo, no wheel inertia)."""
    from dataclasses import replace

    p = prototype_from_args(a)
    if getattr(a, "engine", "analytic") == "mujoco":
        return robot, (() if p.is_ideal else (("prototype", p),))
    for knob in MUJOCO_ONLY_KNOBS:
        if getattr(a, knob, None) is not None:
            raise ValueError(f"--{knob.replace('_', '-')} applies to --engine mujoco only: the hybrid model has no "
                             "servo or wheel inertia (its shape is prescribed exactly, Eq. 9)")
    load = p.load_geometry()
    if load is not None and getattr(a, "engine", "analytic") == "smooth":
        raise ValueError("--com-height / --wheel-pairs / --model prototype: the smooth-friction engine keeps "
                         "N_i = m_i g (coupled normal forces are the hybrid model's, --engine analytic)")
    return (robot if load is None else replace(robot, load=load)), ()


def _given(a: argparse.Namespace, prefix: str) -> dict[int, float]:
    return {i: getattr(a, f"{prefix}{i}") for i in range(MAX_LINKS) if getattr(a, f"{prefix}{i}", None) is not None}


def robot_from_args(a: argparse.Namespace) -> Robot:
    """RobotParams for --links 3 (the paper's robot), ChainParams otherwise; ValueError names a bad option."""
    n = getattr(a, "links", 3)
    if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= MAX_LINKS:
        raise ValueError(f"--links must be an integer 2 .. {MAX_LINKS}, got {n!r}")
    masses, mus = _given(a, "m"), _given(a, "mu")
    for name, vals in (("m", masses), ("mu", mus)):
        extra = sorted(i for i in vals if i >= n)
        if extra:
            raise ValueError(f"--{name}{extra[0]} names link {extra[0]}, but --links {n} has links 0 .. {n - 1}")
    m = [masses.get(i, 0.17) for i in range(n)]
    mu = [mus.get(i, a.mu) for i in range(n)]
    for flag, v in [("--h", a.h), ("--l", a.l), ("--g", a.g), ("--mu", a.mu)] + \
            [(f"--m{i}", x) for i, x in masses.items()] + [(f"--mu{i}", x) for i, x in mus.items()]:
        require_positive(flag, v)  # name the option, not the field it fills
    if n == 3:
        return RobotParams(h=a.h, l=a.l, m0=m[0], m1=m[1], m2=m[2], mu0=mu[0], mu1=mu[1], mu2=mu[2], g=a.g)
    return ChainParams(tuple(LinkParams(a.h if i == 0 else a.l, m[i], mu[i]) for i in range(n)), a.g)


def gait_spec_from_args(a: argparse.Namespace) -> GaitSpec:
    """The gait the options describe, before a frequency is given (snake_mj.studies.params.GaitSpec)."""
    alphas = tuple(sorted(_given(a, "alpha").items()))
    common = dict(n_links=getattr(a, "links", 3), alphas=alphas, beta1=a.beta1, beta2=a.beta2, beta=a.beta, lag=a.lag)
    if a.gait_file is not None:
        return GaitSpec("file", fourier=gait_from_file(a.gait_file, omega=1.0), **common)
    return GaitSpec(a.gait, **common)


def gait_from_args(a: argparse.Namespace, omega: float) -> AnyGait:
    """The gait the options describe, for the chain of --links N; ValueError names a bad option."""
    spec = gait_spec_from_args(a)
    if spec.kind == "file" and spec.fourier.n_joints != spec.n_links - 1:
        raise ValueError(f"--gait-file {a.gait_file} drives {spec.fourier.n_joints} joints, but --links "
                         f"{spec.n_links} has {spec.n_links - 1}")
    return spec.gait(omega)
