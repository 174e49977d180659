"""`snake report`: the paper's hybrid model and the MuJoCo physics model side by side.

Writes DIR/report.md and a self-contained DIR/index.html: the paper-vs-ours table, Figs. 9, 11 and
12 redrawn with the analytic curves and the MuJoCo points overlaid, the agreement tables and
characteristic frequencies of both engines, chains of N = 2, 4, 5 links on a wave gait ("Longer
chains"), videos, and a section on where the engines disagree. Every number in the text comes from
this run's data. All sweeps are resumable caches under DIR. Grids: "default", "full" (--full) and
"tiny" (two points a sweep and one short video: a test of the whole build, not a result).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from analytic.robot import RobotParams, robot_identity
from snake_mj.report.arbiter_section import arbiter_section, run_arbiter_stage
from snake_mj.report.chains_section import chain_evidence, chain_figure, chain_section
from snake_mj.report.circle_section import circle_section, run_circle_stage
from snake_mj.report.comparison_section import comparison_figures, creep_evidence, gait_by_gait_section, why_section
from snake_mj.report.document import Document, esc
from snake_mj.report.geometry_section import engine_sweeps, geometry_section
from snake_mj.report.headline_section import (
    UNITS_SENTENCE,
    headline_figure,
    headline_rows,
    headline_section,
    headline_sweeps,
    summary_section,
)
from snake_mj.report.ladder_section import ladder_section, run_ladder_stage
from snake_mj.report.smooth_section import smooth_paragraph
from snake_mj.report.studies_section import run_studies, studies_section
from snake_mj.report.torque_section import torque_section, torque_study
from snake_mj.report.videos import ReportVideos
from snake_mj.studies.compare import CHAIN_PLANS, GRIDS, compare, compare_chain
from snake_mj.studies.engines import compile_kernels
from snake_mj.studies.store import keyed_result, set_aside_stale_results
from snake_mj.studies.sweep import atomic_write_text

SWEEP_GAITS = ("shifted-circle", "ellipse", "amplitude-shifted-circle", "amplitude-ellipse")
#: Step of the paper reproduction's omega sweeps per grid (the tiny grid: 2, 6, 10 rad/s).
PAPER_STEP = {"tiny": 4.0, "default": 0.1, "full": 0.1}


#: The paper's figures the analytic engine redraws (snake_mj.paper.reproduce), with what each shows.
PAPER_FIGURES = (
    ("fig09_shifted_circle_sweep.png", "Fig. 9 redrawn (hybrid model), the shifted circle against omega [rad/s]: "
     "(a) slip time per wheel, (b) Delta d / l, (c) mean speed, (d) kappa = l Delta theta / Delta d, (e) d_p / l, "
     "(f) gamma; dotted verticals: the largest Delta d, the largest kappa and the reversal d_p = 0; red: failed or "
     "not converged points"),
    ("fig11_ellipse_sweep.png", "Fig. 11 redrawn (hybrid model), the ellipse against omega [rad/s]: (a) slip time "
     "per wheel, (b) Delta d / l, (c) mean speed"),
    ("fig12_amplitude.png", "Fig. 12 redrawn (hybrid model), against the amplitude beta [rad] on log axes: (a) "
     "the ellipse's slip time per wheel at omega = 0.3, (b) Delta d / l of the shifted circle and the ellipse"))


def build_report(out: Path, *, full: bool = False, jobs: int = 2, videos: bool = True,
                 robot: RobotParams | None = None, grid: str | None = None) -> dict:
    """Run everything the report needs (reusing finished work in ``out``) and write report.md + index.html.

    ``grid``: "default", "full" or "tiny" (None: "full" if ``full`` else "default"). The tiny grid runs
    every stage on two points a sweep with one short video, so a test can build the whole report quickly;
    its numbers are not the report's. The summary's ``phase_s`` gives each stage's wall time.
    """
    # The report owns its directory: results of other settings (an older model, say) are set aside and
    # recomputed rather than refused.
    with set_aside_stale_results():
        return _build_report(out, full=full, jobs=jobs, videos=videos, robot=robot, grid=grid)


#: Each stage's share of a cold default build (measured: 247 s on 2 cores, this machine, kernels compiled):
#: the report's stage lines estimate the time left from them and the time spent so far.
STAGE_SHARE = {"paper": 0.055, "compare": 0.2, "chains": 0.065, "map_optimum": 0.09, "real_physics": 0.435,
               "figures_videos": 0.115, "write": 0.04}


def stage_line(k: int, text: str, phase: dict[str, float]) -> str:
    """"[k/6] text", with the time spent and, once a stage has finished, about how long the rest will take (the
    stages done so far against their STAGE_SHARE; a rebuild that reuses its caches finishes sooner)."""
    spent = sum(phase.values())
    share = sum(STAGE_SHARE[name] for name in phase)
    if not phase or spent < 1.0 or share <= 0.0:
        return f"[{k}/6] {text}"
    left = spent * (1.0 - share) / share
    return f"[{k}/6] {text} ({spent / 60:.1f} min so far, about {max(left, 0.0) / 60:.1f} min left)"


def _build_report(out: Path, *, full: bool, jobs: int, videos: bool, robot: RobotParams | None,
                  grid: str | None) -> dict:
    from snake_mj.paper.reproduce import reproduce

    grid = grid or ("full" if full else "default")
    if grid not in GRIDS:
        raise ValueError(f"unknown grid {grid!r}; choose one of {', '.join(GRIDS)}")
    t0 = time.perf_counter()
    phase: dict[str, float] = {}

    def lap(name: str, t: float) -> float:
        now = time.perf_counter()
        phase[name] = round(now - t, 2)
        return now

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = robot or RobotParams()
    from analytic.jit import kernels_cached

    if not (kernels_cached("fast_kernel") and kernels_cached("timestep_kernel")):
        print("[0/6] compiling the compiled kernels (hybrid model, time stepper, smooth friction) side by side: once, "
              "about 75 s on 2 cores; cached for every later run", file=sys.stderr)
        compile_kernels()
    print("[1/6] paper reproduction (hybrid model)", file=sys.stderr)
    paper = reproduce(out / "paper", jobs=jobs, robot=robot, step=PAPER_STEP[grid])
    t = lap("paper", t0)
    cmps: dict[str, dict] = {}
    print(stage_line(2, "both engines on the same gaits", phase), file=sys.stderr)
    for gait in SWEEP_GAITS:
        cmps[gait] = compare(gait, out / gait, robot=robot, grid=grid, jobs=jobs)
    t = lap("compare", t)
    print(stage_line(3, "longer chains: both engines on a wave gait, N = " + ", ".join(map(str, CHAIN_PLANS)),
                     phase), file=sys.stderr)
    chains = {n: compare_chain(plan, out / "chains" / plan.name, grid=grid, jobs=jobs)
              for n, plan in CHAIN_PLANS.items()}
    chain_notes = chain_evidence(out / "chains", chains, grid, jobs)
    t = lap("chains", t)
    print(stage_line(4, "parameter map and optimal gait (hybrid model)", phase), file=sys.stderr)
    studies = run_studies(out, robot, grid, jobs)
    t = lap("map_optimum", t)
    print(stage_line(5, "real physics: the assumption ladder (MuJoCo prototype), torque input; the circle gait; "
                        "three methods (the time stepper decides)", phase), file=sys.stderr)
    physics = {"ladder": run_ladder_stage(out, robot, grid, jobs), "torque": torque_study(out / "torque", robot),
               "smooth": smooth_study(out, robot, grid, jobs), "circle": run_circle_stage(out, robot, grid, jobs),
               "arbiter": run_arbiter_stage(out, robot, grid, jobs)}
    t = lap("real_physics", t)
    print(stage_line(6, "figures and videos", phase), file=sys.stderr)
    with ReportVideos(out, robot, grid, jobs, wanted=videos) as rendering:  # on the workers while figures are drawn
        figs = comparison_figures(out, cmps)
        figs["chains"] = chain_figure(chains, out / "figures" / "chains_delta_d.png")
        figs["difference"] = headline_figure(headline_sweeps(cmps, chains, physics["circle"][0]),
                                             out / "figures" / "delta_d_difference.png")
        vids, vid_problems = rendering.result()
    t = lap("figures_videos", t)
    print("writing the report", file=sys.stderr)
    creep = creep_evidence(robot)
    doc = Document("Wheeled three-link snake: hybrid model vs MuJoCo physics")
    _write_doc(doc, out, paper, cmps, figs, vids, vid_problems, creep, grid, robot, chains, chain_notes, studies,
               physics)
    atomic_write_text(out / "report.md", doc.markdown(out))
    atomic_write_text(out / "index.html", doc.html())
    lap("write", t)
    summary = {g: c["summary"] for g, c in cmps.items()}
    summary.update({f"wave {c['chain']}": c["summary"] for c in chains.values()})
    summary["paper_failed_points"] = paper["failed_points"]
    summary["ladder_failed_points"] = physics["ladder"][0]["failed_points"]
    summary["circle_failed_points"] = len(physics["circle"][0]["failed"])
    summary["grid"] = grid
    summary["phase_s"] = phase
    summary["wall_s"] = time.perf_counter() - t0
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1, allow_nan=False))
    return summary


# -- longer chains ----------------------------------------------------------------------------------


def _grid_text(grid: str) -> str:
    return {"full": "full (--full)", "default": "default (coarse; --full for the dense grid)",
            "tiny": "**tiny (--grid tiny): two points a sweep, a test of the build; these are not the report's "
                    "numbers**"}[grid]


def _robot_text(robot: RobotParams) -> str:
    ms = sorted({robot.m0, robot.m1, robot.m2})
    mus = sorted({robot.mu0, robot.mu1, robot.mu2})
    return (f"h = {robot.h:g} m, l = {robot.l:g} m, " + " / ".join(f"{m:g}" for m in ms) + " kg links, mu = "
            + " / ".join(f"{m:g}" for m in mus) + f", g = {robot.g:g} m/s^2")


def _write_doc(doc, out, paper, cmps, figs, vids, vid_problems, creep, grid, robot, chains, chain_notes, studies,
               physics):
    doc.para("Two independent implementations of the robot of Yona & Or: the **hybrid model** (`--engine "
             "analytic`), the paper's stick-slip model (ideal no-slip constraints until the Coulomb bound, Eq. "
             "18-20), and **MuJoCo**, a 3D "
             "physics model with soft frictional contacts and position servos following the same gait "
             f"(models/README.md). Robot: {_robot_text(robot)}"
             + (" (the paper's)" if robot == RobotParams() else "") + f". Grid: {_grid_text(grid)}.")
    doc.para(UNITS_SENTENCE)
    rows = headline_rows(cmps, chains, physics["circle"][0])
    summary_section(doc, rows, physics["arbiter"][0], paper["rows"])
    doc.heading("Contents")
    doc.toc(2)
    headline_section(doc, rows, figs["difference"])
    doc.heading("The paper's numbers, reproduced (hybrid model)")
    prow = [[r["quantity"], r["paper"], r["ours"], r["ours_g10"], r["status"], r["note"]] for r in paper["rows"]]
    doc.table(["quantity", "paper", "ours (g = 9.81)", "ours (g = 10)", "status", "note"], prow)
    doc.para(f"Paper sweeps: {paper['failed_points']} failed points. Agreement rule: +-1 unit of the last "
             "printed digit. The g = 10 column is there because the paper's Delta theta values match g = 10, "
             "not 9.81 (see the notes).")
    for name, caption in PAPER_FIGURES:
        doc.image(out / "paper" / name, caption)
    gait_by_gait_section(doc, cmps, figs)
    slips = [c["summary"]["slip_percent_abs_max"] for c in cmps.values() if "slip_percent_abs_max" in c["summary"]]
    chain_section(doc, chains, chain_notes, figs["chains"], max(slips) if slips else None)
    studies_section(doc, studies)
    ladder, ladder_figs = physics["ladder"]
    ladder_section(doc, ladder, ladder_figs)
    torque_section(doc, physics["torque"])
    doc.heading("Smooth friction: the hybrid model as the limit", 3)
    doc.para(smooth_paragraph(physics["smooth"]))
    doc.image(physics["smooth"]["figure"], "The smooth-friction engine against the hybrid model as v_s falls: "
                                           "relative |Delta d error| [%] (left) and slip % error [points] "
                                           "(right), the 1 % line dashed")
    circle_section(doc, *physics["circle"])
    arbiter_section(doc, *physics["arbiter"])
    geometry_section(out, robot, doc=doc, hybrid=grid != "tiny", design=grid != "tiny",  # tiny: no orbits, no design
                     cmps=engine_sweeps(cmps, physics["circle"][0]))
    doc.heading("Videos")
    for p, cap in vids:
        doc.video(p, cap)
    for msg in vid_problems:
        doc.para(esc(msg))
    why_section(doc, out, cmps, creep, robot)


def smooth_study(out: Path, robot: RobotParams, grid: str, jobs: int = 1) -> dict:
    """The smooth engine's convergence to the hybrid model (snake_mj.studies.smooth_convergence), cached in
    OUT/smooth/convergence.json with the settings it was made with; the tiny grid runs one case at two v_s."""
    from snake_mj.report.smooth_section import convergence_figure
    from snake_mj.studies.smooth_convergence import CASES, smooth_convergence

    kw = {"full": grid == "full"}
    if grid == "tiny":
        kw.update(slip_velocities=(1e-3, 1e-4), cases=CASES[:1])
    from dataclasses import asdict

    from analytic.smooth import SLIP_EXPONENT, SmoothOptions

    # What the study depends on: the robot, grid, cases and the smooth engine's settings (its defaults, the
    # slip threshold's exponent).
    key = {"robot": robot_identity(robot), "grid": grid, "cases": [list(c) for c in kw.get("cases", CASES)],
           "smooth_options": asdict(SmoothOptions()), "slip_exponent": SLIP_EXPONENT}
    st = keyed_result(out / "smooth" / "convergence.json", key,
                      lambda: smooth_convergence(robot=robot, jobs=jobs, **kw).as_dict(), field="study")
    st["figure"] = convergence_figure(st, out / "figures" / "smooth_convergence.png")
    return st


