"""`snake compare`, `report`, `reproduce`, `render`, `optimize`: the layers on top of the engines."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from snake_mj.cli.args import add_gait_args, add_robot_args, gait_from_args, robot_from_args
from snake_mj.cli.progress import engine_text, ticking
from snake_mj.studies.executor import on_scheduler


def _chain_plan(a: argparse.Namespace):
    """The ChainPlan of `snake compare --gait wave`: the chain of --links (robot options as everywhere), the
    wave's --beta / --lag (defaults: CHAIN_PLANS' for that N, else N = 4's), the plan's omega grids."""
    from snake_mj.studies.compare import CHAIN_PLANS, ChainPlan

    robot = robot_from_args(a)
    ref = CHAIN_PLANS.get(robot.n_links, CHAIN_PLANS[4])
    beta = ref.beta if a.beta is None else a.beta
    lag = ref.lag if a.lag is None else a.lag
    return ChainPlan(f"N{robot.n_links}", robot, beta, lag, ref.default, ref.full, ref.tiny, ref.method)


def cmd_compare(a: argparse.Namespace) -> int:
    from snake_mj.studies.compare import PLANS, engine_pairs, parse_engines
    from snake_mj.studies.store import check_output_dir
    from snake_mj.studies.sweep import frange

    check_output_dir(a.out)
    if a.engines is not None and a.against is not None:
        raise ValueError("give --engines or --against, not both (--against X is --engines analytic,X)")
    engines = parse_engines(a.engines) if a.engines is not None else ("analytic", a.against or "mujoco")
    gait = _custom_gait(a)
    if gait is not None:
        pass  # any chain, swept over omega (the gait's own checks: gait_from_args)
    elif a.gait != "wave":
        if getattr(a, "links", 3) != 3:
            raise ValueError(f"--gait {a.gait} is a gait of the paper's three-link robot; with --links {a.links} "
                             "use --gait wave")
        if a.beta is not None or a.lag is not None:
            raise ValueError("--beta / --lag apply to --gait wave (the amplitude sweeps set beta themselves)")
        if PLANS[a.gait].param == "beta" and (a.omega_min is not None or a.omega_max is not None):
            raise ValueError(f"--omega-min/--omega-max do not apply to {a.gait}: it sweeps the amplitude beta "
                             f"at omega = {PLANS[a.gait].omega} (use --full for the dense beta grid)")
    values = None
    if a.omega_min is not None or a.omega_max is not None:
        if a.omega_min is None or a.omega_max is None:
            raise ValueError("give both --omega-min and --omega-max (or neither, for the gait's default grid)")
        values = frange(a.omega_min, a.omega_max, a.omega_step)
    pairs = engine_pairs(engines)
    summaries = {}
    failed = 0
    for pair in pairs:
        # two engines: OUT/agreement.json as always; three: one directory per pair, OUT/<a>-<b>/agreement.json
        where = Path(a.out) if len(pairs) == 1 else Path(a.out) / f"{pair[0]}-{pair[1]}"
        # The sweeps show their own bars; the characteristic frequencies after them (root finding on both engines,
        # up to a minute with MuJoCo) report nothing: a line that ticks over the whole pair.
        three = robot_from_args(a).n_links == 3 and a.gait != "wave"
        stages = "sweeps, then characteristic frequencies by root finding" if three else "sweeps"
        with ticking(f"compare {a.gait_file or a.gait}: {pair[0]} vs {pair[1]} ({stages})"):
            res = _compare_pair(a, pair, where, values, gait)
        summaries[f"{pair[0]}-{pair[1]}"] = res["summary"]
        failed += res["summary"]["failed"]
        print(f"wrote {where / 'agreement.json'}", file=sys.stderr)
    if len(pairs) == 1:
        print(json.dumps(summaries[f"{pairs[0][0]}-{pairs[0][1]}"], indent=1))
    else:
        from snake_mj.studies.store import atomic_write_text

        text = json.dumps({"engines": list(engines), "pairs": summaries}, indent=1, allow_nan=False)
        atomic_write_text(Path(a.out) / "agreement.json", text)
        print(text)
        print(f"wrote {Path(a.out) / 'agreement.json'}", file=sys.stderr)
    return 0 if failed == 0 else 3


#: The gait options that make `snake compare`'s gait one of the user's own (a file, or a preset with overrides).
OVERRIDES = ("alpha1", "alpha2", "beta1", "beta2")


def _custom_gait(a: argparse.Namespace):
    """The gait `snake compare` sweeps over omega where it is the user's own - a --gait-file, or a preset / the wave
    with --alpha1 .. --beta2 overrides (gait_from_args, as every command builds it) - else None (a plan's gait)."""
    from analytic.robot import MAX_LINKS

    overridden = [f"--{k}" for k in OVERRIDES + tuple(f"alpha{j}" for j in range(3, MAX_LINKS))
                  if getattr(a, k, None) is not None]
    if a.gait_file is None and not overridden:
        return None
    if a.gait_file is None and a.gait.startswith("amplitude-"):
        raise ValueError(f"{', '.join(overridden)}: --gait {a.gait} sweeps the amplitude beta of its own gait; "
                         "overrides apply to the omega sweeps (shifted-circle, ellipse, circle, wave) and gait files")
    return gait_from_args(a, 1.0)  # 1 rad/s: a placeholder, the sweep sets omega


def _compare_pair(a: argparse.Namespace, pair: tuple[str, str], out: Path, values, gait=None) -> dict:
    from snake_mj.studies.compare import compare, compare_chain

    if gait is not None:
        return compare(gait, out, robot=robot_from_args(a), values=values, full=a.full, jobs=a.jobs, engines=pair,
                       scheduler=a.scheduler)
    if a.gait == "wave":
        return compare_chain(_chain_plan(a), out, values=values, grid="full" if a.full else "default", jobs=a.jobs,
                             scheduler=a.scheduler, engines=pair)
    return compare(a.gait, out, robot=robot_from_args(a), values=values, full=a.full, jobs=a.jobs, engines=pair,
                   scheduler=a.scheduler)


def cmd_report(a: argparse.Namespace) -> int:
    from snake_mj.report.build import build_report
    from snake_mj.studies.store import check_output_dir

    check_output_dir(a.out)
    if a.full and a.grid not in (None, "full"):
        raise ValueError(f"--full and --grid {a.grid} contradict each other")
    robot = robot_from_args(a)
    if robot.n_links != 3:
        raise ValueError("snake report is about the paper's three-link robot (its 'Longer chains' section covers "
                         "N = 2, 4, 5): leave --links at 3")
    with on_scheduler(a.scheduler):  # every stage's points on that cluster (its dashboard printed once)
        s = build_report(Path(a.out), grid=a.grid or ("full" if a.full else "default"), jobs=a.jobs,
                         videos=not a.no_videos, robot=robot)
    print(f"wrote {Path(a.out) / 'index.html'} and report.md in {s['wall_s']:.0f} s", file=sys.stderr)
    failed = {g: v["failed"] for g, v in s.items() if isinstance(v, dict) and v.get("failed")}
    studies = {k: s[k] for k in ("paper_failed_points", "ladder_failed_points", "circle_failed_points") if s.get(k)}
    if failed or studies:
        print(f"snake: failed or non-converged points: {failed}, studies: {studies} (listed in the report)",
              file=sys.stderr)
        return 3
    return 0


def cmd_reproduce(a: argparse.Namespace) -> int:
    from snake_mj.paper.reproduce import reproduce
    from snake_mj.studies.store import check_output_dir
    from snake_mj.studies.sweep import frange

    check_output_dir(a.out)
    frange(2.0, 10.0, a.step, "--step")  # the grid limit, before anything is written
    with on_scheduler(a.scheduler):
        t = reproduce(Path(a.out), jobs=a.jobs, step=a.step)
    print((Path(a.out) / "paper_table.md").read_text())
    print(f"{t['failed_points']} failed sweep points; {t['wall_s']:.1f} s", file=sys.stderr)
    return 3 if t["failed_points"] else 0


def add_commands(sub) -> None:
    """Register compare, report, reproduce, render and ladder on the `snake` subparsers."""
    from snake_mj.cli import ladder

    c = sub.add_parser("compare", help="two engines on one gait's sweep -> DIR/agreement.json (resumes)",
                       description="Two engines on one gait's sweep: a preset's plan (omega 2 .. 10 rad/s for the "
                                   "shifted circle; the amplitude-* presets sweep beta at omega 0.3 rad/s), the "
                                   "wave on a chain of --links N (omega 3 .. 6 rad/s), or your own gait "
                                   "(--gait-file, or --alpha1 .. --beta2 overrides) over omega (three links: "
                                   "2 .. 10 rad/s; chains: 3 .. 6 rad/s) unless --omega-min/--omega-max give the "
                                   "grid. The wave's --beta defaults to 0.8 rad (0.5 for N = 5) here.")
    add_gait_args(c, omega=False)
    c.add_argument("--omega-min", type=float, default=None, help="first omega of the grid [rad/s] (default: the "
                                                                    "plan's)")
    c.add_argument("--omega-max", type=float, default=None, help="last omega of the grid [rad/s], included")
    c.add_argument("--omega-step", type=float, default=0.1, help="grid step [rad/s] with --omega-min/--omega-max")
    c.add_argument("--full", action="store_true", help="the dense grid")
    c.add_argument("--against", choices=("mujoco", "smooth", "timestep"), default=None,
                   help="the engine held against the hybrid model: MuJoCo (default), the smooth-friction engine "
                        "(its default slip velocity) or the time stepper (--converge); same as --engines analytic,X")
    c.add_argument("--engines", default=None, metavar="A,B[,C]",
                   help="two or three of analytic, mujoco, smooth, timestep: every pair compared (three: "
                        "OUT/A-B/agreement.json per pair and OUT/agreement.json with their summaries)")
    c.add_argument("--jobs", type=int, default=2, help="points at once (local dask workers)")
    c.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run both sweeps on this dask scheduler (tcp://host:8786; workers started with `dask worker`)")
    c.add_argument("--out", required=True, metavar="DIR",
                   help="output directory: one CSV per engine (resumable) and agreement.json")
    add_robot_args(c)
    c.set_defaults(fn=cmd_compare)

    r = sub.add_parser("report", help="the main job: paper reproduction + model-vs-physics report")
    r.add_argument("--out", default="report", metavar="DIR", help="output directory (index.html, report.md)")
    r.add_argument("--full", action="store_true", help="dense grids (slower); same as --grid full")
    r.add_argument("--grid", choices=("tiny", "default", "full"), default=None,
                   help="tiny: two points a sweep and one short video, to test the whole build in well under a "
                        "minute (its numbers are not the report's)")
    r.add_argument("--jobs", type=int, default=2, help="points at once (local dask workers)")
    r.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run every stage's points on this dask scheduler (tcp://host:8786; workers started with "
                        "`dask worker`, each with this package installed); default: --jobs workers on this machine")
    r.add_argument("--no-videos", action="store_true", help="leave out the MuJoCo videos (faster)")
    add_robot_args(r)
    r.set_defaults(fn=cmd_report)

    p = sub.add_parser("reproduce", help="the paper's figures and table of numbers, from the hybrid model (analytic)")
    p.add_argument("--out", default="results/paper", metavar="DIR", help="output directory")
    p.add_argument("--jobs", type=int, default=2, help="points at once (local dask workers)")
    p.add_argument("--step", type=float, default=0.1, help="step of the 2 .. 10 rad/s frequency grids [rad/s]")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="run the sweeps on this dask scheduler")
    p.set_defaults(fn=cmd_reproduce)

    add_render_command(sub)
    ladder.add_parser(sub)


# -- the `snake render` command ---------------------------------------------------------------------

_ENGINE_MODES = {"mujoco": "mujoco", "analytic": "analytic", "both": "side-by-side"}


def add_render_command(subparsers) -> argparse.ArgumentParser:
    """Register ``snake render`` on the `snake` subparsers."""
    p = subparsers.add_parser("render", help="offscreen MP4 of a gait (MuJoCo, the hybrid model (analytic), or both "
                                             "side by side)")
    p.add_argument("--engine", choices=tuple(_ENGINE_MODES), default="mujoco",
                   help=f"both = side by side: left MuJoCo's physics, right the {engine_text('analytic')} played back")
    add_gait_args(p)
    add_robot_args(p)
    p.add_argument("--periods", type=float, default=3.0, help="gait periods to show (from t = 0)")
    p.add_argument("--out", required=True, help="output file, .mp4")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second of the video")
    p.add_argument("--speed", type=float, default=1.0,
                   help="playback speed in times real time (0.25: four times slower; default 1)")
    p.add_argument("--width", type=int, default=640, help="width of one pane [px], even")
    p.add_argument("--height", type=int, default=480, help="height [px], even")
    p.add_argument("--camera", choices=("fit", "follow"), default="fit",
                   help="fit: a fixed view of the whole run; follow: the camera tracks the body link")
    p.add_argument("--shadows", action="store_true", help="draw shadows (about 5x slower without a GPU)")
    p.set_defaults(fn=cmd_render)
    return p


def check_render_args(a: argparse.Namespace) -> None:
    """Refuse a bad number of ``snake render`` before any work, naming its flag (render_video's own checks name its
    parameters: "omega must be finite", "width must be ...")."""
    from analytic.validation import require_positive
    from snake_mj.render.video import MAX_SPEED

    for flag, v in (("--omega", a.omega), ("--periods", a.periods), ("--fps", a.fps), ("--speed", a.speed)):
        require_positive(flag, v)  # finite and > 0: nan, inf, 0 and negatives refused
    if a.speed > MAX_SPEED:
        raise ValueError(f"--speed must be at most {MAX_SPEED:g} (times real time), got {a.speed:g}")
    for flag, v in (("--width", a.width), ("--height", a.height)):
        if v < 16 or v % 2:
            raise ValueError(f"{flag} must be an even number of pixels >= 16, got {v}")


def cmd_render(a: argparse.Namespace) -> int:
    """Handler of ``snake render``: writes the MP4 and prints the result as one JSON object."""
    from snake_mj.render.gl import RenderBackendError
    from snake_mj.render.video import render_video

    check_render_args(a)
    try:
        info = render_video(robot_from_args(a), gait_from_args(a, a.omega), a.periods, a.out,
                            mode=_ENGINE_MODES[a.engine], fps=a.fps, width=a.width, height=a.height,
                            camera=a.camera, shadows=a.shadows, speed=a.speed)
    except RenderBackendError as exc:
        print(f"snake render: {exc}", file=sys.stderr)
        return 4
    print(json.dumps(info))
    return 0
