"""`snake ladder`: the assumption ladder (snake_mj.studies.ladder) -> DIR/ladder.json + figures, resumable."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from snake_mj.cli.args import EXIT_NOT_CONVERGED, add_model_args, prototype_from_args


def add_parser(sub) -> None:
    from snake_mj.studies.ladder import GRIDS, LADDER_GAITS

    p = sub.add_parser("ladder", help="the assumption ladder: ideal model -> prototype, one relaxation at a time "
                                      "(MuJoCo; DIR/ladder.json + figures; resumes)")
    p.add_argument("--gait", default="all", choices=[g.gait for g in LADDER_GAITS] + ["all"],
                   help="which ladder gait (default: all: the shifted-circle sweep and the ellipse)")
    p.add_argument("--out", required=True, type=Path, help="output directory")
    p.add_argument("--grid", choices=GRIDS, default=None,
                   help="omega grid: tiny (a test), default, full (dense, frequencies refined); --full = --grid full")
    p.add_argument("--full", action="store_true", help="the dense grid with refined frequencies")
    p.add_argument("--jobs", type=int, default=None, help="workers (default: one per core)")
    p.add_argument("--scheduler", default=None, help="a dask scheduler address (default: this machine)")
    p.add_argument("--no-traces", action="store_true", help="skip the N_i(t) trajectories at omega = 3.6 and 10")
    p.add_argument("--json", action="store_true", help="print the ladder's summary table as JSON")
    add_model_args(p)
    p.set_defaults(fn=cmd_ladder)


def cmd_ladder(a: argparse.Namespace) -> int:
    from snake_mj.report.ladder_section import ladder_figure, normal_force_figure, prediction_table
    from snake_mj.studies.executor import available_cores
    from snake_mj.studies.ladder import run_ladder

    grid = a.grid or ("full" if a.full else "default")
    if a.full and a.grid not in (None, "full"):
        raise ValueError(f"--full and --grid {a.grid} contradict each other")
    # The rungs take their values from a prototype: the preset, with any knob given overriding it.
    a.model = "prototype"
    prototype = prototype_from_args(a)
    jobs = a.jobs if a.jobs is not None else available_cores()
    res = run_ladder(a.out, prototype=prototype, grid=grid, gaits=None if a.gait == "all" else [a.gait],
                     jobs=jobs, scheduler=a.scheduler, traces=not a.no_traces)
    figs = a.out / "figures"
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
