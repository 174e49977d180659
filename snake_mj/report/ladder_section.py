"""The report's "Which predictions survive real physics" section: the assumption ladder's figures, the
prediction x rung table, and prose written from the ladder's own numbers (snake_mj.studies.ladder)."""

from __future__ import annotations

import math
from pathlib import Path

from snake_mj.report.document import Document, esc
from snake_mj.report.plotting import CURVE_STYLES, save, subplots
from snake_mj.studies.compare import compared_slip

#: A prediction "survives" a rung when its shift from the ideal rung is within these bounds.
SURVIVES_DELTA_D_REL = 0.05      # Delta d within 5 %
SURVIVES_FREQUENCY = 0.25        # a characteristic frequency within 0.25 rad/s
SURVIVES_SLIP = 5.0              # slip % within 5 points


def _ok(p: dict) -> bool:
    return bool(p.get("converged")) and not p.get("error") and p.get("delta_d_over_l") is not None


def _curve(entry: dict, key: str):
    """One panel's curve of a sweep: its converged points' omegas and values. Slip is each engine's own slip %
    (compare.compared_slip; docs/design.md, "Slip %: one meaning"), NaN (a gap) where MuJoCo cannot resolve it."""
    pts = [p for p in entry["points"] if _ok(p)]
    xs = [p["omega"] for p in pts]
    if key == "slip0":
        return xs, [_nan(compared_slip(p)[0]) for p in pts]
    if key == "slip_side":  # a side wheel unresolved: the maximum is unknown (a gap)
        return xs, [_max_or_gap(compared_slip(p)[1:]) for p in pts]
    return xs, [p[key] for p in pts]


def _nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _max_or_gap(xs) -> float:
    """The largest of ``xs``, NaN (a gap) where any is None: max() with a NaN depends on its place in the list."""
    return math.nan if any(x is None for x in xs) else max(float(x) for x in xs)


#: How the ladder's slip panels count slip (every engine its own estimate of the paper's slip share).
SLIP_AS_MOTION = "each engine's own slip % (a gap where MuJoCo cannot resolve it)"


def rung_groups(names: list[str]) -> list[tuple[str, list[str]]]:
    """The ladder's rungs in small-multiple rows of at most four: the ideal model and rung a; the raised centres
    of mass (b...); the other relaxations (c, d, e...). Rows after the first are drawn against rung a."""
    first = [n for n in names if n in ("ideal", "a")]
    bs = [n for n in names if n.startswith("b")]
    rest = [n for n in names if n not in first and n not in bs]
    groups = [("the ideal model and rung a (free chain on wheel pairs)", first),
              ("rung b: centres of mass raised, against rung a", bs), ("rungs c, d, e, against rung a", rest)]
    return [(title, g) for title, g in groups if g]


def ladder_figure(ladder: dict, gait: str, path: Path) -> Path:
    """Fig. 9's quantities (Delta d / l, d_p / l, slip % of wheel 0 and of the side wheels) in small multiples: a
    row per group of rungs (:func:`rung_groups`), a column per quantity. The first row draws the hybrid model
    (paper's N_i = m_i g) in black with the ideal rung and rung a; the others rung a as a dashed black reference
    with at most four rungs. Slip: each engine's own slip %, a gap where MuJoCo cannot resolve it; a legend per row,
    outside."""
    per = ladder["gaits"][gait]
    panels = (("delta_d_over_l", "Delta d / l"), ("d_p_over_l", "d_p / l"),
              ("slip0", "slip % wheel 0"), ("slip_side", "slip % side wheels (max)"))
    groups = rung_groups(list(per["rungs"]))
    fig, axs = subplots(len(groups), len(panels), figsize=(15, 3.1 * len(groups) + 0.6), squeeze=False,
                        sharex=True)
    for r, (title, names) in enumerate(groups):
        for c, (key, label) in enumerate(panels):
            ax = axs[r, c]
            if r == 0:
                xs, ys = _curve(per["hybrid"]["paper"], key)
                ax.plot(xs, ys, "k-", lw=2.0, label="hybrid model")
            elif "a" in per["rungs"]:
                xs, ys = _curve(per["rungs"]["a"], key)
                ax.plot(xs, ys, "k--", lw=1.4, label="MuJoCo rung a (reference)")
            for (color, marker), name in zip(CURVE_STYLES, names):
                xs, ys = _curve(per["rungs"][name], key)
                ax.plot(xs, ys, "-", marker=marker, ms=4, lw=1.1, color=color, label=f"MuJoCo {name}")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if r == len(groups) - 1:
                ax.set_xlabel("omega [rad/s]")
        axs[r, 0].set_title(title, loc="left", fontsize=9)
        axs[r, -1].legend(fontsize=8, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.suptitle(f"The assumption ladder, {gait}: a row per group of rungs; slip {SLIP_AS_MOTION}", fontsize=10)
    return save(fig, path)


def normal_force_figure(ladder: dict, path: Path) -> Path | None:
    """N_i(t) / (m_i g) over one period at each recorded omega, a curve per Delta z (MuJoCo solid, the hybrid
    model with coupled normal forces dashed)."""
    recs = ladder.get("normal_forces") or []
    omegas = sorted({r["omega"] for r in recs})
    if not omegas:
        return None
    n = max((len(r["mujoco"]["ratio"][0]) for r in recs if "ratio" in r.get("mujoco", {})), default=3)
    fig, axs = subplots(n, len(omegas), figsize=(5.5 * len(omegas), 2.4 * n), squeeze=False)
    rungs = list(dict.fromkeys(r["rung"] for r in recs))
    cmap = __import__("matplotlib").colormaps["plasma"]
    for c, w in enumerate(omegas):
        for k, name in enumerate(rungs):
            rec = next((r for r in recs if r["omega"] == w and r["rung"] == name), None)
            if rec is None:
                continue
            color = cmap(k / max(1, len(rungs)))
            for src, style in (("mujoco", "-"), ("hybrid_coupled", "--")):
                tr = rec.get(src) or {}
                if "ratio" not in tr:
                    continue
                for i in range(n):
                    axs[i, c].plot(tr["t_over_T"], [row[i] for row in tr["ratio"]], style, color=color, lw=1,
                                   label=f"{name} ({'MuJoCo' if src == 'mujoco' else 'hybrid, coupled'})"
                                   if i == 0 else None)
        for i in range(n):
            axs[i, c].set_ylabel(f"N_{i} / (m_{i} g)")
            axs[i, c].grid(alpha=0.3)
        axs[0, c].set_title(f"omega = {w:g} rad/s")
        axs[-1, c].set_xlabel("t / T")
    axs[0, -1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.suptitle("N_i(t) over one period, shifted circle", fontsize=10)
    return save(fig, path)


def _at(entry: dict, omega: float) -> dict | None:
    return next((p for p in entry["points"] if abs(p["omega"] - omega) < 1e-9), None)


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:+.1f} %"


def _hz(x: float | None) -> str:
    return "-" if x is None else f"{x:+.2f}"


def _val(x: float | None, fmt: str = ".3f") -> str:
    return "-" if x is None else format(x, fmt)


def shift_resolution(entry: dict, key: str) -> float | None:
    """The resolution of a rung's frequency shift from the ideal rung [rad/s]: its two grid estimates' half-steps
    added (snake_mj.studies.ladder), the one resolution the report states (table and verdicts alike)."""
    return (entry["shift"].get("frequency_resolution") or {}).get(key)


#: The sentence that defines the resolution where the report first states one.
RESOLUTION_TEXT = ("A frequency is read off the sweep's grid, each estimate good to half the local grid step; a shift "
                   "between two rungs adds the two, and that sum is the resolution stated with every shift (+- R "
                   "rad/s): a shift smaller than it is not resolved by the grid.")


def prediction_table(ladder: dict) -> tuple[list[str], list[list]]:
    """One row per rung: each prediction's value with its shift from the ideal rung (a frequency's shift with its
    resolution, :func:`shift_resolution`)."""
    sc = ladder["gaits"].get("shifted-circle")
    el = ladder["gaits"].get("ellipse")
    header = ["rung", "relaxation"]
    if sc:
        header += ["slip onset [rad/s] (shift +- R)", "reversal [rad/s] (shift +- R)",
                   "largest Delta d at [rad/s] (shift +- R)",
                   "Delta d / l (shifted circle, mean shift)"]
    if el:
        header += ["Delta d / l (ellipse, mean shift)", "ellipse slip % (max shift)"]
    header.append("N_i / (m_i g) range")
    rows = []
    names = list((sc or el)["rungs"])
    for name in names:
        row: list = [name, (sc or el)["rungs"][name]["relaxation"]]
        for g, kind in ((sc, "sc"), (el, "el")):
            if not g:
                continue
            e = g["rungs"][name]
            if kind == "sc":
                for k in ("slip_onset", "reversal", "max_delta_d"):
                    v, s = e["frequencies"].get(k), e["shift"]["frequencies"].get(k)
                    r = shift_resolution(e, k)
                    row.append((f"{_val(v, '.2f')}" + ("" if name == "ideal" else
                                                       f" ({_hz(s)}" + (f" +- {r:.2f})" if r is not None else ")")))
                               if v is not None else "none in range")
            rel = [p["delta_d_rel"] for p in e["shift"]["points"] if p["delta_d_rel"] is not None]
            row.append(f"{_pct(sum(rel) / len(rel))} (max {_pct(max(rel, key=abs))})" if rel else "-")
            if kind == "el":
                ds = [abs(x) for p in e["shift"]["points"] if p["slip_percent"] for x in p["slip_percent"]
                      if x is not None]
                row.append(f"{max(ds):.1f}" if ds else "-")
        nr = (sc or el)["rungs"][name].get("normal_force_ratio")
        row.append("-" if not nr else f"{min(a for a, _ in nr):.3f} .. {max(b for _, b in nr):.3f}")
        rows.append(row)
    return header, rows


def survival_bullets(ladder: dict) -> list[str]:
    """Which predictions survive which rung, from the shifts (bounds at the top of this module). A frequency shift
    is a verdict only above its resolution (the two grid estimates' half-steps added): below it the grid says
    nothing, and the bullet says so. Rungs where everything survives share one bullet."""
    out, survive = [], []
    unresolved: dict[tuple[str, str, float], list[str]] = {}  # (gait, quantity, resolution) -> "rung (shift)"
    sc = ladder["gaits"].get("shifted-circle")
    for gname, g in ladder["gaits"].items():
        for name, e in g["rungs"].items():
            if name == "ideal":
                continue
            rel = [abs(p["delta_d_rel"]) for p in e["shift"]["points"] if p["delta_d_rel"] is not None]
            broke = []
            if rel and max(rel) > SURVIVES_DELTA_D_REL:
                worst = max(e["shift"]["points"], key=lambda p: abs(p["delta_d_rel"] or 0))
                broke.append(f"Delta d moves by up to {_pct(worst['delta_d_rel'])} (omega = {worst['omega']:g})")
            slips = [(abs(x), p["omega"]) for p in e["shift"]["points"] if p["slip_percent"]
                     for x in p["slip_percent"] if x is not None]
            if slips and max(slips)[0] > SURVIVES_SLIP:
                ds, w = max(slips)
                broke.append(f"slip % moves by up to {ds:.1f} points (omega = {w:g})")
            if g is sc:
                for k, label in (("slip_onset", "the slip onset"), ("reversal", "the reversal"),
                                 ("max_delta_d", "the frequency of largest Delta d")):
                    s = e["shift"]["frequencies"].get(k)
                    ref = g["rungs"]["ideal"]["frequencies"].get(k)
                    res = shift_resolution(e, k) or 0.0
                    if s is not None and abs(s) > max(SURVIVES_FREQUENCY, res):
                        broke.append(f"{label} shifts by {s:+.2f} +- {res:.2f} rad/s")
                    elif s is not None and res > SURVIVES_FREQUENCY:
                        unresolved.setdefault((gname, label, round(res, 2)), []).append(f"{esc(name)} ({s:+.2f})")
                    elif ref is not None and e["frequencies"].get(k) is None:
                        broke.append(f"{label} is no longer found in the range")
            fails = len(e["failed"])
            if fails:
                broke.append(f"{fails} point(s) failed or did not converge ("
                             + "; ".join(f"omega {f['omega']:g}: {esc(f['reason'])}" for f in e["failed"][:2]) + ")")
            if broke:
                out.append(f"**{esc(gname)}, rung {esc(name)}** ({esc(e['relaxation'])}): " + "; ".join(broke) + ".")
            else:
                survive.append(f"{esc(gname)} rung {esc(name)}")
    if survive:
        out.insert(0, f"**Every prediction survives** (Delta d within {100 * SURVIVES_DELTA_D_REL:.0f} %, slip % "
                      f"within {SURVIVES_SLIP:g} points, frequencies within {SURVIVES_FREQUENCY} rad/s or their grid "
                      "resolution) on: " + ", ".join(survive) + ".")
    if unresolved:
        out.append("**Not resolved by the grid** (a shift smaller than its resolution R, which exceeds "
                   f"{SURVIVES_FREQUENCY} rad/s; `snake ladder --grid full` refines them on the engine): "
                   + "; ".join(f"{esc(g)}, {label} (R = {res:.2f} rad/s): rungs {', '.join(r)}"
                               for (g, label, res), r in unresolved.items()) + ".")
    return out


def coupling_bullets(ladder: dict) -> list[str]:
    """How much of MuJoCo's shift at each centre-of-mass height the hybrid model with coupled normal forces
    explains: both shifts of Delta d against their own ideal reference, per gait."""
    out = []
    for gname, g in ladder["gaits"].items():
        for name, h in g["hybrid"].items():
            if not name.startswith("b") or name not in g["rungs"]:  # rung b alone isolates the load transfer
                continue
            m = g["rungs"][name]["shift"]["points"]
            a = {p["omega"]: p for p in h["shift"]["points"]}
            pairs = [(p["omega"], p["delta_d_rel"], a[p["omega"]]["delta_d_rel"]) for p in m
                     if p["delta_d_rel"] is not None and p["omega"] in a and a[p["omega"]]["delta_d_rel"] is not None]
            if not pairs:
                out.append(f"**{gname}, rung {name}**: no point to compare ({len(h['failed'])} hybrid failures).")
                continue
            w, sm, sh = max(pairs, key=lambda x: abs(x[1]))
            gap = max(abs(x[1] - x[2]) for x in pairs)
            out.append(f"**{gname}, rung {name}**: MuJoCo's largest Delta d shift {_pct(sm)} at omega = {w:g}, "
                       f"the coupled hybrid model's there {_pct(sh)}; over the sweep the two shifts differ by at "
                       f"most {100 * gap:.1f} percentage points.")
    return out


def ladder_section(doc: Document, ladder: dict, figs: dict[str, Path]) -> None:
    """Write the section; every number comes from ``ladder`` (this run's snake_mj.studies.ladder result)."""
    doc.heading("Which predictions survive real physics")
    doc.para("The validation model above shares the paper's idealisations. The assumption ladder removes them one "
             "at a time on a prototype model (models/README.md, 'The prototype model'); each rung after a adds one "
             "relaxation to rung a.")
    with doc.details("The rungs"):
        doc.para("Rung a stands the chain on a wheel pair per link, free to roll and pitch as one rigid body; rungs b "
                 "raise the centres of mass above the axles; c gives the wheels mass and spin inertia; d gives the "
                 "servos a torque limit and a finite bandwidth; e is the whole prototype. Characteristic frequencies "
                 f"are {esc(ladder['frequency_method'])}.")
    doc.table(*prediction_table(ladder))
    doc.para("Each rung's value, with its shift from the ideal rung in parentheses. " + RESOLUTION_TEXT)
    doc.bullets(survival_bullets(ladder))
    for g, p in figs.items():
        if g.startswith("ladder_"):
            doc.image(p, f"The assumption ladder, {g.removeprefix('ladder_')}: Delta d / l, d_p / l and the slip "
                         f"time of wheel 0 and of the side wheels [% of the period; {SLIP_AS_MOTION}] against omega "
                         "[rad/s]. A row per "
                         "group of rungs: the hybrid model (black) with the ideal rung and rung a, then each group "
                         "against rung a (dashed black); a rung's shift from rung a is what its one relaxation "
                         "changes")
    cb = coupling_bullets(ladder)
    if figs.get("normal_forces") or cb:
        with doc.details("Normal forces: MuJoCo against the hybrid model with coupled normal forces"):
            if figs.get("normal_forces"):
                doc.image(figs["normal_forces"], "N_i(t) / (m_i g) over one period of the shifted circle: MuJoCo "
                                                 "solid, the hybrid model with normal forces coupled to the "
                                                 "accelerations dashed")
            if cb:
                doc.para("The hybrid model with normal forces coupled to the centre-of-mass accelerations "
                         "(docs/design.md, 'Normal forces coupled to the accelerations') against rung b, each "
                         "engine's Delta d shift from its own reference (the hybrid model with N_i = m_i g; MuJoCo's "
                         "ideal rung):")
                doc.bullets(cb)
    n_fail = ladder.get("failed_points", 0)
    doc.para(f"Points that failed or did not converge on the ladder: {n_fail}; each is listed in ladder.json with "
             "its reason, none is dropped.")


def run_ladder_stage(out: Path, robot, grid: str, jobs: int) -> tuple[dict, dict[str, Path]]:
    """The report's ladder (snake_mj.studies.ladder on the report's grid) and its figures, in OUT/ladder."""
    from snake_mj.studies.ladder import run_ladder

    lad = run_ladder(out / "ladder", robot=robot, grid=grid, jobs=jobs)
    figs: dict[str, Path] = {f"ladder_{g}": ladder_figure(lad, g, out / "figures" / f"ladder_{g}.png")
                             for g in lad["gaits"]}
    nf = normal_force_figure(lad, out / "figures" / "ladder_normal_forces.png")
    if nf is not None:
        figs["normal_forces"] = nf
    return lad, figs
