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
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from analytic.robot import ChainParams, RobotParams, robot_identity
from snake_mj.report.arbiter_section import arbiter_section, run_arbiter_stage
from snake_mj.report.circle_section import circle_section, run_circle_stage
from snake_mj.report.document import Document
from snake_mj.report.geometry_section import engine_sweeps, geometry_section
from snake_mj.report.headline_section import headline_rows, headline_section
from snake_mj.report.ladder_section import ladder_section, run_ladder_stage
from snake_mj.report.plotting import WHEEL_COLORS, save, subplots
from snake_mj.report.smooth_section import smooth_paragraph
from snake_mj.report.studies_section import run_studies, studies_section
from snake_mj.report.torque_section import torque_section, torque_study
from snake_mj.studies.compare import CHAIN_PLANS, GRIDS, compare, compare_chain, row_to_result
from snake_mj.studies.frequencies import FREQUENCY_KEYS, FREQUENCY_LABELS, frequency_xtol
from snake_mj.studies.store import artefact_ok, keyed_result, set_aside_stale_results
from snake_mj.studies.sweep import atomic_write_text, run_sweep

SWEEP_GAITS = ("shifted-circle", "ellipse", "amplitude-shifted-circle", "amplitude-ellipse")
VIDEOS = (("shifted-circle", 2.0, 1), ("shifted-circle", 3.6, 2), ("shifted-circle", 10.0, 3), ("ellipse", 4.8, 2),
          ("circle", 6.0, 2))  # the circle just above its slip onset: its slowest orbit, MuJoCo's largest gap
#: The tiny grid's one video: short and small (a test that videos are made and embedded, not a result).
TINY_VIDEOS = (("shifted-circle", 10.0, 1),)
#: Step of the paper reproduction's omega sweeps per grid (the tiny grid: 2, 6, 10 rad/s).
PAPER_STEP = {"tiny": 4.0, "default": 0.1, "full": 0.1}


#: The paper's figures the analytic engine redraws (snake_mj.paper.reproduce), with what each shows.
PAPER_FIGURES = (
    ("fig09_shifted_circle_sweep.png", "Fig. 9 redrawn (analytic engine), the shifted circle against omega [rad/s]: "
     "(a) slip time per wheel, (b) Delta d / l, (c) mean speed, (d) kappa = l Delta theta / Delta d, (e) d_p / l, "
     "(f) gamma; dotted verticals: the largest Delta d, the largest kappa and the reversal d_p = 0; red: failed or "
     "not converged points"),
    ("fig11_ellipse_sweep.png", "Fig. 11 redrawn (analytic engine), the ellipse against omega [rad/s]: (a) slip time "
     "per wheel, (b) Delta d / l, (c) mean speed"),
    ("fig12_amplitude.png", "Fig. 12 redrawn (analytic engine), against the amplitude beta [rad] on log axes: (a) "
     "the ellipse's slip time per wheel at omega = 0.3, (b) Delta d / l of the shifted circle and the ellipse"))


def _dense(paper_dir: Path, gait: str, key: str) -> list[dict]:
    """The paper reproduction's dense sweep of ``gait`` over ``key`` (the overlays' analytic curve), in parameter
    order. Read through the results store (sweep.read_rows): a row that is cut short, edited after it was written
    or holds a value no engine writes is not drawn; the next run of that sweep sets it aside and recomputes it."""
    from snake_mj.studies.sweep import read_rows

    path = paper_dir / "sweeps" / f"analytic_{gait}.csv"
    if not path.exists():
        return []
    rows = read_rows(path, key)
    return [row_to_result(rows[k], key) for k in sorted(rows)]


#: |Delta theta| [rad] or |kappa| below which a hybrid-model curve is zero to round-off (a gait symmetric about
#: phi = 0 turns by exactly nothing: the ellipse's is ~1e-14).
SYMMETRY_ZERO = 1e-8


def _zero_by_symmetry(rows: list[dict], col: str) -> bool:
    vals = [r.get(col) for r in rows if r.get(col) is not None and not r.get("error")]
    return bool(vals) and max(abs(float(v)) for v in vals) < SYMMETRY_ZERO


def overlay_figure(cmp: dict, dense: list[dict], path: Path) -> Path:
    """Analytic curve (dense sweep) with MuJoCo points overlaid, panel per metric (Figs. 9 / 11 / 12)."""
    param = cmp["param"]
    amplitude = param == "beta"
    cols = [("slip", "slip time [%]"), ("delta_d_over_l", "Delta d / l"), ("mean_speed", "mean speed [m/s]"),
            ("kappa", "kappa"), ("d_p_over_l", "d_p / l"), ("delta_theta", "Delta theta [rad]")]
    fig, axs = subplots(2, 3, figsize=(14, 7.5))
    axs = axs.ravel()
    pts = cmp["points"]
    for ax, (col, label) in zip(axs, cols):
        if col == "slip":
            for i in range(3):
                if dense:
                    ax.plot([r[param] for r in dense], [r["slip_percent"][i] for r in dense], "-",
                            color=WHEEL_COLORS[i], label=f"analytic wheel {i}")
                common = [p for p in pts if not p["analytic"]["error"] and p["analytic"].get("slip_percent_common")]
                if common:  # like with like: the hybrid model at MuJoCo's floor (docs/design.md, "Slip %")
                    ax.plot([p[param] for p in common], [p["analytic"]["slip_percent_common"][i] for p in common],
                            "x", ms=4, color=WHEEL_COLORS[i], label=f"analytic wheel {i}, |v| > 3e-3 l omega")
                ax.plot([p[param] for p in pts if not p["mujoco"]["error"]],
                        [p["mujoco"]["slip_percent"][i] for p in pts if not p["mujoco"]["error"]], "o",
                        mfc="none", color=WHEEL_COLORS[i], label=f"MuJoCo wheel {i}")
            ax.legend(fontsize=7)
        elif col in ("kappa", "delta_theta") and _zero_by_symmetry(dense or [p["analytic"] for p in pts], col):
            # a symmetric gait turns by nothing: plotting 1e-14 round-off would make MuJoCo's 1e-6 look like outliers
            mj = [abs(p["mujoco"][col]) for p in pts if not p["mujoco"]["error"] and p["mujoco"].get(col) is not None]
            ax.text(0.5, 0.5, f"{label} = 0 by the gait's symmetry\n(hybrid model: |{col}| < {SYMMETRY_ZERO:g};\n"
                    + (f"MuJoCo: at most {max(mj):.1e})" if mj else "MuJoCo: none)"),
                    ha="center", va="center", transform=ax.transAxes, fontsize=9)
            ax.set_yticks([])
        else:
            src = dense or [p["analytic"] for p in pts]
            ax.plot([r[param] for r in src], [r[col] for r in src], "-", color="k", label="analytic (hybrid model)")
            ax.plot([p[param] for p in pts if not p["mujoco"]["error"]],
                    [p["mujoco"][col] for p in pts if not p["mujoco"]["error"]], "o", mfc="none",
                    color="tab:orange", label="MuJoCo")
            ax.legend(fontsize=7)
        ax.set(xlabel=param + (" [rad]" if amplitude else " [rad/s]"), ylabel=label)
        if amplitude and col in ("delta_d_over_l", "slip"):
            ax.set_xscale("log")
            if col == "delta_d_over_l":
                ax.set_yscale("log")
    if cmp.get("frequencies"):
        for eng, ls in (("analytic", "--"), ("mujoco", ":")):
            rev = cmp["frequencies"][eng].get("reversal")
            if rev:
                axs[4].axvline(rev, ls=ls, color="gray", label=f"reversal ({eng}) {rev:.3f}")
        axs[4].axhline(0, color="k", lw=0.5)
        axs[4].legend(fontsize=7)
    fig.suptitle(f"{cmp['gait']}: hybrid model (lines; crosses: its slip % at MuJoCo's floor) vs MuJoCo (circles)")
    return save(fig, path)


def difference_figure(cmps: dict[str, dict], path: Path) -> Path:
    fig, axs = subplots(1, 2, figsize=(12, 4))
    for gait, cmp in cmps.items():
        param = cmp["param"]
        pts = [p for p in cmp["points"] if "error" not in p["difference"]]
        x = [p[param] for p in pts]
        axs[0 if param == "omega" else 1].plot(x, [100 * p["difference"]["delta_d_rel"] for p in pts], "o-",
                                               label=gait)
    for ax, xl in zip(axs, ("omega [rad/s]", "beta [rad] (omega = 0.3)")):
        ax.axhline(0, color="k", lw=0.5)
        for lim in (-1, 1):
            ax.axhline(lim, color="gray", ls=":", lw=0.8)
        ax.set(xlabel=xl, ylabel="MuJoCo - analytic, Delta d [%]")
        ax.legend(fontsize=8)
    axs[1].set_xscale("log")
    return save(fig, path)


def agreement_table(cmp: dict) -> tuple[list[str], list[list]]:
    param = cmp["param"]
    head = [param + (" [rad]" if param == "beta" else " [rad/s]" if param == "omega" else ""), "Delta d/l analytic",
            "Delta d/l MuJoCo", "rel. diff [%]", "Delta theta analytic [rad]", "Delta theta MuJoCo [rad]",
            "d_p/l analytic", "d_p/l MuJoCo", "slip % analytic (per wheel)",
            "slip % analytic, at the common floor", "slip % MuJoCo (per wheel)"]
    rows = []
    for p in cmp["points"]:
        a, m, d = p["analytic"], p["mujoco"], p["difference"]
        if "error" in d:
            rows.append([p[param], a.get("delta_d_over_l"), m.get("delta_d_over_l"), "failed: " + d["error"][:60],
                         None, None, None, None, None, None, None])
            continue
        rows.append([p[param], a["delta_d_over_l"], m["delta_d_over_l"], 100 * d["delta_d_rel"], a["delta_theta"],
                     m["delta_theta"], a["d_p_over_l"], m["d_p_over_l"],
                     " / ".join(f"{s:.1f}" for s in a["slip_percent"]),
                     " / ".join(f"{s:.1f}" for s in a.get("slip_percent_common") or []) or None,
                     " / ".join(f"{s:.1f}" for s in m["slip_percent"])])
    return head, rows


def frequency_table(cmp: dict) -> tuple[list[str], list[list]]:
    f = cmp["frequencies"]
    rows = []
    for k in FREQUENCY_KEYS:
        a, m = f["analytic"].get(k), f["mujoco"].get(k)
        rows.append([FREQUENCY_LABELS[k], a, m, (m - a) if a is not None and m is not None else None])
    xa, xm = (frequency_xtol(e) for e in cmp.get("engines", ("analytic", "mujoco")))
    return ["frequency [rad/s]", f"analytic (lattice {xa:g})", f"MuJoCo (lattice {xm:g})", "MuJoCo - analytic"], rows


def _regime(a: dict) -> str:
    s = a["slip_percent"]
    if max(s) == 0:
        return "no slip"
    if s[0] >= 99.999 and min(s[1:]) > 0:
        return "wheel 0 slips all period, side wheels stick-slip"
    if s[0] >= 99.999:
        return "wheel 0 slips all period"
    return "partial slip"


def _equivalent_shift(point: dict, dense: list[dict], param: str) -> float | None:
    """The parameter shift over which the dense analytic Delta d curve changes by the point's gap."""
    pts = [r for r in dense if r.get("delta_d_over_l") is not None and not r.get("error")]
    if len(pts) < 3:
        return None
    x = np.array([r[param] for r in pts])
    y = np.array([r["delta_d_over_l"] for r in pts])
    slope = float(np.interp(point[param], x, np.gradient(y, x)))
    if abs(slope) < 1e-9:
        return None
    return point["difference"]["delta_d_over_l"] / slope


def _shift_verdict(shift: float, cmp: dict) -> str:
    fd = [abs(v) for v in (cmp["summary"].get("frequency_difference") or {}).values() if v is not None]
    if fd and abs(shift) <= 2 * max(fd):
        return (", no more than the characteristic-frequency differences: MuJoCo's curve is the hybrid model's "
                "slightly displaced in frequency, not a different shape.")
    return "."


def disagreement_section(doc: Document, cmps: dict[str, dict],
                         dense_by_gait: dict[str, list[dict]] | None = None) -> list[str]:
    """Bullets written from the numbers: worst points per regime, slip and frequency gaps."""
    dense_by_gait = dense_by_gait or {}
    notes = []
    for gait, cmp in cmps.items():
        param = cmp["param"]
        good = [p for p in cmp["points"] if "error" not in p["difference"]]
        if not good:
            notes.append(f"**{gait}**: no point could be compared.")
            continue
        by: dict[str, list] = {}
        for p in good:
            by.setdefault(_regime(p["analytic"]), []).append(p)
        for reg, ps in by.items():
            worst = max(ps, key=lambda p: abs(p["difference"]["delta_d_rel"]))
            rel = [abs(p["difference"]["delta_d_rel"]) * 100 for p in ps]
            slip = max(abs(s) for p in ps for s in p["difference"]["slip_percent"])
            notes.append(
                f"**{gait}, {reg}** ({len(ps)} points): |Delta d| differs by median {statistics.median(rel):.2f}%, "
                f"at most {max(rel):.2f}% (at {param} = {worst[param]:g}: analytic "
                f"{worst['analytic']['delta_d_over_l']:.4f} l, MuJoCo {worst['mujoco']['delta_d_over_l']:.4f} l); "
                f"slip time (at the common floor) differs by at most {slip:.1f} points.")
        worst = max(good, key=lambda p: abs(p["difference"]["delta_d_rel"]))
        shift = _equivalent_shift(worst, dense_by_gait.get(gait, []), param)
        if shift is not None:
            notes.append(
                f"**{gait}**: the largest relative gap ({100 * worst['difference']['delta_d_rel']:+.2f}% at "
                f"{param} = {worst[param]:g}) is {worst['difference']['delta_d_over_l']:+.5f} l in absolute terms, "
                f"where Delta d is {worst['analytic']['delta_d_over_l']:.3f} l; the analytic curve changes that much "
                f"over a {param} shift of {shift:+.4f}" + _shift_verdict(shift, cmp))
        failed = [p for p in cmp["points"] if "error" in p["difference"]]
        if failed:
            notes.append(f"**{gait}**: {len(failed)} point(s) failed in one engine: "
                         + "; ".join(f"{p[param]:g}: {p['difference']['error'][:80]}" for p in failed))
        if cmp.get("frequencies"):
            fd = cmp["summary"]["frequency_difference"]
            parts = [f"{k} {v:+.3f}" for k, v in fd.items() if v is not None]
            notes.append(f"**{gait}** characteristic frequencies, MuJoCo minus analytic [rad/s]: " + ", ".join(parts))
    return notes


def creep_evidence(robot: RobotParams) -> list[str]:
    """Measured soft-contact creep of MuJoCo's sticking wheels: what the physics model cannot avoid."""
    from analytic.gaits import preset_gait
    from snake_mj.studies.engines import run_periodic

    out = []
    for gait, w in (("shifted-circle", 2.0), ("shifted-circle", 10.0), ("ellipse", 4.8)):
        res = run_periodic("mujoco", robot, preset_gait(gait, w))
        tr = res.trajectory
        stick = ~tr.friction_at_bound[:-1]  # sticking by Coulomb's law: friction inside the cone
        dt = np.diff(tr.t)[:, None]
        creep = np.abs(tr.slip_velocity[:-1]) * dt * stick
        creep_l = creep.sum(axis=0) / robot.l
        vmax = np.max(np.abs(tr.slip_velocity[:-1][stick])) if stick.any() else 0.0
        over = np.max(np.abs(tr.lam) / robot.friction_bounds)
        out.append(f"{gait} at omega = {w:g}: lateral creep of the wheels while sticking adds up to "
                   + ", ".join(f"{c:.1e} l" for c in creep_l) + f" per period (max {vmax:.1e} m/s = "
                   f"{vmax / (robot.l * w):.1e} l omega); the largest |lambda_i| / mu_i N_i is {over:.4f}.")
    return out


def make_videos(out: Path, robot: RobotParams, grid: str = "default") -> tuple[list[tuple[Path, str]], list[str]]:
    """Side-by-side videos (MuJoCo left, analytic playback right); failures are reported, not hidden."""
    made, problems = [], []
    try:
        from snake_mj.render.video import render_video
    except Exception as exc:  # rendering needs GL: say why it is missing
        return [], [f"videos skipped: {type(exc).__name__}: {exc}"]
    from analytic.gaits import preset_gait

    tiny = grid == "tiny"
    for gait, w, periods in TINY_VIDEOS if tiny else VIDEOS:
        path = out / "videos" / f"{gait}_w{w:g}{'_tiny' if tiny else ''}.mp4"
        try:
            if not artefact_ok(path):  # a missing, empty or cut MP4 is rendered again, never inlined
                path.parent.mkdir(parents=True, exist_ok=True)
                render_video(robot, preset_gait(gait, w), periods, path, mode="side-by-side",
                             width=160 if tiny else 480, height=120 if tiny else 360)
            made.append((path, f"{gait}, omega = {w:g} rad/s, {periods} period(s): MuJoCo (left) and the hybrid "
                               "model played back kinematically (right); arrows mark slipping wheels"))
        except Exception as exc:
            problems.append(f"video {path.name} failed: {type(exc).__name__}: {exc}")
    return made, problems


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
        print("[0/6] compiling the compiled kernels (hybrid model, time stepper): once, about a minute on 2 cores; "
              "cached for every later run", file=sys.stderr)
    print("[1/6] paper reproduction (analytic engine)", file=sys.stderr)
    paper = reproduce(out / "paper", jobs=jobs, robot=robot, step=PAPER_STEP[grid])
    t = lap("paper", t0)
    cmps: dict[str, dict] = {}
    print("[2/6] both engines on the same gaits", file=sys.stderr)
    for gait in SWEEP_GAITS:
        cmps[gait] = compare(gait, out / gait, robot=robot, grid=grid, jobs=jobs)
    t = lap("compare", t)
    print("[3/6] longer chains: both engines on a wave gait, N = " + ", ".join(map(str, CHAIN_PLANS)),
          file=sys.stderr)
    chains = {n: compare_chain(plan, out / "chains" / plan.name, grid=grid, jobs=jobs)
              for n, plan in CHAIN_PLANS.items()}
    chain_notes = chain_evidence(out / "chains", chains, grid, jobs)
    t = lap("chains", t)
    print("[4/6] parameter map and optimal gait (analytic)", file=sys.stderr)
    studies = run_studies(out, robot, grid, jobs)
    t = lap("map_optimum", t)
    print("[5/6] real physics: the assumption ladder (MuJoCo prototype), torque input; the circle gait; three "
          "methods (the time stepper decides)",
          file=sys.stderr)
    physics = {"ladder": run_ladder_stage(out, robot, grid, jobs), "torque": torque_study(out / "torque", robot),
               "smooth": smooth_study(out, robot, grid, jobs), "circle": run_circle_stage(out, robot, grid, jobs),
               "arbiter": run_arbiter_stage(out, robot, grid, jobs)}
    t = lap("real_physics", t)
    print("[6/6] figures and videos", file=sys.stderr)
    figs = {}
    for gait, cmp in cmps.items():
        dense = _dense(out / "paper", gait, cmp["param"])
        figs[gait] = overlay_figure(cmp, dense, out / "figures" / f"compare_{gait}.png")
    figs["difference"] = difference_figure(cmps, out / "figures" / "delta_d_difference.png")
    figs["chains"] = chain_figure(chains, out / "figures" / "chains_delta_d.png")
    vids, vid_problems = make_videos(out, robot, grid) if videos else ([], ["videos not requested (--no-videos)"])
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


def chain_figure(chains: dict[int, dict], path: Path) -> Path:
    """Delta d / l vs omega, both engines, one column per chain; below it MuJoCo - analytic in percent."""
    fig, axs = subplots(2, len(chains), figsize=(4.6 * len(chains), 6.5), squeeze=False)
    for k, (n, c) in enumerate(chains.items()):
        top, bot = axs[0, k], axs[1, k]
        ok = [p for p in c["points"] if "error" not in p["difference"]]
        a_pts = [p for p in c["points"] if not p["analytic"]["error"]]  # converged: error is "" then
        m_pts = [p for p in c["points"] if not p["mujoco"]["error"]]
        top.plot([p["omega"] for p in a_pts], [p["analytic"]["delta_d_over_l"] for p in a_pts], "-", marker=".",
                 color="k", label="analytic (hybrid model)")
        top.plot([p["omega"] for p in m_pts], [p["mujoco"]["delta_d_over_l"] for p in m_pts], "o", mfc="none",
                 color="tab:orange", label="MuJoCo")
        failed = len(c["points"]) - len(ok)
        g = c["gait"]
        title = f"N = {n}: beta = {g['beta']:g}, lag = {g['lag']:.4g}" + (f" ({failed} failed)" if failed else "")
        top.set(xlabel="omega [rad/s]", ylabel="Delta d / l", title=title)
        top.legend(fontsize=7)
        bot.plot([p["omega"] for p in ok], [100 * p["difference"]["delta_d_rel"] for p in ok], "o-", color="tab:blue")
        bot.axhline(0, color="k", lw=0.5)
        bot.set(xlabel="omega [rad/s]", ylabel="MuJoCo - analytic, Delta d [%]")
    fig.suptitle("Longer chains on the wave gait phi_j = beta sin(omega t - (j - 1) lag)")
    return save(fig, path)


def _stick_fractions(robot, gait, more_than: int = 3) -> dict[str, float]:
    """Percent of the measured period during which more than ``more_than`` wheels stick, per engine."""
    from snake_mj.studies.engines import run_periodic

    out = {}
    for eng, method in (("analytic", "transient"), ("mujoco", "fixed-point")):
        tr = run_periodic(eng, robot, gait, method=method).trajectory
        dt = np.diff(tr.t)
        sticking = (~tr.slipping[:-1]).sum(axis=1)
        out[eng] = 100.0 * float(np.sum(dt[sticking > more_than]) / np.sum(dt))
    return out


def chain_evidence(out: Path, chains: dict[int, dict], grid: str, jobs: int) -> dict:
    """Measured facts the section's prose rests on: the uniform two-link chain's (non-)motion on the N = 2
    plan's gait, and for N >= 4 how much of the period more than three wheels stick at once."""
    from snake_mj.studies.engines import PeriodicPoint

    notes: dict = {}
    if 2 in CHAIN_PLANS:
        plan = CHAIN_PLANS[2]
        uniform = ChainParams.uniform(2)
        fn = PeriodicPoint("analytic", uniform, plan.gait(plan.grid(grid)[0]), method=plan.method)
        rows = [row_to_result(r, "omega") for r in
                run_sweep(fn, plan.grid(grid), out / "N2_uniform" / "analytic.csv", jobs=jobs,
                          label="analytic wave N2 (uniform)")]
        good = [r for r in rows if not r["error"]]
        notes["uniform2"] = {"omegas": [r["omega"] for r in rows], "failed": [r for r in rows if r["error"]],
                             "delta_d_abs_max": max((abs(r["delta_d_over_l"]) for r in good), default=None),
                             "delta_theta_abs_max": max((abs(r["delta_theta"]) for r in good), default=None)}
    notes["stick"] = {}
    for n in chains:
        plan = CHAIN_PLANS[n]
        if n < 4:
            continue
        per = []
        for w in plan.grid("tiny" if grid == "tiny" else "default")[::2]:  # ends and middle: time budget
            try:
                per.append({"omega": w, **_stick_fractions(plan.robot, plan.gait(w))})
            except Exception as exc:  # evidence only: say why it is missing
                per.append({"omega": w, "error": f"{type(exc).__name__}: {exc}"})
        notes["stick"][n] = per
    return notes


def _range(vals: list[float], fmt: str = ".4f") -> str:
    lo, hi = min(vals), max(vals)
    return f"{lo:{fmt}}" if lo == hi else f"{lo:{fmt}} .. {hi:{fmt}}"


def chain_table(chains: dict[int, dict]) -> tuple[list[str], list[list]]:
    head = ["N", "beta [rad]", "lag [rad]", "omega [rad/s]", "points", "failed", "Delta d/l (analytic)",
            "max |Delta d| diff [%]", "median |Delta d| diff [%]", "max |Delta theta| diff [rad]",
            "max slip % diff at the common floor [points]"]
    rows = []
    for n, c in chains.items():
        s, g = c["summary"], c["gait"]
        om = [p["omega"] for p in c["points"]]
        dd = [p["analytic"]["delta_d_over_l"] for p in c["points"] if not p["analytic"].get("error")]
        rows.append([n, g["beta"], g["lag"], _range(om, "g"), s["points"], s["failed"],
                     _range(dd) if dd else None, 100 * s["delta_d_rel_max"] if "delta_d_rel_max" in s else None,
                     100 * s["delta_d_rel_median"] if "delta_d_rel_median" in s else None,
                     s.get("delta_theta_abs_max"), s.get("slip_percent_abs_max")])
    return head, rows


def chain_section(doc: Document, chains: dict[int, dict], notes: dict, fig: Path,
                  three_link_slip: float | None = None) -> None:
    """The 'Longer chains' section: figure, agreement table, prose from the numbers, per-point tables."""
    doc.heading("Longer chains")
    doc.para("Chains of N links (link 0 the body link, analytic.robot) on the travelling wave phi_j = beta "
             "sin(omega t - (j - 1) lag), j = 1 .. N-1, through both engines over an omega sweep. The analytic "
             "engine uses the method named per chain below; a point that fails in either engine is listed with "
             "its reason. **Delta d is the primary measure here**, slip time a secondary one (why: below).")
    doc.image(fig, "Longer chains: Delta d / l of both engines (top) and MuJoCo minus analytic in percent (bottom)")
    doc.table(*chain_table(chains))
    bullets = []
    for n, c in chains.items():
        s, plan = c["summary"], CHAIN_PLANS[n]
        good = [p for p in c["points"] if "error" not in p["difference"]]
        what = (f"**N = {n}** ({plan.why}; analytic method {c['analytic_method']}, {s['points']} omegas "
                f"{_range([p['omega'] for p in c['points']], 'g')} rad/s)")
        if not good:
            bullets.append(what + ": no point could be compared.")
        else:
            worst = max(good, key=lambda p: abs(p["difference"]["delta_d_rel"]))
            slip_worst = max(good, key=lambda p: max(abs(x) for x in p["difference"]["slip_percent"]))
            sd = slip_worst["difference"]["slip_percent"]
            wheel = max(range(len(sd)), key=lambda i: abs(sd[i]))
            th = max(max(abs(p["analytic"]["delta_theta"]), abs(p["mujoco"]["delta_theta"])) for p in good)
            bullets.append(
                what + f": Delta d / l is {_range([p['analytic']['delta_d_over_l'] for p in good])} in the hybrid "
                f"model; MuJoCo differs by median {100 * s['delta_d_rel_median']:.3f}%, at most "
                f"{100 * s['delta_d_rel_max']:.3f}% (omega = {worst['omega']:g}: analytic "
                f"{worst['analytic']['delta_d_over_l']:.5f} l, MuJoCo {worst['mujoco']['delta_d_over_l']:.5f} l). "
                f"|Delta theta| is at most {th:.1e} rad in either engine (zero by the gait's symmetry phi(t + T/2) "
                f"= -phi(t) on a chain whose wheels lie on its axis). Slip time differs by at most "
                f"{abs(sd[wheel]):.1f} points (wheel {wheel} at omega = {slip_worst['omega']:g}).")
        failed = [p for p in c["points"] if "error" in p["difference"]]
        if failed:
            bullets.append(f"**N = {n}**: {len(failed)} point(s) failed: " + "; ".join(
                f"omega = {p['omega']:g}: {p['difference']['error'][:200]}" for p in failed))
    doc.bullets(bullets)
    u = notes.get("uniform2")
    if u:
        if u["delta_d_abs_max"] is None:
            doc.para("**N = 2, uniform chain**: the hybrid model failed at every omega: "
                     + "; ".join(f"{r['omega']:g}: {r['error'][:80]}" for r in u["failed"]))
        else:
            doc.para(f"**Why N = 2 uses an uneven chain.** A uniform two-link chain (equal links, wheels at their "
                     f"centres) on the same gait does not move in the hybrid model: |Delta d| <= "
                     f"{u['delta_d_abs_max']:.1e} l and |Delta theta| <= {u['delta_theta_abs_max']:.1e} rad at "
                     f"omega = {', '.join(f'{w:g}' for w in u['omegas'])} rad/s"
                     + (f" ({len(u['failed'])} point(s) failed)" if u["failed"] else "")
                     + ". One joint swinging back and forth gives a reciprocal shape change, and one body velocity "
                     "is free of both wheel constraints; in MuJoCo the chain drifts slowly along that undamped "
                     "direction and its periodic search does not settle (models/README.md), so there is no orbit "
                     "to compare. Unequal links and an offset axle break the symmetry.")
    st = notes.get("stick") or {}
    parts, worst_frac = [], 0.0
    for n, per in st.items():
        ok = [v for v in per if "error" not in v]
        bad = [v for v in per if "error" in v]
        if ok:
            fa, fm = max(ok, key=lambda v: v["analytic"]), max(ok, key=lambda v: v["mujoco"])
            worst_frac = max(worst_frac, fa["analytic"], fm["mujoco"])
            parts.append(f"N = {n}, omega = {_range([v['omega'] for v in ok], 'g')}: at most {fa['analytic']:.1f}% "
                         f"of the period in the hybrid model (omega = {fa['omega']:g}), {fm['mujoco']:.1f}% in "
                         f"MuJoCo (omega = {fm['omega']:g})")
        parts += [f"N = {n}, omega = {v['omega']:g}: not measured ({v['error'][:80]})" for v in bad]
    measured = "; ".join(parts) if parts else "(not measured in this run)"
    doc.para("**Why slip % is secondary for N >= 4.** (1) Three sticking wheels already fix the body velocity (the "
             "shape is prescribed). When more than three stick at once, the lateral forces are statically "
             "indeterminate and each engine picks its own split (the hybrid model a solution of its constraint "
             "equations, MuJoCo whatever its soft contacts settle to): the motion is the same, but which wheel "
             "reaches its Coulomb bound first, and so the slip time per wheel, is not (models/README.md has a "
             "uniform 4-chain with lag 2 pi / 3 where Delta d agrees and slip % does not). (2) Slip % is motion: "
             "MuJoCo sees a wheel move only above its contacts' creep (the common floor, 3e-3 l omega), and a "
             "chain's wheels often slide slower than that, so the tables hold MuJoCo's slip % against the hybrid "
             "model's at the same floor; slip slower than the floor is invisible to MuJoCo (the three-method section "
             "measures it). Delta d integrates the motion and has no floor. Measured here, more than three wheels "
             "stick together for " + measured + ". "
             + (("On this gait that is a small part of the period. " if parts and worst_frac < 5.0 else "")
                + (f"For the three-link robot, where (1) cannot occur, slip time differs by up to "
                   f"{three_link_slip:.1f} points (headline table), from (2) and soft contacts alone."
                   if three_link_slip is not None else "")))
    for n, c in chains.items():
        doc.heading(f"N = {n}: point by point", 3)
        doc.table(*agreement_table(c))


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
    doc.para("Two independent implementations of the robot of Yona & Or: **analytic**, the paper's hybrid "
             "stick-slip model (ideal no-slip constraints until the Coulomb bound, Eq. 18-20), and **MuJoCo**, a 3D "
             "physics model with soft frictional contacts and position servos following the same gait "
             f"(models/README.md). Robot: {_robot_text(robot)}"
             + (" (the paper's)" if robot == RobotParams() else "") + f". Grid: {_grid_text(grid)}.")
    headline_section(doc, headline_rows(cmps, chains, physics["circle"][0]), physics["arbiter"][0],
                     figs["difference"])
    doc.heading("The paper's numbers, reproduced (analytic engine)")
    prow = [[r["quantity"], r["paper"], r["ours"], r["ours_g10"], r["status"], r["note"]] for r in paper["rows"]]
    doc.table(["quantity", "paper", "ours (g = 9.81)", "ours (g = 10)", "status", "note"], prow)
    doc.para(f"Paper sweeps: {paper['failed_points']} failed points. Agreement rule: +-1 unit of the last "
             "printed digit. The g = 10 column is there because the paper's Delta theta values match g = 10, "
             "not 9.81 (see the notes).")
    for name, caption in PAPER_FIGURES:
        doc.image(out / "paper" / name, caption)
    doc.heading("Hybrid model vs MuJoCo, gait by gait")
    for g, c in cmps.items():
        doc.heading(g, 3)
        doc.image(figs[g], f"{g}: slip time per wheel, Delta d / l, mean speed, kappa, d_p / l and Delta theta "
                           f"against {c['param']} [{'rad' if c['param'] == 'beta' else 'rad/s'}]; lines: the hybrid "
                           "model, circles: MuJoCo; a circle off its line is a disagreement (table below)")
        if c.get("frequencies"):
            doc.table(*frequency_table(c))
        doc.table(*agreement_table(c))
    slips = [c["summary"]["slip_percent_abs_max"] for c in cmps.values() if "slip_percent_abs_max" in c["summary"]]
    chain_section(doc, chains, chain_notes, figs["chains"], max(slips) if slips else None)
    studies_section(doc, studies)
    ladder, ladder_figs = physics["ladder"]
    ladder_section(doc, ladder, ladder_figs)
    torque_section(doc, physics["torque"])
    doc.heading("Smooth friction: the hybrid model as the limit", 3)
    doc.para(smooth_paragraph(physics["smooth"]))
    doc.image(physics["smooth"]["figure"], "The smooth-friction engine against the hybrid model as v_s falls: "
                                           "|Delta d error| (left) and slip % error (right), the 1 % line dashed")
    circle_section(doc, *physics["circle"])
    arbiter_section(doc, *physics["arbiter"])
    geometry_section(out, robot, doc=doc, hybrid=grid != "tiny", design=grid != "tiny",  # tiny: no orbits, no design
                     cmps=engine_sweeps(cmps, physics["circle"][0]))
    doc.heading("Videos")
    for p, cap in vids:
        doc.video(p, cap)
    for msg in vid_problems:
        doc.para(msg)
    doc.heading("Where the engines disagree and why")
    dense = {g: _dense(out / "paper", g, c["param"]) for g, c in cmps.items()}
    doc.bullets(disagreement_section(doc, cmps, dense))
    doc.para("Evidence from the MuJoCo runs (soft contacts never hold a wheel exactly still):")
    doc.bullets(creep)
    doc.para(WHY_TEXT.format(spin=_spin_inertia_ratio(robot)))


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


def _spin_inertia_ratio(robot: RobotParams) -> str:
    """A MuJoCo wheel's spin inertia as effective mass along its link, I_spin / r^2, over the link's mass."""
    try:
        from snake_mj.mujoco_engine.model import SnakeIndex, build_model

        model = build_model(robot)
        ix = SnakeIndex.of(model)
        ratio = max(float(model.body_inertia[b].max()) / r**2 / m
                    for b, r, m in zip(ix.wheel_body, ix.wheel_radius, robot.masses))
        return f"{ratio:.1e}"
    except Exception as exc:  # the text says what is missing rather than printing a stale number
        return f"(not measured: {type(exc).__name__})"


WHY_TEXT = (
    "What differs between the two models, by construction: (1) MuJoCo's contacts are soft, so a 'sticking' "
    "wheel creeps laterally by the amounts above; the hybrid model holds v_i = 0 exactly. (2) The servos track "
    "the gait with a small error, so MuJoCo's shape is not exactly Eq. 9. (3) MuJoCo resolves friction once per "
    "time step, so a stick-slip switch is located to within one step dt = T / n; slip % is motion, and MuJoCo "
    "sees a wheel move only above its creep (the common floor |v_i| > 3e-3 l omega), so a slip's slow start and "
    "end are below it: the tables compare MuJoCo's slip % with the hybrid model's at the same floor (like with "
    "like), and MuJoCo's slip onsets and full slip are read from its friction force at the cone, Coulomb's own "
    "event (docs/design.md, \"Slip %: one meaning\"). (4) Wheels are "
    "light spheres on axles with vertical slides so that N_i = m_i g exactly, as the paper assumes; their "
    "spin inertia (at most {spin} of a link's mass as effective inertia along it, in this model) would lower every "
    "MuJoCo frequency by about half that ratio (models/README.md measures the shift with heavier wheels). Where a "
    "difference above exceeds these effects, it is listed as a finding, not tuned away."
)
