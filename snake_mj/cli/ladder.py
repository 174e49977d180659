"""`snake ladder`: the assumption ladder (snake_mj.studies.ladder) -> DIR/ladder.json + figures, resumable."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from snake_mj.cli.args import EXIT_NOT_CONVERGED, MODEL_KNOBS, add_model_args, prototype_from_args
from snake_mj.cli.figures import drawing

if TYPE_CHECKING:  # MuJoCo is imported only when a ladder runs
    from snake_mj.prototype_options import PrototypeOptions


def add_parser(sub) -> None:
    from snake_mj.studies.ladder import GRIDS, LADDER_GAITS

    p = sub.add_parser("ladder", help="the assumption ladder: ideal model -> prototype, one relaxation at a time "
                                      "(MuJoCo; DIR/ladder.json + figures; resumes)")
    p.add_argument("--gait", default="all", choices=[g.gait for g in LADDER_GAITS] + ["all"],
                   help="which ladder gait (default: all: the shifted-circle sweep and the ellipse)")
    # a string, checked before any work: type=Path made --out '' the working directory (Path('') is '.')
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--grid", choices=GRIDS, default=None,
                   help="omega grid: tiny (a test), default, full (dense, frequencies refined); --full = --grid full")
    p.add_argument("--full", action="store_true", help="the dense grid with refined frequencies")
    p.add_argument("--jobs", type=int, default=None, help="workers (default: one per core)")
    p.add_argument("--scheduler", default=None, help="a dask scheduler address (default: this machine)")
    p.add_argument("--no-traces", action="store_true", help="skip the N_i(t) trajectories at omega = 3.6 and 10")
    p.add_argument("--json", action="store_true", help="print the ladder's summary table as JSON")
    add_model_args(p)
    # --model's default here is the prototype (the rungs' values); None tells a --model ideal that was given
    p.set_defaults(fn=cmd_ladder, model=None)


def _check_rungs(prototype: PrototypeOptions) -> None:
    """Build every rung's MuJoCo model once (~50 ms in all), so that a knob no link can take (wheels heavier than
    their link, a track or wheel radius that leaves it no inertia) is refused before any work, naming the rung;
    it made every point of the rungs that take it a failed point (exit 3)."""
    from analytic.robot import RobotParams
    from snake_mj.mujoco_engine.prototype import build_prototype_model
    from snake_mj.studies.ladder import ladder_rungs

    robot = RobotParams()  # run_ladder's robot
    for rung in ladder_rungs(prototype, l=robot.length_scale):
        try:
            build_prototype_model(robot, rung.prototype)
        except ValueError as exc:
            raise ValueError(f"rung {rung.name} ({rung.relaxation}): {exc}") from None


def cmd_ladder(a: argparse.Namespace) -> int:
    from snake_mj.report.ladder_section import ladder_figure, normal_force_figure, prediction_table
    from snake_mj.studies.executor import available_cores
    from snake_mj.studies.ladder import run_ladder
    from snake_mj.studies.store import check_output_dir

    a.out = check_output_dir(a.out)
    grid = a.grid or ("full" if a.full else "default")
    if a.full and a.grid not in (None, "full"):
        raise ValueError(f"--full and --grid {a.grid} contradict each other")
    if a.model == "ideal":
        raise ValueError("--model ideal would be ignored: the ladder runs from the ideal model to a prototype, whose "
                         "values --model prototype (the default here) and the knobs set")
    # The rungs take their values from a prototype: the preset, with any knob given overriding it.
    a.model = "prototype"
    prototype = prototype_from_args(a)
    try:
        _check_rungs(prototype)
    except ValueError as exc:
        given = ", ".join(f"--{k.replace('_', '-')} {getattr(a, k):g}" for k in MODEL_KNOBS
                          if getattr(a, k, None) is not None)
        raise ValueError(f"{given or '--model prototype'}: {exc}") from None
    jobs = a.jobs if a.jobs is not None else available_cores()
    res = run_ladder(a.out, prototype=prototype, grid=grid, gaits=None if a.gait == "all" else [a.gait],
                     jobs=jobs, scheduler=a.scheduler, traces=not a.no_traces)
    figs = a.out / "figures"
    with drawing("the ladder's figures", str(a.out / "ladder.json")):
        for g in res["gaits"]:
            ladder_figure(res, g, figs / f"ladder_{g}.png")
        normal_force_figure(res, figs / "normal_forces.png")
    header, rows = prediction_table(res)
    if a.json:
        print(json.dumps({"table": [dict(zip(header, r)) for r in rows], "failed_points": res["failed_points"],
                          "ladder": str(a.out / "ladder.json")}))
    else:
        for r in rows:
            print(" | ".join(str(c) for c in r))
        print(f"wrote {a.out / 'ladder.json'} and {figs}/")
    return EXIT_NOT_CONVERGED if res["failed_points"] else 0
