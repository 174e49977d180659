"""One entry point per engine: (engine name, robot, gait) -> PeriodicResult / periodic --json dict.

MuJoCo is imported only when the mujoco engine is asked for, so the analytic engine works
without it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, is_dataclass

import numpy as np

from analytic.gaits import AnyGait
from analytic.robot import Robot, robot_identity
from analytic.trajectory import PeriodicResult

ENGINES = ("analytic", "mujoco", "smooth", "timestep")
#: Each engine as prose names it (the report, the command's messages): one name per engine (issue 20).
ENGINE_PROSE = {"analytic": "hybrid model", "mujoco": "MuJoCo", "smooth": "smooth-friction engine",
                "timestep": "time stepper"}


METHODS = ("fixed-point", "transient")
def releases_gil(engine: str, method: str = "fixed-point") -> bool:
    """Whether ``engine``'s points (by ``method``) spend their time in numba kernels compiled ``nogil``
    (analytic.jit), so that threads of one process run them in parallel (snake_mj.studies.executor): the hybrid
    model's fixed points (whole periods in the compiled driver) and the time stepper, where numba is installed.
    Not the hybrid model's transient method and the smooth engine (scipy's solve_ivp drives them: Python between
    short compiled calls), nor MuJoCo (each period recorded and post-processed in numpy): worker processes there.
    Measured on the 321-point shifted-circle sweep, 2 cores: fixed points 5.7 s on threads against 8.5 s on
    processes; transient points 197 s on threads (scripts/bench_sweep.py)."""
    from analytic.jit import HAVE_NUMBA

    return HAVE_NUMBA and ((engine == "analytic" and method == "fixed-point") or engine == "timestep")


def run_periodic(engine: str, robot: Robot, gait: AnyGait, method: str = "fixed-point", **kw) -> PeriodicResult:
    """The periodic steady state of ``gait`` on ``robot`` from the named engine.

    method (analytic engine only): "fixed-point" - Newton on the hybrid Poincare map, with Floquet
    multipliers (analytic.poincare, the default); "transient" - period after period until the
    section state repeats (analytic.periodic, the paper's way; the checked reference).
    The smooth-friction engine (analytic.smooth; ``kw``: SmoothOptions fields) takes the same two:
    Newton on its Poincare map, or period after period. The time-stepping engine (analytic.timestep;
    ``kw``: TimestepOptions fields) finds the fixed point of its period map; it has no transient method.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    res = _run(engine, robot, gait, method, kw)
    from analytic.metrics import normal_force_ratio

    res.info.setdefault("normal_force_ratio", normal_force_ratio(res.trajectory, robot))
    return add_orbit_keys(res, engine, robot, kw)


def add_orbit_keys(res: PeriodicResult, engine: str, robot: Robot, kw: dict | None = None) -> PeriodicResult:
    """``res`` with the keys every engine's orbit carries beyond its own (where it lacks them): the friction usage,
    its slip floor and its motion count at the common floor, slip_percent_common (docs/design.md, "Slip %: one
    meaning")."""
    from analytic.metrics import common_slip_percent, friction_usage

    res.info.setdefault("friction_usage", friction_usage(res.trajectory, robot))
    res.info.setdefault("slip_floor", slip_floor(engine, kw))
    res.info.setdefault("slip_percent_common", common_slip_percent(res, robot.length_scale))
    return res


def slip_floor(engine: str, kw: dict | None = None) -> float | None:
    """The lateral velocity [l omega] above which ``engine`` counts a wheel as slipping: 0 for the hybrid model
    (its mode: a slipping wheel moves), the time stepper's creep_floor, MuJoCo's MOVING_FLOOR (its own result
    carries the floor measured in the run, analytic.slip_estimate, and keeps it); None for the smooth engine,
    whose slip threshold is its own regularised law's (analytic.smooth)."""
    if engine == "analytic":
        return 0.0
    if engine == "timestep":
        from analytic.timestep import TimestepOptions

        return float((kw or {}).get("creep_floor", TimestepOptions.creep_floor))
    if engine == "mujoco":
        from analytic.metrics import COMMON_SLIP_FLOOR

        return COMMON_SLIP_FLOOR
    return None


def _run(engine: str, robot: Robot, gait: AnyGait, method: str, kw: dict) -> PeriodicResult:
    if engine == "analytic":
        if method == "transient":
            from analytic.periodic import periodic_solution

            return periodic_solution(robot, gait, **kw)
        from analytic.poincare import periodic_fixed_point

        return periodic_fixed_point(robot, gait, **kw)
    if engine == "smooth":
        from analytic.smooth import smooth_periodic

        return smooth_periodic(robot, gait, method="transient" if method == "transient" else "newton", **kw)
    if engine == "timestep":
        if method == "transient":
            raise ValueError("--engine timestep finds the fixed point of its period map: --method transient "
                             "is the hybrid and smooth engines' option")
        from analytic.timestep import timestep_periodic

        return timestep_periodic(robot, gait, **kw)
    if engine == "mujoco":
        from snake_mj.mujoco_engine.sim import periodic

        return periodic(robot, gait, **kw)
    raise ValueError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")


@dataclass(frozen=True)
class PeriodicPoint:
    """Picklable omega -> periodic --json dict, for sweeps and root-finding (``param`` = omega or beta)."""

    engine: str
    robot: Robot
    gait: AnyGait
    param: str = "omega"
    options: tuple = ()
    method: str = "fixed-point"
    #: Runs of neighbours, each fixed point started from the last one's (see :func:`continued_json`). Off where a
    #: study wants the orbit reached from the paper's initial condition at every point (the circle study: its
    #: gait has coexisting orbits, and it follows them itself).
    continuation: bool = True

    def identity(self) -> dict:
        """What a cached result depends on (snake_mj.studies.sweep refuses to mix settings in one file)."""
        gait = dict(self.gait.identity())
        if self.param == "omega":
            gait["omega"] = None
        ident = {"engine": self.engine, "robot": robot_identity(self.robot), "param": self.param, "gait": gait,
                 "method": self.method if self.engine in ("analytic", "smooth") else None,
                 "options": [[k, _option_identity(v)] for k, v in self.options]}
        ident.update(engine_identity(self.engine))
        if self.param == "beta":  # amplitude presets: the betas are the sweep, not the identity
            ident["gait"].update(beta1=None, beta2=None)
        return ident

    @property
    def releases_gil(self) -> bool:
        return releases_gil(self.engine, self.method)

    def warm(self) -> None:
        """Compile (or load) the analytic engine's kernels in this process before workers start."""
        if self.engine == "analytic":
            warm_kernel()
        elif self.engine == "smooth":
            from analytic.smooth import warm

            warm()
        elif self.engine == "timestep":
            from analytic.timestep import warm as warm_timestep

            warm_timestep()

    @property
    def continues(self) -> bool:
        """Whether a sweep hands this function runs of neighbours (:meth:`continue_from`)."""
        return self.continuation and continues(self.engine, self.method)

    def setting(self, value: float) -> tuple[Robot, AnyGait]:
        """(robot, gait) at the sweep parameter's ``value``."""
        if self.param == "omega":
            return self.robot, self.gait.with_omega(value)
        if self.param == "beta":
            from analytic.gaits import preset_gait

            return self.robot, preset_gait(self.gait.name, self.gait.omega, beta=value)
        raise ValueError(f"unknown sweep parameter {self.param!r}")

    def __call__(self, value: float) -> dict:
        return self.continue_from(value, None)[0]

    def continue_from(self, value: float, history: History | None) -> tuple[dict, History | None]:
        """(the periodic --json dict at ``value``, the history for its neighbour): see :func:`continue_point`."""
        robot, gait = self.setting(value)
        out, nxt = continue_point(self.engine, robot, gait, self.method, self.options, value, history)
        out[self.param] = value
        return out, nxt


def _option_identity(v):
    """An engine option as plain JSON: its own identity() where it has one (e.g. PrototypeOptions), a
    dataclass's fields, or the value."""
    if hasattr(v, "identity"):
        return v.identity()
    return asdict(v) if is_dataclass(v) else v


def periodic_json(engine: str, robot: Robot, gait: AnyGait, method: str = "fixed-point", options: tuple = ()) -> dict:
    """The `snake periodic --json` dict of one point, with the residual and, if it did not converge, the reason."""
    return _json_of(run_periodic(engine, robot, gait, method=method, **dict(options)))


def _json_of(res: PeriodicResult) -> dict:
    out = res.as_json()
    out["residual"] = res.info.get("residual")
    if res.info.get("reason"):
        out["reason"] = res.info["reason"]
    return out


#: A fixed point's (section state xi, section mode, dP there in xi's coordinates or None) (analytic.poincare): where
#: a neighbour's Newton starts, and the Jacobian its first steps may use (a chord: _newton's jac0).
Start = tuple
#: A continued run so far: (parameter value, xi, mode, dP or None) of its last (up to) three fixed points.
History = tuple[tuple, ...]


def continues(engine: str, method: str) -> bool:
    """Whether points of ``engine`` / ``method`` can start from a neighbour's orbit: the hybrid model's Newton."""
    return engine == "analytic" and method == "fixed-point"


def _along(values: list) -> list[float] | None:
    """Positions of sweep values on one line (floats, or (x, y) pairs that differ in one coordinate only)."""
    if all(isinstance(v, (int, float)) for v in values):
        return [float(v) for v in values]
    if not all(isinstance(v, tuple) and len(v) == len(values[0]) for v in values):
        return None
    moving = [i for i in range(len(values[0])) if len({v[i] for v in values}) > 1]
    return [float(v[moving[0]]) for v in values] if len(moving) == 1 else None


def predict(history: History, value) -> Start | None:
    """Newton's start at ``value`` from the run's last fixed points: the polynomial through the last three (or
    two) that share the section mode and lie on one line with ``value``, extrapolated (an O(step^3) guess: one
    Newton step then reaches the solver's target, where the secant's O(step^2) guess needed two), else the last
    fixed point (O(step)), else None (a cold start)."""
    if not history:
        return None
    _, xi1, m1 = history[-1][:3]
    jac = history[-1][3] if len(history[-1]) > 3 else None  # its dP: Newton's Jacobian at the guess (a chord)
    same = [h for h in history[-3:] if h[2] == m1]
    two = [h for h in same[-2:] if len(h) > 3 and h[3] is not None]
    if len(two) == 2:  # dP along the branch (the last point's among them), extrapolated to first order
        pos = _along([h[0] for h in two] + [value])
        if pos is not None and pos[1] != pos[0]:
            jac = two[1][3] + (two[1][3] - two[0][3]) * ((pos[2] - pos[1]) / (pos[1] - pos[0]))
    while len(same) >= 2:
        pos = _along([h[0] for h in same] + [value])
        if pos is not None and len(set(pos[:-1])) == len(pos) - 1:
            guess = np.zeros_like(xi1)
            for j, h in enumerate(same):  # Lagrange's form of the interpolating polynomial, at value
                w = 1.0
                for k in range(len(same)):
                    if k != j:
                        w *= (pos[-1] - pos[k]) / (pos[j] - pos[k])
                guess = guess + w * h[1]
            return guess, m1, jac
        same = same[1:]
    return xi1, m1, jac


def continue_point(engine: str, robot: Robot, gait: AnyGait, method: str, options: tuple, value,
                   history: History | None) -> tuple[dict, History | None]:
    """(the periodic --json dict at ``value``, the history for the next point): :func:`continued_json` from the
    run's :func:`predict`-ed start."""
    out, fixed = continued_json(engine, robot, gait, method, options, predict(history or (), value))
    return out, (None if fixed is None else tuple((history or ())[-2:]) + ((value, *fixed),))


def continued_json(engine: str, robot: Robot, gait: AnyGait, method: str, options: tuple,
                   start: Start | None) -> tuple[dict, Start | None]:
    """(the periodic --json dict, its fixed point as a start for the next point): the point's fixed point found
    by Newton started at ``start`` (a neighbour's section state, or the secant through two: xi is normalised by
    l omega, so it carries over), no transient; where that does not converge, or there is no start, the cold
    start from the paper's initial condition, as :func:`periodic_json`. A continued result says so: ``branch``
    "continued" (the cold one: "periodic").

    Issue 21: a sweep point's fixed point is a near-perfect guess for its neighbour's. The results agree with
    the cold start's to Newton's accuracy (tests/test_continuation.py, on the dense sweeps) wherever the
    orbit is unique; where orbits coexist, a run keeps the branch it starts on, and the sweep's runs audit
    it (snake_mj.studies.executor.continued_calls).
    """
    kw = dict(options)
    res = None
    if start is not None and continues(engine, method):
        try:
            jac0 = start[2] if len(start) > 2 else None
            res = run_periodic(engine, robot, gait, method, xi0=start[0], mode0=start[1], transient_periods=0,
                               jac0=jac0, **kw)
        except (ArithmeticError, RuntimeError):  # HybridSimulationError (a RuntimeError): the cold start decides
            res = None
        if res is not None and res.converged:
            res.info["branch"] = "continued"
        else:
            res = None
    if res is None:
        res = run_periodic(engine, robot, gait, method, **kw)
    nxt = None
    if res.converged and continues(engine, method) and "section_state" in res.info:
        jac = res.info.get("section_jacobian")
        nxt = (np.array(res.info["section_state"], dtype=float), tuple(int(c) for c in res.info["section_mode"]),
               None if jac is None else np.array(jac, dtype=float))
    return _json_of(res), nxt


def engine_identity(engine: str) -> dict:
    """What an engine's results depend on beyond the parameters: MuJoCo's version and the model file's hash."""
    if engine != "mujoco":
        return {}
    from snake_mj.mujoco_engine.model import MODEL_PATH  # noqa: I001 (first: it imports mujoco with SIGINT blocked)
    import hashlib
    import mujoco
    from analytic.slip_estimate import SLIP_VERSION
    from snake_mj.mujoco_engine.sim import START_VERSION

    return {"mujoco": mujoco.__version__, "model_sha256": hashlib.sha256(MODEL_PATH.read_bytes()).hexdigest()[:16],
            "start_version": START_VERSION, "slip_version": SLIP_VERSION}


def warm_kernel() -> None:
    """Load the compiled analytic kernel in this process (before forking sweep workers); no-op without numba."""
    try:
        from analytic.fast_kernel import warm
    except ImportError:
        return
    warm()


#: The kernel modules (analytic.warm.KERNELS) compiled side by side on a cold cache: the longest alone, the rest
#: together (measured cold: fast_kernel 69-73 s; timestep 23 s and smooth 9 s).
KERNEL_GROUPS = (("fast_kernel",), ("timestep", "smooth"))


def compile_kernels(groups: tuple[tuple[str, ...], ...] = KERNEL_GROUPS) -> bool:
    """Compile the numba kernels into their on-disk cache in one process per group (``python3 -m analytic.warm``),
    side by side: on 2 cores a cold start takes the longest group's time (~70 s) instead of the sum (~100 s). True
    when every group compiled; otherwise (a failure is not fatal) the kernels compile in this process on first use,
    as they always could. The processes run in their own session, so a terminal's Ctrl-C reaches only this one,
    which kills them on its way out."""
    import subprocess
    import sys

    procs = [subprocess.Popen([sys.executable, "-m", "analytic.warm", *g], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True) for g in groups]
    try:
        codes = [p.wait() for p in procs]  # every group to its end: one failing leaves the others compiling
        return all(c == 0 for c in codes)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
