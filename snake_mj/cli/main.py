"""The `snake` command (contract: docs/design.md): periodic, sweep, optimize, map, orbits; studies.py adds compare,
report, reproduce and render."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys

from snake_mj.cli import studies
from snake_mj.cli.args import (
    ENGINES,
    EXIT_BAD_INPUT,
    EXIT_NOT_CONVERGED,
    EXIT_SIMULATION_FAILED,
    add_gait_args,
    add_method_arg,
    add_model_args,
    add_mujoco_start_arg,
    add_robot_args,
    add_smooth_args,
    add_timestep_args,
    engine_options_from_args,
    file_omega,
    gait_from_args,
    gait_spec_from_args,
    model_from_args,
    omega_from_args,
    robot_from_args,
)
from snake_mj.cli.figures import FigureError, drawing
from snake_mj.cli.progress import engine_text, orbit_starts_bar, ticking
from snake_mj.studies.engines import PeriodicPoint, run_periodic


def cmd_optimize(a: argparse.Namespace) -> int:
    if a.over.strip() != "omega":
        return cmd_optimize_gait(a)
    from analytic.optimize import optimal_frequency
    from snake_mj.studies.gait_optimize import METRIC_TEXT

    # The frequency-only optimum is the hybrid model's bracketing search: refuse what it would ignore
    # (a value other than the parser's default, build_parser's "optimize").
    ignored = [flag for flag, given in (("--engine", a.engine != "analytic"), ("--bounds", a.bounds is not None),
                                        ("--budget", a.budget != 1500), ("--method", a.method != "fixed-point"),
                                        ("--jobs", a.jobs is not None), ("--scheduler", a.scheduler is not None))
               if given]
    if ignored:
        raise ValueError(f"{', '.join(ignored)} {'applies' if len(ignored) == 1 else 'apply'} only with --over "
                         "naming gait parameters (e.g. --over beta1,omega); the frequency-only optimum (--over "
                         "omega, the default) is the hybrid model's (analytic) search over --omega-min..--omega-max")
    if not (0 < a.omega_min < a.omega_max < float("inf")):  # nan fails every comparison
        raise ValueError(f"need 0 < --omega-min < --omega-max < inf, got {a.omega_min}, {a.omega_max}")
    robot = robot_from_args(a)
    gait = gait_from_args(a, a.omega_min)
    try:
        with ticking(f"optimize analytic {METRIC_TEXT[a.objective]}: the best frequency in [{a.omega_min:g}, "
                     f"{a.omega_max:g}] rad/s (scan, then Brent)"):
            res = optimal_frequency(robot, gait, a.objective, a.omega_min, a.omega_max)
    except RuntimeError as exc:
        if "no periodic orbit" not in str(exc):
            raise
        print(f"snake: not converged: {exc}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    res = {"engine": "analytic", **res}  # the key every other optimum and result carries
    if a.json:
        print(json.dumps(res))
    else:
        from snake_mj.cli.tables import plain_table

        print(plain_table({k: res[k] for k in ("objective", "omega", "value", "at_boundary", "bracket", "evaluations")},
                          {"value": "l (per period)" if a.objective == "delta_d" else "m/s", "bracket": "rad/s",
                           "evaluations": "periodic orbits"}))
    return 0


def cmd_optimize_gait(a: argparse.Namespace) -> int:
    """`snake optimize --over alpha1,...`: the best Eq. 9 gait in a box (snake_mj.studies.gait_optimize)."""
    from analytic.gaits import Gait
    from snake_mj.studies.executor import available_cores
    from snake_mj.studies.gait_optimize import optimal_gait, parse_bounds, parse_over

    over = parse_over(a.over)
    if not (0 < a.omega_min < a.omega_max < float("inf")):  # nan fails every comparison
        raise ValueError(f"need 0 < --omega-min < --omega-max < inf, got {a.omega_min}, {a.omega_max}")
    robot = robot_from_args(a)
    base = gait_from_args(a, a.omega_min)
    if not isinstance(base, Gait):
        raise ValueError("--over optimises the paper's gait (Eq. 9): use a preset --gait with --links 3")
    bounds = parse_bounds(a.bounds, over)
    if "omega" not in over:
        bounds["omega"] = (a.omega_min, a.omega_max)
    jobs = a.jobs if a.jobs is not None else available_cores()
    out = optimal_gait(a.engine, robot, base, over, a.objective, bounds, budget=a.budget, jobs=jobs,
                       scheduler=a.scheduler, method=a.method)
    print(json.dumps(out, allow_nan=False, indent=None if a.json else 1))
    if not out["converged"]:
        print("snake: the best gait found has no converged periodic orbit", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    return 0


def cmd_periodic(a: argparse.Namespace) -> int:
    robot, model_options = _model(a, robot_from_args(a))
    gait = gait_from_args(a, a.omega)
    # One orbit reports no count of its own; the smooth engine's takes up to a minute, MuJoCo's and the time
    # stepper's seconds: a line that ticks (from TICK_DELAY_S on, so a fast run says nothing).
    with ticking(f"periodic orbit, {a.engine}, {a.gait_file or a.gait} at omega = {a.omega:g} rad/s"):
        res = run_periodic(a.engine, robot, gait, method=a.method,
                           **dict(engine_options_from_args(a) + model_options))
    out = res.as_json()
    if a.json:
        print(json.dumps(out, allow_nan=False))
    else:
        from snake_mj.cli.tables import plain_table

        print(plain_table(out))
    if not res.converged:
        why = res.info.get("reason") or f"residual {res.info.get('residual')}"
        print(f"not converged after {res.periods} periods: {why}", file=sys.stderr)
        return 3
    return 0


def _model(a: argparse.Namespace, robot):
    """(robot, options) of --model and its knobs (snake_mj.cli.args.model_from_args), with a note on stderr where
    the hybrid model takes only the prototype's load geometry."""
    if a.engine != "mujoco" and a.model == "prototype":
        print("snake: note: the hybrid model takes the prototype's load geometry (centre-of-mass height, track) "
              "only; it has no servo or wheel inertia", file=sys.stderr)
    return model_from_args(a, robot)


def cmd_sweep(a: argparse.Namespace) -> int:
    from snake_mj.studies.store import check_output_file
    from snake_mj.studies.sweep import frange, sweep

    out = check_output_file(a.out)
    robot, model_options = _model(a, robot_from_args(a))
    gait = gait_from_args(a, a.omega_min)
    omegas = frange(a.omega_min, a.omega_max, a.omega_step)
    if a.engine == "mujoco":
        from snake_mj.mujoco_engine.sim import check_resolved

        check_resolved(a.omega_max)
    fn = PeriodicPoint(a.engine, robot, gait, method=a.method, options=engine_options_from_args(a) + model_options,
                       continuation=not a.cold_starts)
    res = sweep(fn, omegas, out, jobs=a.jobs, label=f"sweep {a.engine} {a.gait_file or a.gait}", scheduler=a.scheduler)
    bad = [r for r in res.rows if str(r["converged"]).lower() != "true" or r["error"]]
    print(f"wrote {out}: {len(res.rows)} points asked, {res.computed} computed by this run, {res.reused} reused; "
          f"the file holds {res.held} points; {len(bad)} failed or not converged", file=sys.stderr)
    for r in bad:
        print(f"  omega = {r['omega']}: {r['error']}", file=sys.stderr)
    return 0 if not bad else 3


def cmd_map(a: argparse.Namespace) -> int:
    from snake_mj.report.maps import map_figures
    from snake_mj.studies.compare import engine_options
    from snake_mj.studies.executor import available_cores
    from snake_mj.studies.maps import Axis, MapPoint, run_map
    from snake_mj.studies.store import check_output_dir

    x, y = Axis.parse(a.x, "--x"), Axis.parse(a.y, "--y")
    from snake_mj.cli.ranges import check_axis

    for flag, ax in (("--x", x), ("--y", y)):
        check_axis(flag, ax.name, ax.start, ax.stop)
    if a.omega is None and "omega" not in (x.name, y.name):
        a.omega = file_omega(a)
    if a.omega is None and "omega" not in (x.name, y.name):
        raise ValueError("--omega is needed unless omega is one of the map's axes or the --gait-file gives it")
    if a.omega is not None and "omega" in (x.name, y.name):
        raise ValueError(f"--omega {a.omega:g} would be ignored: omega is an axis of the map; drop --omega")
    if a.omega is not None and not (a.omega > 0 and a.omega != float("inf")):  # also refuses nan
        raise ValueError(f"--omega must be a finite frequency > 0 rad/s, got {a.omega!r}")
    out = check_output_dir(a.out)
    if a.engine == "mujoco":
        from snake_mj.mujoco_engine.sim import check_resolved

        check_resolved(max(ax.stop for ax in (x, y) if ax.name == "omega") if "omega" in (x.name, y.name)
                       else a.omega)
    point = MapPoint(a.engine, robot_from_args(a), gait_spec_from_args(a), 1.0 if a.omega is None else a.omega,
                     x.name, y.name, method=a.method,  # 1.0: a placeholder, each point sets omega when it is an axis
                     options=engine_options("timestep") if a.engine == "timestep" else (),  # converged, as in studies
                     continuation=not a.cold_starts)
    jobs = a.jobs if a.jobs is not None else available_cores()
    res = run_map(point, x, y, out, jobs=jobs, scheduler=a.scheduler)
    bad = [r for r in res.rows if str(r["converged"]) != "True" or r["error"]]
    with drawing("the map's figures", str(res.path)):
        figs = map_figures(res.rows, x.name, y.name, out, title=f"{engine_text(a.engine)}, "
                           f"{a.gait_file or a.gait}, {robot_from_args(a).n_links} links")
    print(f"wrote {res.path}: {len(res.rows)} points asked, {res.computed} computed by this run, {res.reused} "
          f"reused; the file holds {res.held} points; {len(bad)} failed or not converged; figures: "
          f"{', '.join(p.name for p in figs)}", file=sys.stderr)
    for r in bad[:20]:
        print(f"  {x.name} = {r[x.name]}, {y.name} = {r[y.name]}: {r['error']}", file=sys.stderr)
    return 0 if not bad else EXIT_NOT_CONVERGED


#: Most starts one `snake orbits` search may take: all_orbits draws every start first and each is a fixed point of up
#: to a second or so (--starts 1e9 ran on without end, filling memory).
MAX_STARTS = 1000
#: --starts / --seed when not given (build_parser leaves them None, so a one-run engine can tell they were given).
ORBIT_STARTS, ORBIT_SEED = 16, 0


def _orbit_search_args(a: argparse.Namespace) -> None:
    """Refuse what `snake orbits` would misuse or ignore, naming the flag (before any work); fill in --starts and
    --seed."""
    if not (a.omega > 0 and a.omega != float("inf")):  # also refuses nan
        raise ValueError(f"--omega must be a finite frequency > 0 rad/s, got {a.omega!r}")
    if a.engine in ONE_RUN_ENGINES:
        given = [flag for flag, v in (("--starts", a.starts), ("--seed", a.seed)) if v is not None]
        if given:
            raise ValueError(f"{' and '.join(given)} would be ignored: --engine {a.engine} has one start, its own "
                             "run from the paper's initial condition (the multi-start search is --engine analytic's)")
    a.starts = ORBIT_STARTS if a.starts is None else a.starts
    a.seed = ORBIT_SEED if a.seed is None else a.seed
    if not 1 <= a.starts <= MAX_STARTS:
        raise ValueError(f"--starts must be an integer 1 .. {MAX_STARTS:,}, got {a.starts}")
    if a.seed < 0:  # numpy's generator takes none: its own error named no flag
        raise ValueError(f"--seed must be an integer >= 0, got {a.seed}")


#: The engines `snake orbits` runs once (their run from the paper's initial condition), not a multi-start search.
ONE_RUN_ENGINES = ("mujoco", "smooth", "timestep")


def cmd_orbits(a: argparse.Namespace) -> int:
    """`snake orbits`: every periodic orbit a multi-start search finds (analytic.poincare.all_orbits)."""
    from snake_mj.studies.engines import add_orbit_keys

    _orbit_search_args(a)
    robot = robot_from_args(a)
    gait = gait_from_args(a, a.omega)
    what = f"orbits {a.engine} {a.gait_file or a.gait} at omega = {a.omega:g} rad/s"
    if a.engine in ONE_RUN_ENGINES:  # one start: the engine's run from the paper's initial condition
        with ticking(f"{what}: the one start"):
            res = run_periodic(a.engine, robot, gait)
        found = {"orbits": [(res, {"basin": 1.0})] if res.converged else [], "starts": 1,
                 "unresolved": [] if res.converged else [res.info.get("reason") or "not converged"],
                 "periodic_branch": 0 if res.converged else None, "symmetric_gait": None}
    else:
        from analytic.poincare import all_orbits

        with orbit_starts_bar(a.starts, f"{what}: starts"):
            found = all_orbits(robot, gait, n_starts=a.starts, seed=a.seed)
    orbits = []
    for k, (res, extra) in enumerate(found["orbits"]):
        add_orbit_keys(res, a.engine, robot)  # the keys periodic --json has (all_orbits does not add them)
        o = res.as_json()
        o.update({"basin": extra["basin"], "branch": "periodic" if k == found["periodic_branch"] else f"start-{k}",
                  "section_state": res.info.get("section_state"), "section_mode": res.info.get("section_mode"),
                  "coulomb_violation": res.info.get("coulomb_violation")})
        for key in ("symmetric", "mirror", "mirror_of"):
            if key in extra:
                o[key] = extra[key]
        orbits.append(o)
    out = {"orbits": orbits, "starts": found["starts"], "unresolved": found["unresolved"],
           "symmetric_gait": found["symmetric_gait"]}
    if a.json:
        print(json.dumps(out, allow_nan=False))
    else:
        from snake_mj.cli.tables import orbit_table

        print(f"{len(orbits)} orbit(s) from {found['starts']} start(s); {len(found['unresolved'])} unresolved")
        if orbits:
            print(orbit_table(orbits))
        for why in found["unresolved"]:
            print(f"  unresolved start: {_one_line(why)}", file=sys.stderr)  # a reason may hold a state's repr
    return 0 if orbits else EXIT_NOT_CONVERGED


def add_cold_starts_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cold-starts", action="store_true",
                   help="start every fixed point from the paper's initial condition (default: the hybrid model's "
                        "points are solved in runs of neighbours, each started from its neighbours' orbits)")


class HelpFormatter(argparse.HelpFormatter):
    """Each option's help ends with its range and unit (snake_mj.cli.ranges) and its default, where it has one."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        extra = []
        rng = getattr(action.type, "range", None)
        if rng is not None:
            extra.append(f"range {rng.text()}")
        default = action.default
        if (action.option_strings and default not in (None, False, argparse.SUPPRESS) and "default" not in text
                and not isinstance(action, (argparse._HelpAction, argparse._VersionAction))):
            extra.append(f"default: {default:g}" if isinstance(default, float) else f"default: {default}")
        return f"{text} ({'; '.join(extra)})" if extra else text


def apply_ranges(parser: argparse.ArgumentParser) -> None:
    """Every numeric option of ``parser`` and its subcommands gets its range's type function (snake_mj.cli.ranges:
    the one table); a numeric option without a range keeps its plain type (tests/test_cli_inputs.py finds it)."""
    from snake_mj.cli.ranges import RANGES, ranged

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                apply_ranges(sub)
            continue
        flag = next((o for o in action.option_strings if o.startswith("--")), None)
        if flag in RANGES and action.type in (float, int):
            if (action.type is int) != RANGES[flag].integer:
                raise TypeError(f"{flag}: the range table says {'integer' if RANGES[flag].integer else 'number'}")
            action.type = ranged(flag)


class OneLineParser(argparse.ArgumentParser):
    """argparse with its errors on one line, like every other refusal of the command (issue 19: argparse printed
    the whole usage, several lines, before its error): "snake periodic: error: ... (see snake periodic --help)",
    exit 2. The subcommands' parsers are of this class too (add_subparsers takes the parent's class), and show
    each option's range and default (HelpFormatter)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        text = " ".join(message.split())
        commands = [a for a in self._actions if isinstance(a, argparse._SubParsersAction)]
        if commands and text.endswith(f"required: {commands[0].dest}"):  # `snake` alone: say what it takes
            text = "give a command: " + ", ".join(commands[0].choices)
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {text} (see {self.prog} --help)\n")


#: --engine's help: the four engines (docs/design.md, "Engines").
ENGINE_HELP = ("analytic: the paper's hybrid model (Coulomb stick-slip); mujoco: the MuJoCo physics model; smooth: "
               "regularised Coulomb friction; timestep: a Moreau-Jean time stepper")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="snake", description="Wheeled three-link snake with Coulomb stick-slip "
                                "(Yona & Or): the paper's hybrid model and a MuJoCo physics model.")
    import snake_mj

    p.add_argument("--version", action="version", version=f"snake {snake_mj.__version__}")
    sub = p.add_subparsers(dest="cmd", required=True)

    sp = sub.add_parser("periodic", help="periodic steady state of one gait and its metrics")
    sp.add_argument("--engine", choices=ENGINES, default="analytic", help=ENGINE_HELP)
    add_gait_args(sp)
    add_robot_args(sp)
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    add_method_arg(sp)
    add_smooth_args(sp)
    add_timestep_args(sp)
    add_model_args(sp)
    add_mujoco_start_arg(sp)
    sp.set_defaults(fn=cmd_periodic)

    sw = sub.add_parser("sweep", help="frequency sweep to CSV (written as it goes; resumes)")
    sw.add_argument("--engine", choices=ENGINES, default="analytic", help=ENGINE_HELP)
    add_gait_args(sw, omega=False)
    add_robot_args(sw)
    sw.add_argument("--omega-min", type=float, default=2.0, help="first gait frequency of the grid [rad/s]")
    sw.add_argument("--omega-max", type=float, default=10.0, help="last gait frequency of the grid [rad/s], included")
    sw.add_argument("--omega-step", type=float, default=0.1, help="grid step [rad/s]")
    sw.add_argument("--jobs", type=int, default=1, help="local dask workers (1: in this process)")
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run on this dask scheduler (tcp://host:8786; workers started there with `dask worker`)")
    add_method_arg(sw)
    add_smooth_args(sw)
    add_timestep_args(sw)
    add_model_args(sw)
    add_mujoco_start_arg(sw)
    add_cold_starts_arg(sw)
    sw.add_argument("--out", required=True, metavar="FILE.csv",
                    help="the sweep's CSV (written as it goes; a rerun reuses its finished points)")
    sw.set_defaults(fn=cmd_sweep)

    op = sub.add_parser("optimize", help="the gait (or only the frequency) maximising Delta d or mean speed")
    add_gait_args(op, omega=False)
    add_robot_args(op)
    op.add_argument("--objective", choices=("delta_d", "mean_speed"), default="delta_d",
                    help="maximise the net displacement per period Delta d / l, or the mean speed [m/s]")
    op.add_argument("--over", default="omega",
                    help="what to optimise: omega (default: the frequency of the given gait), or a comma-separated "
                         "subset of alpha1,alpha2,beta1,beta2,omega (global search + polish)")
    op.add_argument("--bounds", default=None, help="NAME=LO:HI,... on top of the default box |alpha_j| <= 0.5 pi, "
                                                  "0 <= beta_j <= 0.3 pi, 1 <= omega <= 10 (with --over)")
    op.add_argument("--budget", type=int, default=1500, help="objective evaluations of the global search")
    op.add_argument("--engine", choices=ENGINES, default="analytic", help="with --over: the engine optimised")
    add_method_arg(op)
    op.add_argument("--jobs", type=int, default=None, help="local dask workers (default: one per core)")
    op.add_argument("--scheduler", default=None, metavar="ADDRESS", help="a dask scheduler to evaluate on")
    op.add_argument("--omega-min", type=float, default=2.0, help="lower end of the frequency search [rad/s]")
    op.add_argument("--omega-max", type=float, default=10.0, help="upper end of the frequency search [rad/s]")
    op.add_argument("--json", action="store_true", help="print one JSON object")
    op.set_defaults(fn=cmd_optimize)

    mp = sub.add_parser("map", help="a two-parameter map (x, y) to DIR/map.csv + heat maps, on dask (resumes)")
    mp.add_argument("--x", required=True, help="NAME=START:STOP:STEP, NAME one of omega, beta, alpha1, alpha2, "
                                              "beta1, beta2, mu, eta, lag (stop included)")
    mp.add_argument("--y", required=True, help="the second axis, same form")
    mp.add_argument("--engine", choices=ENGINES, default="analytic", help=ENGINE_HELP)
    add_gait_args(mp, omega=False)
    mp.add_argument("--omega", type=float, default=None,
                    help="the gait frequency [rad/s] where omega is not an axis (default: the --gait-file's omega)")
    add_robot_args(mp)
    add_method_arg(mp)
    mp.add_argument("--jobs", type=int, default=None, help="local dask workers (default: one per core)")
    mp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run on this dask scheduler (tcp://host:8786; workers started there with `dask worker`)")
    add_cold_starts_arg(mp)
    mp.add_argument("--out", required=True, help="output directory")
    mp.set_defaults(fn=cmd_map)

    ob = sub.add_parser("orbits", help="every periodic orbit a multi-start search finds, with basins and mirrors")
    ob.add_argument("--engine", choices=ENGINES, default="analytic",
                    help="analytic (the hybrid model): multi-start over the Poincare section; mujoco, smooth, "
                         "timestep: the engine's one run from the paper's initial condition")
    add_gait_args(ob)
    add_robot_args(ob)
    ob.add_argument("--starts", type=int, default=None,
                    help=f"section states to start from (the first: the paper's; default {ORBIT_STARTS}, at most "
                         f"{MAX_STARTS}); --engine analytic only")
    ob.add_argument("--seed", type=int, default=None,
                    help=f"seed of the random starts (default {ORBIT_SEED}); --engine analytic only")
    ob.add_argument("--json", action="store_true", help='print {"orbits": [...], ...}')
    ob.set_defaults(fn=cmd_orbits)

    studies.add_commands(sub)
    from snake_mj.cli import torque  # `snake torque`: joint-torque input (Appendix C)

    torque.add_parser(sub)
    from snake_mj.cli import geometry  # `snake geometry`: local connection, curvature, Stokes (Hatton & Choset)
    geometry.add_parser(sub)
    apply_ranges(p)
    return p




def main(argv: list[str] | None = None) -> int:
    from snake_mj.studies.executor import stop_on_signals

    try:
        with stop_on_signals():
            code = _run(argv)
        if argv is None and not _observed():
            _exit_now(code)  # run as the `snake` program, and no profiler or coverage tool waits for the end
        return code
    except BaseException as exc:
        stop = _interruption(exc)
        if stop is None:
            raise
        name = signal.Signals(stop.signum).name
        print(f"snake: stopped by {name}" + (f"; {stop.kept}" if stop.kept else ""), file=sys.stderr)
        if argv is None:  # run as the `snake` program (in-process callers pass argv): every result is saved by now
            # A worker thread cannot be killed and the interpreter would wait at exit for the point it is in (a
            # forced-thread transient sweep took 13 s to exit after SIGTERM): exit now, as a killed worker would.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(stop.exit_code)
        return stop.exit_code


def _observed() -> bool:
    """Whether a profiler or tracer watches this process (``python -m cProfile``, coverage): it writes its results at
    the interpreter's normal exit, which the fast exit would skip. From Python 3.12 cProfile and coverage may hook in
    through sys.monitoring instead of sys.setprofile / sys.settrace."""
    if sys.getprofile() is not None or sys.gettrace() is not None:
        return True
    monitoring = getattr(sys, "monitoring", None)
    return monitoring is not None and any(monitoring.get_tool(i) is not None for i in range(6))


#: The exit status of an interpreter whose final flush of stdout or stderr failed (Py_FinalizeEx < 0).
FLUSH_FAILED = 120


def _exit_now(code: int) -> None:
    """End the `snake` program with ``code`` once its work is done, without the interpreter's teardown.

    Why: freeing every module of numpy, numba (LLVM), scipy and dask at exit took 0.3-0.4 s of a 3 s sweep
    (scripts/bench_sweep.py). What a normal exit does that matters is done here, in its order: threading's exit
    callbacks run and the other non-daemon threads are waited for (threading._shutdown, as the interpreter does:
    idle executors are woken first), the exit hooks run (the embedded cluster closes), and stdout and stderr are
    flushed; where that flush fails (a reader that went away), the status is 120, as the interpreter's. Every
    result file was written and closed before ``_run`` returned. Not under a profiler or tracer (``_observed``)."""
    import atexit
    import threading

    shutdown = getattr(threading, "_shutdown", None)
    if shutdown is not None:
        shutdown()
    else:  # pragma: no cover - an interpreter without it: wait for the threads ourselves
        for t in threading.enumerate():
            if t is not threading.current_thread() and not t.daemon:
                t.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        if stream is None:  # started with that descriptor closed: print() wrote nothing, nothing to flush
            continue
        try:
            stream.flush()
        except (OSError, ValueError):  # a reader that went away (`snake ... | head`), or a closed stream
            code = FLUSH_FAILED
    os._exit(code)


def _interruption(exc: BaseException | None):
    """The Interrupted behind ``exc``, if any: a signal inside a C extension's import or callback comes back
    wrapped (e.g. as an ImportError caused by it)."""
    from analytic.validation import in_chain
    from snake_mj.studies.executor import Interrupted

    return in_chain(exc, Interrupted)


def _run(argv: list[str] | None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # a refused argument (one line, OneLineParser) or --help: its exit code, returned
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    jobs = getattr(args, "jobs", 1)
    if jobs is not None and jobs < 1:
        print(f"snake: error: --jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.cmd == "render" or (args.cmd == "report" and not args.no_videos):  # the commands that draw frames
        from snake_mj.render.gl import user_gl_error

        if user_gl_error():
            print(f"snake: error: {user_gl_error()}", file=sys.stderr)
            return EXIT_BAD_INPUT
    try:
        if getattr(args, "scheduler", None) is not None:  # a bad or unreachable address refused before any work
            from snake_mj.studies.executor import probe

            probe(args.scheduler)
        if getattr(args, "omega_from_gait", False):  # --omega, else the gait file's (add_gait_args)
            args.omega = omega_from_args(args)
        return int(args.fn(args) or 0)
    except Exception as exc:
        if _interruption(exc) is not None:  # a signal that came back wrapped: stop, do not report a failure
            raise
        return _failure(exc)


def _failure(exc: Exception) -> int:
    """One stderr line and the exit code for a command that failed with ``exc`` (re-raised if unexpected). The line is
    one whatever the exception says: a state's numpy repr in a reason spans lines (issue 19)."""
    import numpy as np

    from analytic.dynamics import DynamicsSingularError
    from analytic.hybrid import HybridSimulationError
    from analytic.kinematics import KinematicSingularityError
    from snake_mj.studies.executor import ClusterError
    from snake_mj.studies.store import ResultsWriteError

    if isinstance(exc, np.linalg.LinAlgError):  # a ValueError subclass, but a numerical failure, not bad input
        print(f"snake: simulation failed: LinAlgError: {_one_line(exc)}", file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    if isinstance(exc, ValueError):
        print(f"snake: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if isinstance(exc, KinematicSingularityError):
        print(f"snake: error: the gait starts at a kinematic singularity, where the paper's initial "
              f"condition (no-slip body velocity, Eq. 6) does not exist: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if isinstance(exc, OSError):  # a file that cannot be read or written: say which, no traceback
        where = f" {exc.filename}" if exc.filename else ""
        print(f"snake: error:{where}: {_one_line(exc.strerror or exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if isinstance(exc, FigureError):  # the results are written; their figures could not be drawn
        print(f"snake: {_one_line(exc)}", file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    if isinstance(exc, ClusterError):
        print(f"snake: the dask cluster failed: {_one_line(exc)}", file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    if isinstance(exc, ResultsWriteError):  # the disk failed mid-run: the message names the file and what it kept
        print(f"snake: run failed: {_one_line(exc)}", file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    if isinstance(exc, (HybridSimulationError, DynamicsSingularError, ArithmeticError, RuntimeError)):
        print(f"snake: simulation failed: {type(exc).__name__}: {_one_line(exc)}", file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    raise exc


def _one_line(text) -> str:
    """``text`` with every run of white space (line breaks included) made one space."""
    return " ".join(str(text).split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

