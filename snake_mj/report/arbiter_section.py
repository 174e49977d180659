"""The report's section "Three methods: who is right where they disagree" (snake_mj.studies.arbiter).

A convergence figure (the time stepper's |Delta d(h) - hybrid| against steps per period, log-log, from the
levels of its --converge ladder), the verdict table (hybrid model, time stepper with its error bar, MuJoCo,
one-line verdict each) and, for the circle gait below its onset, MuJoCo as its contacts are stiffened and its
step shortened. Every number in the text comes from the study.
"""

from __future__ import annotations

import math
from pathlib import Path

from snake_mj.report.document import Document, esc
from snake_mj.report.plotting import save, subplots
from snake_mj.studies.arbiter import AGREE_REL_FLOOR, AGREE_SIGMAS, AGREE_SLIP


def run_arbiter_stage(out: Path, robot, grid: str, jobs: int) -> tuple[dict, Path]:
    """The study (cached) and its convergence figure."""
    from snake_mj.studies.arbiter import arbiter_study

    study = arbiter_study(out, robot=robot, grid=grid, jobs=jobs)
    return study, convergence_figure(study, Path(out) / "figures" / "timestep_convergence.png")


def convergence_figure(study: dict, path: Path) -> Path:
    """|Delta d(n) / hybrid - 1| in % (a relative difference, in % like every one of the report) against steps per
    period n, one line per case, with a slope -1 guide."""
    fig, ax = subplots(figsize=(9.0, 4.6))
    ns_all = []
    for c in study["cases"]:
        ref = c["hybrid"]["compiled"]["delta_d_over_l"]
        lv = c["timestep"].get("levels") or []
        pts = [(v["steps_per_period"], 100 * abs(v["delta_d_over_l"] / ref - 1)) for v in lv if ref]
        pts = [(n, e) for n, e in pts if e > 0]
        if not pts:
            continue
        ns_all += [n for n, _ in pts]
        ax.loglog([n for n, _ in pts], [e for _, e in pts], "o-", ms=3, label=c["case"])
    if ns_all:
        n0, n1 = min(ns_all), max(ns_all)
        ax.loglog([n0, n1], [10 * 1024 / n0, 10 * 1024 / n1], "k:", lw=1, label="slope -1 (first order)")
    ax.set(xlabel="steps per period n (h = T / n)", ylabel="|Delta d(h) / Delta d_hybrid - 1| [%]",
           title="Time stepper against the hybrid model as the step shrinks")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))  # off the data
    return save(fig, path)


def _fmt_slip(s) -> str:
    return "-" if s is None else " / ".join("unresolved" if x is None else f"{x:.1f}" for x in s)


def _motion(r: dict) -> float:
    """The largest motion count (slip_percent_common) of a MuJoCo run: how far its wheels move, resolved or not."""
    return max(r.get("slip_percent_common") or [x for x in r["slip_percent"] if x is not None] or [0.0])


#: A verdict's outcome (snake_mj.studies.arbiter.verdict_numbers) as the verdicts table says it.
OUTCOME = {"agree": "the hybrid model is right", "disagree": "the rigid methods disagree",
           "undecided": "undecided: the time stepper did not converge"}

RULE = (f"A case's verdict: the rigid methods agree when Delta d differs by at most {AGREE_SIGMAS:g} error bars "
        f"(at least {100 * AGREE_REL_FLOOR:g} %) and slip % by at most {AGREE_SLIP:g} points; MuJoCo's difference "
        "from them is then what its compliance and step add.")


def verdicts_table(study: dict) -> tuple[list[str], list[list]]:
    """The three-method verdicts, one row per case (snake_mj.studies.arbiter.verdict_numbers): what is in
    question, the verdict, the rigid methods' gaps against the time stepper's error bar, MuJoCo's gaps. Every Delta
    d gap and the error bar are in % of the hybrid model's Delta d (the error bar stated here only)."""
    from snake_mj.studies.arbiter import verdict_numbers

    def pct(x):
        return None if x is None else 100 * x

    rows = []
    for c in study["cases"]:
        v = verdict_numbers(c)
        t = c["timestep"]
        outcome = OUTCOME[v["outcome"]] + ("" if t["converged"] or v["outcome"] == "undecided" else
                                           f" (time stepper not settled: {t.get('reason')})")
        rows.append([c["case"], study["questions"].get(c["case"], ""), outcome, pct(v["delta_d_gap"]),
                     pct(v["error_bar"]), v["slip_gap"], pct(v["mujoco_delta_d_gap"]), v["mujoco_slip_gap"],
                     v["drivers"] or "-"])
    for name, err in study.get("failed", {}).items():
        rows.append([name, study["questions"].get(name, ""), f"the study's run failed: {err}"] + [None] * 5 + ["-"])
    return (["case", "in question", "verdict", "time stepper - hybrid, Delta d [%]", "time stepper error bar [%]",
             "time stepper - hybrid, slip [points]", "MuJoCo - hybrid, Delta d [%]",
             "MuJoCo - time stepper, slip [points] (wheels it cannot resolve left out)", "hybrid drivers"], rows)


def arbiter_section(doc: Document, study: dict, figure: Path) -> None:
    doc.heading("Three methods: who is right where they disagree")
    cases = study["cases"]
    doc.para("The hybrid model and MuJoCo disagree in a few places; a third method decides: the time-stepping "
             "engine (`--engine timestep`), the same rigid model integrated without events or mode selection. Its "
             "verdicts, and the rule they follow, are the summary's table (top).")
    with doc.details("How the time stepper works and what its error bar is"):
        doc.para("The time stepper (analytic/timestep.py) integrates the rigid model of analytic/physics.py (M, B, "
                 "W) by Moreau-Jean steps: each step solves Coulomb's law exactly as the box QP of maximum "
                 "dissipation, and the scheme converges at first order in h to the rigid solution.")
        doc.para("With `--converge` it refines n, ~2n, ~4n, ... steps per period (a jittered ladder) and "
                 "extrapolates Delta d (Richardson, first order). Its **error bar** is the larger of the last two "
                 "changes of the extrapolation; the verdicts table states it in % of the hybrid model's Delta d.")
    doc.image(figure, "Time stepper's relative Delta d error [%] against the hybrid model as the step shrinks, per "
                      "case (log-log; dotted: first order). Where a line stops falling or scatters, events sit at a "
                      "grid phase that changes with n (slip reversals, onsets): the error is O(h) with a "
                      "phase-dependent constant.")
    rows = []
    for c in cases:
        h, t, m = c["hybrid"]["compiled"], c["timestep"], c["mujoco"]
        order = t.get("observed_order")
        rows.append([c["case"], f"{h['delta_d_over_l']:.6f}",
                     f"{t['delta_d_over_l']:.6f}" + ("" if t["converged"] else " (not settled)"),
                     "-" if order is None else f"{order:.2f}", f"{m['delta_d_over_l']:.6f}",
                     _fmt_slip(h["slip_percent"]), _fmt_slip(t["slip_percent"]),
                     _fmt_slip(t.get("slip_percent_common")), _fmt_slip(m["slip_percent"]),
                     _fmt_slip(m.get("slip_percent_force"))])
    for c in cases:
        ref = c["hybrid"].get("reference")
        if ref is not None:
            rows.append([f"{c['case']} (hybrid reference driver)", f"{ref['delta_d_over_l']:.6f}", None, None, None,
                         _fmt_slip(ref["slip_percent"]), None, None, None, None])
    doc.para("Each method's values (the verdicts' gaps and error bars are in the summary's table):")
    doc.table(["case", "hybrid Delta d / l", "time stepper Delta d / l", "observed order", "MuJoCo Delta d / l",
               "hybrid slip % per wheel", "time stepper slip %", "time stepper slip %, at the common floor",
               "MuJoCo slip %", "MuJoCo friction at the cone [% of T]"], rows)
    floor = cases[0]["mujoco"].get("common_floor") if cases else None
    with doc.details("How each method counts slip %"):
        doc.para("Slip % is the share of the period a wheel slips (Eq. 18-20): exactly so in the hybrid model "
                 "(v_i = 0 while sticking), above 1e-9 l omega in the time stepper (u+_i = 0 to round-off on its "
                 "free set), and in MuJoCo, whose soft contacts let a sticking wheel creep, the time its friction "
                 "sits at the cone where the wheel is seen to move faster than twice that creep; a MuJoCo wheel at "
                 "the cone that never does is unresolved (docs/design.md, \"Slip %: one meaning\").")
        doc.para("Each engine's slip % is held against the others' as it counts it, unresolved wheels left out. "
                 "Beside it, MuJoCo's friction-at-the-cone count (friction within 0.1 % of the Coulomb bound), which "
                 "for chains with more than three wheels near rest measures the statically indeterminate force "
                 "split, and its motion count above the common floor "
                 + (f"{floor:g} l omega" if floor is not None else "") + ".")
        slow = [c for c in cases if any(x > 0 for x in c["hybrid"]["compiled"]["slip_percent"])
                and c["hybrid"]["compiled"].get("max_lateral_velocity", math.inf) < c["mujoco"].get("common_floor", 0)]
        if slow:
            doc.para("Where the slip is slow: in " + ", ".join(
                f"{esc(c['case'])} (largest |v_i| {c['hybrid']['compiled']['max_lateral_velocity']:.1e} l omega)"
                for c in slow)
                + " the rigid models' slipping wheels slide no faster than the common floor, near MuJoCo's "
                  "sticking wheels' creep, so MuJoCo may tell slip from stick there by neither motion nor force (its "
                  "force count measures the indeterminate force split): such wheels are unresolved; the time "
                  "stepper, rigid, can tell, and it sides with the hybrid model's slip %.")
    comp = next((c.get("compliance") for c in cases if c.get("compliance")), None)
    if comp:
        low = next(c for c in cases if c.get("compliance"))
        with doc.details(f"MuJoCo towards the rigid limit: the circle gait at omega = {low['omega']:g} rad/s, below "
                         "its slip onset"):
            doc.para("MuJoCo with critically damped contacts of a shorter solref time constant and with a smaller "
                     f"step, against the rigid time stepper's slip ({_fmt_slip(low['timestep']['slip_percent'])} %) "
                     f"and Delta d / l {low['timestep']['delta_d_over_l']:.6f}:")
            doc.table(["MuJoCo setting", "slip % (motion)", "friction at the cone [% of T]", "Delta d / l",
                       "converged"],
                      [[r["setting"], _fmt_slip(r["slip_percent"]), _fmt_slip(r.get("slip_percent_force")),
                        f"{r['delta_d_over_l']:.6f}", r["converged"]] for r in comp])
            shipped = next((r for r in comp if r["solref"] is None and r["dt_max"] is None), None)
            stiff = next((r for r in comp if r["solref"] is not None and r["dt_max"] is None), None)
            fine = next((r for r in comp if r["solref"] is None and r["dt_max"] is not None), None)
            if shipped and stiff and fine:
                f0, m0 = max(shipped["slip_percent_force"]), _motion(shipped)
                fs, ms = max(stiff["slip_percent_force"]), _motion(stiff)
                doc.para(f"As shipped its wheels {'do not move' if m0 == 0 else 'move'} (motion above the common "
                         f"floor {m0:.1f} % of the period) while its friction sits at the cone {f0:.1f} % of the "
                         f"period. Stiffer contacts ({esc(stiff['setting'])}) {'raise' if fs > f0 else 'lower'} the "
                         f"force count to {fs:.1f} % and the motion to {ms:.1f}; a smaller step "
                         f"({esc(fine['setting'])}) gives {max(fine['slip_percent_force']):.1f} % and "
                         f"{_motion(fine):.1f}.")
                doc.para("Neither setting moves MuJoCo towards the rigid answer of no slip: its difference there is "
                         "its contact model near the singular configuration, not its step.")
    mid = next((c for c in cases if c.get("midpoint_constraint")), None)
    if mid is not None:
        runs = mid["midpoint_constraint"]
        slips = ", ".join(f"{max(r['slip_percent']):.1f} % at n = {r['steps_per_period']}" for r in runs)
        with doc.details("Why the time stepper puts its constraint at the step's end"):
            doc.para("With W frozen at the midpoint q_m and the shape velocity at t_k+1 (the textbook midpoint "
                     "scheme) the post-step constraint mixes two time levels of the shape. At the circle gait's "
                     "singular configurations (det W_b = 0, where Eq. 8 makes the no-slip velocity finite by an "
                     "exact cancellation) that mismatch is divided by det W_b, and a wheel slips spuriously around "
                     "each crossing.")
            doc.para(f"At omega = {mid['omega']:g} rad/s the midpoint variant's most slipping wheel slips {slips} of "
                     "the period, where the rigid answer (the end-point constraint, above) is "
                     f"{max(mid['timestep']['slip_percent']):.1f} %. Evaluating W at the step's end (shape at t_k+1, "
                     "heading predicted) restores the cancellation.")
    if any(math.isfinite(c["wall_s"]) for c in cases):
        doc.para(f"Cost: {sum(c['wall_s'] for c in cases):.0f} s of compute for the {len(cases)} cases "
                 f"({study['wall_s']:.0f} s wall), cached in arbiter/arbiter.json.")
