"""The report's headline: a one-sentence verdict, then every sweep the report holds the two engines against each
other on - the paper's gaits, the circle gait and the longer chains - worst agreement first (issue 20, item 2).
Every number comes from this run's studies; nothing is typed in by hand."""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from pathlib import Path

from snake_mj.report.document import Document, cell_text, esc
from snake_mj.report.plotting import CURVE_STYLES, legend_below, save, subplots


@dataclass(frozen=True)
class HeadlineRow:
    """One sweep's agreement: MuJoCo against the hybrid model (Delta d relative to the hybrid model's; slip % each
    engine's own, unresolved wheels left out, docs/design.md "Slip %: one meaning")."""

    sweep: str
    points: int
    failed: int
    delta_d_rel_max: float | None     # max |Delta d_MuJoCo / Delta d_hybrid - 1|
    delta_d_rel_median: float | None
    slip_abs_max: float | None        # max |slip % difference| [points]
    reversal_difference: float | None  # MuJoCo - hybrid [rad/s]

    def cells(self) -> list:
        def pct(v: float | None) -> float | None:
            return None if v is None else 100.0 * v

        return [self.sweep, self.points, self.failed, pct(self.delta_d_rel_max), pct(self.delta_d_rel_median),
                self.slip_abs_max, self.reversal_difference]


#: How the report prints shares and ratios, said once at its top (docs/schema.md, "Conventions, said once", says the
#: same of the JSON): the JSON holds fractions, the report's text, tables and figures print them in %.
UNITS_SENTENCE = ("Units: slip is in % of the period everywhere (in the JSON too), slip differences in percentage "
                  "points; relative differences (of Delta d, of t_singular), friction usage max |lambda_i| / (mu_i "
                  "N_i) and shares (of a search's starts, of a link's mass) are fractions in the JSON and printed in % "
                  "in this report; quantities scaled by a reference (Delta d / l, N_i / (m_i g), |mu|) are plain "
                  "numbers.")


HEADER = ["sweep", "points", "failed", "max |Delta d| diff [%]", "median |Delta d| diff [%]",
          "max slip % diff [points]", "reversal freq. diff [rad/s]"]


def _from_summary(name: str, s: dict) -> HeadlineRow:
    return HeadlineRow(name, s["points"], s["failed"], s.get("delta_d_rel_max"), s.get("delta_d_rel_median"),
                       s.get("slip_percent_abs_max"), (s.get("frequency_difference") or {}).get("reversal"))


def circle_row(study: dict) -> HeadlineRow | None:
    """The circle study's MuJoCo points against the nearest hybrid orbit (snake_mj.studies.circle._match_mujoco)."""
    match = study.get("mujoco_match") or []
    if not match:
        return None
    good = [m for m in match if m.get("delta_d_rel") is not None]
    rel = [abs(m["delta_d_rel"]) for m in good]
    slips = [abs(x) for m in good for x in (m.get("slip_diff") or []) if x is not None]  # None: unresolved
    return HeadlineRow("circle gait (the circle study)", len(match), len(match) - len(good), max(rel, default=None),
                       statistics.median(rel) if rel else None, max(slips, default=None), None)


def headline_rows(cmps: dict[str, dict], chains: dict[int, dict], circle: dict | None) -> list[HeadlineRow]:
    """Every compared sweep, worst max |Delta d| difference first (a sweep with no compared point last)."""
    rows = [_from_summary(g, c["summary"]) for g, c in cmps.items()]
    rows += [_from_summary(f"wave, N = {n} (longer chains)", c["summary"]) for n, c in chains.items()]
    cr = circle_row(circle) if circle else None
    if cr is not None:
        rows.append(cr)
    return sorted(rows, key=lambda r: math.inf if r.delta_d_rel_max is None else -r.delta_d_rel_max)


def verdict_sentence(rows: list[HeadlineRow], arbiter: dict | None) -> str:
    """One sentence: how far MuJoCo is from the hybrid model at worst and where, and what the rigid time stepper
    decided on the disagreements (snake_mj.studies.arbiter)."""
    measured = [r for r in rows if r.delta_d_rel_max is not None]
    if not measured:
        return "No sweep could be compared in this run."
    worst = measured[0]
    points = sum(r.points - r.failed for r in measured)
    text = (f"Over {points} compared points in {len(measured)} sweeps, MuJoCo's net displacement per cycle is "
            f"within {100 * worst.delta_d_rel_max:.2f} % of the hybrid model's (the worst: {worst.sweep}; the "
            f"median sweep's worst {100 * statistics.median(r.delta_d_rel_max for r in measured):.2f} %)")
    cases = (arbiter or {}).get("cases") or []
    if cases:
        right = [c for c in cases if str(c.get("verdict", "")).startswith("the hybrid model is right")]
        undecided = [c for c in cases if str(c.get("verdict", "")).startswith("undecided")]
        text += (f", and where the two disagree the rigid time stepper sides with the hybrid model in {len(right)} "
                 f"of {len(cases)} cases" + (f" ({len(undecided)} undecided)" if undecided else "")
                 + " (\"Three methods\", below)")
    return text + "."


def headline_sweeps(cmps: dict[str, dict], chains: dict[int, dict],
                    circle: dict | None) -> list[tuple[str, str, list[float], list[float]]]:
    """Every sweep :func:`headline_rows` counts, as (its name in the headline table, its parameter, the parameter's
    values, MuJoCo minus the hybrid model's Delta d [% of the hybrid model's]) at its compared points."""
    out = []

    def add(name: str, param: str, pts: list[tuple[float, float | None]]) -> None:
        pts = [(x, 100 * r) for x, r in pts if r is not None]
        out.append((name, param, [x for x, _ in pts], [y for _, y in pts]))

    for g, c in cmps.items():
        add(g, c["param"], [(p[c["param"]], p["difference"].get("delta_d_rel")) for p in c["points"]])
    for n, c in chains.items():
        add(f"wave, N = {n} (longer chains)", "omega",
            [(p["omega"], p["difference"].get("delta_d_rel")) for p in c["points"]])
    if circle and circle.get("mujoco_match"):
        add("circle gait (the circle study)", "omega",
            [(m["omega"], m.get("delta_d_rel")) for m in circle["mujoco_match"]])
    return out


#: The headline figure's panels: (title, which sweeps, x label, log x axis).
HEADLINE_PANELS = (("the paper's gaits and the circle gait", lambda name, param: param == "omega" and "N =" not in name,
                    "omega [rad/s]", False),
                   ("longer chains (wave gait)", lambda name, param: "N =" in name, "omega [rad/s]", False),
                   ("amplitude sweeps (omega = 0.3)", lambda name, param: param == "beta", "beta [rad]", True))


def headline_figure(sweeps: list[tuple[str, str, list[float], list[float]]], path: Path) -> Path:
    """MuJoCo minus the hybrid model, Delta d in %, for every sweep of the headline (:func:`headline_sweeps`), in
    small multiples (:data:`HEADLINE_PANELS`, at most five curves each), the +-1 % lines dotted, a legend below each
    panel (off the data)."""
    fig, axs = subplots(1, len(HEADLINE_PANELS), figsize=(15, 4.8), squeeze=False)
    for ax, (title, pick, xlabel, logx) in zip(axs[0], HEADLINE_PANELS):
        mine = [s for s in sweeps if pick(s[0], s[1])]
        for (color, marker), (name, _, xs, ys) in zip(CURVE_STYLES, mine):
            ax.plot(xs, ys, "-", marker=marker, ms=4, color=color, label=name)
        ax.axhline(0, color="k", lw=0.5)
        for lim in (-1, 1):
            ax.axhline(lim, color="gray", ls=":", lw=0.8)
        ax.set(xlabel=xlabel, ylabel="MuJoCo - hybrid model, Delta d [%]", title=title)
        if logx:
            ax.set_xscale("log")
        legend_below(ax, fontsize=8, bbox_to_anchor=(0.5, -0.18))
    return save(fig, path)


#: The headline figure's caption (the test of its line styles reads it).
HEADLINE_CAPTION = ("MuJoCo minus the hybrid model: relative Delta d difference in % for every sweep of the table "
                    "above, against omega [rad/s] (left: the paper's gaits and the circle gait; middle: the longer "
                    "chains) and against the amplitude beta [rad] at omega = 0.3 (right, log axis); inside the dotted "
                    "lines the engines agree to 1 %")


def paper_findings(rows: list[dict]) -> list[str]:
    """What the paper got wrong, from the reproduction's rows (snake_mj.paper.reproduce): each number that differs
    beyond its last printed digit, and the numbers that match only with g = 10 rather than the stated 9.81."""
    out = []
    for r in rows:
        if r["status"] == "differs":
            ours = "" if r.get("ours") is None else f"; ours {cell_text(r['ours'])} (g = 9.81)"
            out.append(f"**{esc(r['quantity'])}**: the paper says {esc(r['paper'])}{ours}. {esc(r['note'])}")
    g10 = [r for r in rows if r["status"] == "match (g=10)"]
    if g10:
        out.append(f"**g = 10, not 9.81**: {len(g10)} of the paper's numbers ("
                   + "; ".join(esc(r["quantity"]) for r in g10) + ") match our g = 10 values, not the stated "
                   "g = 9.81 ones (the table below has both).")
    return out or ["Every number of the paper that we reproduce agrees to its last printed digit."]


def summary_section(doc: Document, rows: list[HeadlineRow], arbiter: dict | None, paper_rows: list[dict]) -> None:
    """The one-screen summary: the headline sentence, the three-method verdicts table, what the paper got wrong."""
    from snake_mj.report.arbiter_section import RULE, verdicts_table

    doc.heading("Summary")
    doc.para("**" + verdict_sentence(rows, arbiter) + "**")
    if arbiter and (arbiter.get("cases") or arbiter.get("failed")):
        doc.para("Where the engines disagree, the rigid time stepper decides (\"Three methods\", below). " + RULE)
        doc.table(*verdicts_table(arbiter))
    doc.para("What the paper got wrong (\"The paper's numbers, reproduced\", below):")
    doc.bullets(paper_findings(paper_rows))


def headline_section(doc: Document, rows: list[HeadlineRow], figure: Path) -> None:
    """The headline table (every compared sweep, worst first) and its figure."""
    doc.heading("Headline agreement")
    doc.table(HEADER, [r.cells() for r in rows])
    doc.para("Worst agreement first. Delta d differences are MuJoCo's relative to the hybrid model's; slip % is "
             "each engine's own, wheels MuJoCo cannot resolve left out (docs/design.md, \"Slip %: one meaning\"); "
             "the circle gait's points are held against the nearest hybrid orbit at their frequency.")
    doc.image(figure, HEADLINE_CAPTION)
