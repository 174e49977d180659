"""`snake compare`, `report`, `reproduce`, `render`, `optimize`: the layers on top of the engines."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def cmd_compare(a: argparse.Namespace) -> int:
    from analytic.store import check_output_dir
    from analytic.sweep import frange
    from snake_mj.cli import robot_from_args
    from snake_mj.compare import PLANS, compare

    check_output_dir(a.out)
    values = None
    if PLANS[a.gait].param == "beta" and (a.omega_min is not None or a.omega_max is not None):
        raise ValueError(f"--omega-min/--omega-max do not apply to {a.gait}: it sweeps the amplitude beta "
                         f"at omega = {PLANS[a.gait].omega} (use --full for the dense beta grid)")
    if a.omega_min is not None or a.omega_max is not None:
        if a.omega_min is None or a.omega_max is None:
            raise ValueError("give both --omega-min and --omega-max (or neither, for the gait's default grid)")
        values = frange(a.omega_min, a.omega_max, a.omega_step)
    res = compare(a.gait, Path(a.out), robot=robot_from_args(a), values=values, full=a.full, jobs=a.jobs)
    print(json.dumps(res["summary"], indent=1))
    print(f"wrote {Path(a.out) / 'agreement.json'}", file=sys.stderr)
    return 0 if res["summary"]["failed"] == 0 else 3


def cmd_report(a: argparse.Namespace) -> int:
    from analytic.store import check_output_dir
    from snake_mj.cli import robot_from_args
    from snake_mj.report import build_report

    check_output_dir(a.out)
    s = build_report(Path(a.out), full=a.full, jobs=a.jobs, videos=not a.no_videos, robot=robot_from_args(a))
    print(f"wrote {Path(a.out) / 'index.html'} and report.md in {s['wall_s']:.0f} s", file=sys.stderr)
    failed = {g: v["failed"] for g, v in s.items() if isinstance(v, dict) and v.get("failed")}
    if failed or s.get("paper_failed_points"):
        print(f"snake: failed or non-converged points: {failed}, paper sweeps: {s.get('paper_failed_points')} "
              "(listed in the report)", file=sys.stderr)
        return 3
    return 0


def cmd_reproduce(a: argparse.Namespace) -> int:
    from analytic.store import check_output_dir
    from analytic.sweep import frange
    from snake_mj.reproduce import reproduce

    check_output_dir(a.out)
    frange(2.0, 10.0, a.step, "--step")  # the grid limit, before anything is written
    t = reproduce(Path(a.out), jobs=a.jobs, step=a.step)
    print((Path(a.out) / "paper_table.md").read_text())
    print(f"{t['failed_points']} failed sweep points; {t['wall_s']:.1f} s", file=sys.stderr)
    return 3 if t["failed_points"] else 0


def add_commands(sub, add_robot_args, add_gait_args) -> None:
    c = sub.add_parser("compare", help="both engines on one gait's sweep -> DIR/agreement.json")
    c.add_argument("--gait", required=True, choices=["shifted-circle", "ellipse", "circle",
                                                     "amplitude-shifted-circle", "amplitude-ellipse"])
    c.add_argument("--omega-min", type=float, default=None)
    c.add_argument("--omega-max", type=float, default=None)
    c.add_argument("--omega-step", type=float, default=0.1)
    c.add_argument("--full", action="store_true", help="the dense grid")
    c.add_argument("--jobs", type=int, default=2)
    c.add_argument("--out", required=True)
    add_robot_args(c)
    c.set_defaults(fn=cmd_compare)

    r = sub.add_parser("report", help="the main job: paper reproduction + model-vs-physics report")
    r.add_argument("--out", default="report")
    r.add_argument("--full", action="store_true", help="dense grids (slower)")
    r.add_argument("--jobs", type=int, default=2)
    r.add_argument("--no-videos", action="store_true")
    add_robot_args(r)
    r.set_defaults(fn=cmd_report)

    p = sub.add_parser("reproduce", help="the paper's analytic figures and table of numbers")
    p.add_argument("--out", default="results/paper")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--step", type=float, default=0.1)
    p.set_defaults(fn=cmd_reproduce)

    try:
        from snake_mj.render import add_render_command
    except ImportError:
        pass
    else:
        add_render_command(sub, add_robot_args, add_gait_args)
