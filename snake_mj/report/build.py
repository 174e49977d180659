"""`snake report`: the paper's hybrid model and the MuJoCo physics model side by side.

Writes DIR/report.md and a self-contained DIR/index.html: the paper-vs-ours table, Figs. 9, 11 and
12 redrawn with the analytic curves and the MuJoCo points overlaid, the agreement tables and
characteristic frequencies of both engines, videos, and a section on where the engines disagree,
written from the measured numbers. All sweeps are resumable caches under DIR.
"""

from __future__ import annotations

import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from snake_mj.studies.frequencies import FREQUENCY_KEYS
from analytic.robot import RobotParams
from snake_mj.studies.sweep import atomic_write_text
from snake_mj.studies.compare import compare, row_to_result
from snake_mj.report.document import Document
from snake_mj.report.plotting import WHEEL_COLORS, save, subplots

SWEEP_GAITS = ("shifted-circle", "ellipse", "amplitude-shifted-circle", "amplitude-ellipse")
VIDEOS = (("shifted-circle", 2.0, 1), ("shifted-circle", 3.6, 2), ("shifted-circle", 10.0, 3), ("ellipse", 4.8, 2))


def _dense(paper_dir: Path, gait: str, key: str) -> list[dict]:
    import csv

    path = paper_dir / "sweeps" / f"analytic_{gait}.csv"
    if not path.exists():
        return []
    with path.open() as f:
        return [row_to_result(r, key) for r in csv.DictReader(f)]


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
                ax.plot([p[param] for p in pts if not p["mujoco"]["error"]],
                        [p["mujoco"]["slip_percent"][i] for p in pts if not p["mujoco"]["error"]], "o",
                        mfc="none", color=WHEEL_COLORS[i], label=f"MuJoCo wheel {i}")
            ax.legend(fontsize=7)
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
    fig.suptitle(f"{cmp['gait']}: hybrid model (lines) vs MuJoCo (circles)")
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
    head = [param, "Delta d/l analytic", "Delta d/l MuJoCo", "rel. diff [%]", "Delta theta analytic",
            "Delta theta MuJoCo", "d_p/l analytic", "d_p/l MuJoCo", "slip % analytic", "slip % MuJoCo"]
    rows = []
    for p in cmp["points"]:
        a, m, d = p["analytic"], p["mujoco"], p["difference"]
        if "error" in d:
            rows.append([p[param], a.get("delta_d_over_l"), m.get("delta_d_over_l"), "failed: " + d["error"][:60],
                         None, None, None, None, None, None])
            continue
        rows.append([p[param], a["delta_d_over_l"], m["delta_d_over_l"], 100 * d["delta_d_rel"], a["delta_theta"],
                     m["delta_theta"], a["d_p_over_l"], m["d_p_over_l"],
                     " / ".join(f"{s:.1f}" for s in a["slip_percent"]),
                     " / ".join(f"{s:.1f}" for s in m["slip_percent"])])
    return head, rows


def frequency_table(cmp: dict) -> tuple[list[str], list[list]]:
    f = cmp["frequencies"]
    rows = []
    for k in FREQUENCY_KEYS:
        a, m = f["analytic"].get(k), f["mujoco"].get(k)
        rows.append([k, a, m, (m - a) if a is not None and m is not None else None])
    return ["frequency [rad/s]", "analytic", "MuJoCo", "MuJoCo - analytic"], rows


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
                f"slip time differs by at most {slip:.1f} points.")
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
        stick = ~tr.slipping[:-1]
        dt = np.diff(tr.t)[:, None]
        creep = np.abs(tr.slip_velocity[:-1]) * dt * stick
        creep_l = creep.sum(axis=0) / robot.l
        vmax = np.max(np.abs(tr.slip_velocity[:-1][stick])) if stick.any() else 0.0
        over = np.max(np.abs(tr.lam) / robot.friction_bounds)
        out.append(f"{gait} at omega = {w:g}: lateral creep of the wheels while sticking adds up to "
                   + ", ".join(f"{c:.1e} l" for c in creep_l) + f" per period (max {vmax:.1e} m/s = "
                   f"{vmax / (robot.l * w):.1e} l omega); the largest |lambda_i| / mu_i N_i is {over:.4f}.")
    return out


def make_videos(out: Path, robot: RobotParams) -> tuple[list[tuple[Path, str]], list[str]]:
    """Side-by-side videos (MuJoCo left, analytic playback right); failures are reported, not hidden."""
    made, problems = [], []
    try:
        from snake_mj.render.video import render_video
    except Exception as exc:  # rendering needs GL: say why it is missing
        return [], [f"videos skipped: {type(exc).__name__}: {exc}"]
    from analytic.gaits import preset_gait

    for gait, w, periods in VIDEOS:
        path = out / "videos" / f"{gait}_w{w:g}.mp4"
        try:
            if not path.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
                render_video(robot, preset_gait(gait, w), periods, path, mode="side-by-side", width=480, height=360)
            made.append((path, f"{gait}, omega = {w:g} rad/s, {periods} period(s): MuJoCo (left) and the hybrid "
                               "model played back kinematically (right); arrows mark slipping wheels"))
        except Exception as exc:
            problems.append(f"video {path.name} failed: {type(exc).__name__}: {exc}")
    return made, problems


def build_report(out: Path, *, full: bool = False, jobs: int = 2, videos: bool = True,
                 robot: RobotParams | None = None) -> dict:
    """Run everything the report needs (reusing finished work in ``out``) and write report.md + index.html."""
    from snake_mj.paper.reproduce import reproduce

    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = robot or RobotParams()
    print("[1/4] paper reproduction (analytic engine)", file=sys.stderr)
    paper = reproduce(out / "paper", jobs=jobs, robot=robot)
    cmps: dict[str, dict] = {}
    print("[2/4] both engines on the same gaits", file=sys.stderr)
    for gait in SWEEP_GAITS:
        cmps[gait] = compare(gait, out / gait, robot=robot, full=full, jobs=jobs)
    print("[3/4] figures and videos", file=sys.stderr)
    figs = {}
    for gait, cmp in cmps.items():
        dense = _dense(out / "paper", gait, cmp["param"])
        figs[gait] = overlay_figure(cmp, dense, out / "figures" / f"compare_{gait}.png")
    figs["difference"] = difference_figure(cmps, out / "figures" / "delta_d_difference.png")
    vids, vid_problems = make_videos(out, robot) if videos else ([], ["videos not requested (--no-videos)"])
    print("[4/4] writing the report", file=sys.stderr)
    creep = creep_evidence(robot)
    doc = Document("Wheeled three-link snake: hybrid model vs MuJoCo physics")
    _write_doc(doc, out, paper, cmps, figs, vids, vid_problems, creep, full)
    atomic_write_text(out / "report.md", doc.markdown(out))
    atomic_write_text(out / "index.html", doc.html())
    summary = {g: c["summary"] for g, c in cmps.items()}
    summary["paper_failed_points"] = paper["failed_points"]
    summary["wall_s"] = time.perf_counter() - t0
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1, allow_nan=False))
    return summary


def _write_doc(doc, out, paper, cmps, figs, vids, vid_problems, creep, full):
    doc.para("Two independent implementations of the robot of Yona & Or: **analytic**, the paper's hybrid "
             "stick-slip model (ideal no-slip constraints until the Coulomb bound, Eq. 18-20), and **MuJoCo**, a 3D "
             "physics model with soft frictional contacts and position servos following the same gait "
             "(models/README.md). Default robot: h = l = 0.1 m, 0.17 kg links, mu = 0.2, g = 9.81 m/s^2. "
             f"Grid: {'full (--full)' if full else 'default (coarse; --full for the dense grid)'}.")
    doc.heading("Headline agreement")
    rows = []
    for g, c in cmps.items():
        s = c["summary"]
        fd = (s.get("frequency_difference") or {}).get("reversal")
        rows.append([g, s["points"], s["failed"], 100 * s.get("delta_d_rel_max", math.nan),
                     100 * s.get("delta_d_rel_median", math.nan), s.get("slip_percent_abs_max"), fd])
    doc.table(["sweep", "points", "failed", "max |Delta d| diff [%]", "median |Delta d| diff [%]",
               "max slip % diff [points]", "reversal freq. diff [rad/s]"], rows)
    doc.image(figs["difference"], "Relative Delta d difference, MuJoCo minus hybrid model (dotted: +-1%)")
    doc.heading("The paper's numbers, reproduced (analytic engine)")
    prow = [[r["quantity"], r["paper"], r["ours"], r["ours_g10"], r["status"], r["note"]] for r in paper["rows"]]
    doc.table(["quantity", "paper", "ours (g = 9.81)", "ours (g = 10)", "status", "note"], prow)
    doc.para(f"Paper sweeps: {paper['failed_points']} failed points. Agreement rule: +-1 unit of the last "
             "printed digit. The g = 10 column is there because the paper's Delta theta values match g = 10, "
             "not 9.81 (see the notes).")
    for name in ("fig09_shifted_circle_sweep.png", "fig11_ellipse_sweep.png", "fig12_amplitude.png"):
        doc.image(out / "paper" / name, f"analytic reproduction: {name}")
    doc.heading("Hybrid model vs MuJoCo, gait by gait")
    for g, c in cmps.items():
        doc.heading(g, 3)
        doc.image(figs[g], f"{g}: analytic curve and MuJoCo points")
        if c.get("frequencies"):
            doc.table(*frequency_table(c))
        doc.table(*agreement_table(c))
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
    doc.para(WHY_TEXT)


WHY_TEXT = (
    "What differs between the two models, by construction: (1) MuJoCo's contacts are soft, so a 'sticking' "
    "wheel creeps laterally by the amounts above; the hybrid model holds v_i = 0 exactly. (2) The servos track "
    "the gait with a small error, so MuJoCo's shape is not exactly Eq. 9. (3) MuJoCo resolves friction once per "
    "time step, so a stick-slip switch is located to within one step dt = T / n, and slip time per wheel is "
    "counted by a threshold rule on the friction force (models/README.md); near a slip onset, where a wheel "
    "slips for a vanishing fraction of the period, that rule decides whether a few steps count. (4) Wheels are "
    "light spheres on axles with vertical slides so that N_i = m_i g exactly, as the paper assumes; their "
    "spin inertia (2.4e-5 of a link's mass as effective inertia along it) would lower every MuJoCo "
    "frequency by about half that ratio (with 1 g wheels the shift was 0.13%, see models/README.md). Where a "
    "difference above exceeds these effects, it is listed as a finding, not tuned away."
)
