"""The report's section "The circle gait": the bifurcation figure and prose written from the numbers of a
circle study (snake_mj.studies.circle: the hybrid sweep, MuJoCo's, the slip onset, the orbit searches, the
continuation passes and the other gaits' searches). Nothing in the prose is typed in by hand."""

from __future__ import annotations

import math
import statistics
from pathlib import Path

from snake_mj.report.document import Document, esc
from snake_mj.report.plotting import WHEEL_COLORS, legend_below, save, subplots
from snake_mj.studies.circle import max_multiplier


def _ok(p: dict) -> bool:
    return bool(p.get("converged")) and not p.get("error") and p.get("delta_d_over_l") is not None


def _orbits(study: dict):
    """(search, orbit) for every orbit of every circle search."""
    for s in study["searches"]:
        for o in s["orbits"]:
            yield s, o


def _off_branch_steps(study: dict) -> list[dict]:
    """Converged continuation steps that are not the periodic branch at their omega (coexisting orbits)."""
    c = study.get("continuation") or {}
    steps = [s for p in c.get("passes", []) for s in p["steps"]]
    steps += [s for e in c.get("other_orbits", []) for d in ("up", "down") for s in e[d]]
    return [s for s in steps if s.get("converged") and not s.get("on_periodic")]


def bifurcation_figure(study: dict, path: Path) -> Path:
    """Delta d / l, slip % per wheel and max |Floquet multiplier| against omega: the hybrid model's periodic
    branch as lines, every orbit of the searches as squares sized by its basin share (open: the periodic
    branch, filled red: any other), continuation steps off the periodic branch as crosses, MuJoCo's points
    as orange circles, the slip onset dashed."""
    hyb = [p for p in study["hybrid"] if _ok(p)]
    mj = [p for p in study["mujoco"] if _ok(p)]
    fig, axs = subplots(1, 3, figsize=(16, 4.8))
    a0, a1, a2 = axs
    w = [p["omega"] for p in hyb]
    a0.plot(w, [p["delta_d_over_l"] for p in hyb], "k-", lw=1.6, label="hybrid: snake periodic (branch 'periodic')")
    for i in range(len(hyb[0]["slip_percent"]) if hyb else 0):
        a1.plot(w, [p["slip_percent"][i] for p in hyb], "-", color=WHEEL_COLORS[i], label=f"hybrid wheel {i}")
        a1.plot([p["omega"] for p in mj], [math.nan if p["slip_percent"][i] is None else p["slip_percent"][i]
                                          for p in mj], "o", mfc="none", color=WHEEL_COLORS[i],
                label=f"MuJoCo wheel {i}")  # no circle where MuJoCo cannot resolve the wheel (slip_unresolved)
    fl = [(p["omega"], max_multiplier(p.get("floquet"))) for p in hyb]
    fl = [(x, y) for x, y in fl if y is not None]
    a2.plot([x for x, _ in fl], [y for _, y in fl], "k.-", ms=4, label="hybrid periodic branch")
    a2.axhline(1.0, color="0.4", ls=":", lw=1, label="|mu| = 1")
    first = {"periodic": True, "other": True}
    for s, o in _orbits(study):
        kind = "periodic" if o["branch"] == "periodic" else "other"
        size = 4 + 8 * math.sqrt(max(o.get("basin", 0.0), 0.0))
        lab = (f"search orbit ({'periodic branch' if kind == 'periodic' else 'other'}), size ~ basin"
               if first[kind] else None)
        first[kind] = False
        style = dict(mfc="none", color="tab:blue") if kind == "periodic" else dict(color="tab:red")
        a0.plot([s["omega"]], [o["delta_d_over_l"]], "s", ms=size, label=lab, **style)
        mu = max_multiplier(o.get("floquet"))
        if mu is not None:
            a2.plot([s["omega"]], [mu], "s", ms=size, **style)
    off = _off_branch_steps(study)
    if off:
        a0.plot([s["omega"] for s in off], [s["delta_d_over_l"] for s in off], "x", color="tab:red",
                label="continuation off the periodic branch")
    a0.plot([p["omega"] for p in mj], [p["delta_d_over_l"] for p in mj], "o", mfc="none", color="tab:orange", ms=7,
            label="MuJoCo (its own run from the same start)")
    on = (study.get("onset") or {}).get("omega")
    for ax in axs:
        if on:
            ax.axvline(on, color="0.5", ls="--", lw=1)
        ax.set_xlabel("omega [rad/s]")
        ax.grid(alpha=0.3)
    a0.set_ylabel("Delta d / l")
    a1.set_ylabel("slip time [% of the period]")
    a2.set_ylabel("max |Floquet multiplier|")
    legend_below(a0)
    legend_below(a1, ncol=2)
    legend_below(a2)
    fig.suptitle("The circle gait: every orbit found against omega" + (f" (slip onset {on:.4f} rad/s dashed)"
                                                                        if on else ""))
    return save(fig, Path(path))


def _range(vals: list[float], fmt: str = ".4f") -> str:
    lo, hi = min(vals), max(vals)
    return f"{lo:{fmt}}" if f"{lo:{fmt}}" == f"{hi:{fmt}}" else f"{lo:{fmt}} .. {hi:{fmt}}"


def _slips(s: list[float]) -> str:
    return " / ".join(f"{x:.1f}" for x in s)


def branch_bullets(study: dict) -> list[str]:
    """The hybrid model's periodic branch: regimes, onset, stability, symmetry (from the sweep and the onset)."""
    hyb = study["hybrid"]
    ok = [p for p in hyb if _ok(p)]
    out = []
    bad = [p for p in hyb if not _ok(p)]
    head = (f"**The periodic branch** (`snake periodic`, {len(hyb)} frequencies "
            f"{_range([p['omega'] for p in hyb], 'g')} rad/s): {len(ok)} converged")
    out.append(head + (f"; {len(bad)} did not: " + "; ".join(
        f"omega = {p['omega']:g}: {esc(p['error'] or 'not converged')}" for p in bad) if bad else "") + ".")
    if not ok:
        return out
    on = study.get("onset") or {}
    still = [p for p in ok if max(p["slip_percent"]) == 0.0]
    slip = [p for p in ok if max(p["slip_percent"]) > 0.0]
    if still:
        out.append(f"**No slip** at {len(still)} frequencies ({_range([p['omega'] for p in still], 'g')} rad/s): "
                   f"Delta d / l = {_range([p['delta_d_over_l'] for p in still], '.10f')}, the same at every omega "
                   "(the no-slip motion of Eq. 6 is time-invariant).")
    if on.get("omega"):
        chk = on.get("check", {})
        b, a = chk.get("below", {}), chk.get("above", {})
        text = (f"**Slip onset** omega* = {on['omega']:.4f} rad/s, from the no-slip point omega = {on['from_omega']:g} "
                f"by the omega^2 law of Appendix A (omega* = omega / sqrt(max_i u_i), u_i = max |lambda_i| / "
                f"(mu_i N_i) = {_slips([100 * u for u in on['friction_usage']])} % there); "
                + (f"wheel {on['wheels'][0]} reaches" if len(on["wheels"]) == 1 else
                   f"wheels {' and '.join(map(str, on['wheels']))} reach")
                + " the bound first. ")
        if b.get("converged") and a.get("converged"):
            text += (f"Checked: at {b['omega']:.4f} the slip is {_slips(b['slip_percent'])} %, at {a['omega']:.4f} "
                     f"{_slips(a['slip_percent'])} %" + (" (confirmed)." if on.get("confirmed") else
                                                          " (NOT as predicted).") )
        else:
            text += "The check at omega* (1 -+ 1e-3) did not converge: " + "; ".join(
                esc(x.get("reason")) for x in (b, a) if not x.get("converged")) + "."
        out.append(text)
    elif on:
        out.append(f"**Slip onset** not located: {esc(on.get('reason'))}.")
    if slip:
        hi = max(slip, key=lambda p: p["delta_d_over_l"])
        lo = min(slip, key=lambda p: p["delta_d_over_l"])
        full = [p["omega"] for p in slip if sum(s >= 99.999 for s in p["slip_percent"]) >= 2]
        out.append(f"**Above the onset** ({len(slip)} frequencies) Delta d / l falls from {hi['delta_d_over_l']:.4f} "
                   f"(omega = {hi['omega']:g}, slip {_slips(hi['slip_percent'])} %) to {lo['delta_d_over_l']:.4f} "
                   f"(omega = {lo['omega']:g}, slip {_slips(lo['slip_percent'])} %)"
                   + (f"; two wheels slip all period from omega = {min(full):g} on" if full else "") + ".")
    mus = [(p["omega"], max_multiplier(p.get("floquet"))) for p in ok]
    mus = [(w, m) for w, m in mus if m is not None]
    if mus:
        wmax, mmax = max(mus, key=lambda x: x[1])
        unstable = [w for w, m in mus if m >= 1.0]
        cplx = [p["omega"] for p in ok if any(isinstance(m, list) for m in (p.get("floquet") or []))]
        zero = [w for w, m in mus if m == 0.0]
        out.append(f"**Stability** (Floquet multipliers of the hybrid Poincare map, {len(mus)} points): "
                   + ("every orbit is stable" if not unstable else
                      f"unstable at {', '.join(f'{w:g}' for w in unstable)}")
                   + f"; the largest |mu| is {mmax:.4f} (omega = {wmax:g})"
                   + (f"; all multipliers are 0 at {len(zero)} points (all wheels stick at the section: the section "
                      "state is forced by the shape)" if zero else "")
                   + (f"; complex pairs at omega = {', '.join(f'{w:g}' for w in cplx)}" if cplx else "") + ".")
    th = max(abs(p["delta_theta"]) for p in ok)
    out.append(f"**Symmetry**: |Delta theta| <= {th:.1e} rad along the branch: the orbit moves straight, as an "
               "orbit invariant under S (the mirror reflection with a half-period shift, phi(t + T/2) = -phi(t)) must.")
    return out


def search_bullets(study: dict) -> list[str]:
    """The multi-start searches and the continuation: how many orbits, basins, symmetry, where branches end."""
    out = []
    per = []
    n_other = 0
    for s in study["searches"]:
        others = [o for o in s["orbits"] if o["branch"] != "periodic"]
        n_other += len(others)
        per_o = "; ".join(f"{esc(o['branch'])}: Delta d / l = {o['delta_d_over_l']:.6f}, "
                          f"basin {100 * o['basin']:.0f} %, "
                          f"{'S-symmetric' if o.get('symmetric') else 'not S-symmetric'}, "
                          f"{'stable' if o.get('stable') else 'not stable'}" for o in s["orbits"])
        per.append(f"omega = {s['omega']:g}: {len(s['orbits'])} orbit(s) from {s['starts']} starts ({per_o})"
                   + (f", {len(s['unresolved'])} start(s) unresolved ({esc(s['unresolved'][0][:80])})"
                      if s["unresolved"] else ""))
    if study["searches"]:
        verdict = ("a single orbit at every frequency searched: the periodic branch is the only one found"
                   if n_other == 0 and all(len(s["orbits"]) == 1 for s in study["searches"]) else
                   f"{n_other} orbit(s) besides the periodic branch")
        out.append(f"**Multi-start search** (analytic.poincare.all_orbits, `snake orbits`: the paper's initial "
                   f"condition, seeded random section states, and the mirror image of every orbit found): {verdict}. "
                   + "; ".join(per) + ".")
    c = study.get("continuation")
    if c:
        parts = []
        for p in c["passes"]:
            if not p["steps"]:
                parts.append(f"{esc(p['name'])} from omega = {p['from_omega']:g}: no start ({esc(p.get('reason'))})")
                continue
            conv = [s for s in p["steps"] if s.get("converged")]
            off = p.get("off_periodic") or []
            txt = (f"swept {esc(p['name'])} from omega = {p['from_omega']:g} ({len(p['steps'])} steps, each from the "
                   f"previous orbit): {len(conv)} converged, ")
            txt += ("every one the periodic branch (no fold, no hysteresis)" if not off else
                    f"off the periodic branch at omega = {', '.join(f'{w:g}' for w in off)} (a coexisting branch)")
            fails = p.get("failed") or []
            if fails:
                txt += f"; it ends at omega = {fails[0]['omega']:g}: {esc(fails[0]['reason'])}"
            parts.append(txt)
        for e in c.get("other_orbits", []):
            for d in ("up", "down"):
                st = e[d]
                end = st[-1] if st else None
                fate = ("no grid point beyond" if end is None else
                        f"joins the periodic branch at omega = {end['omega']:g}" if end.get("on_periodic") else
                        f"ends at omega = {end['omega']:g} ({esc(end.get('reason'))})" if not end.get("converged") else
                        f"still off the periodic branch at the grid's end (omega = {end['omega']:g})")
                parts.append(f"orbit {esc(e['branch'])} of omega = {e['omega']:g} (Delta d / l = "
                             f"{e['delta_d_over_l']:.6f}) followed {d}: {fate}")
        out.append("**Continuation in omega** (where orbits are born and die): " + "; ".join(parts) + ".")
    return out


def _equivalent_shift(m: dict, hybrid: list[dict]) -> float | None:
    """The omega shift over which the hybrid Delta d / l curve changes by MuJoCo's gap at point ``m``
    (central difference of the sweep at m's omega); None off the sweep or where the curve is flat."""
    pts = sorted((p for p in hybrid if _ok(p)), key=lambda p: p["omega"])
    k = next((i for i, p in enumerate(pts) if abs(p["omega"] - m["omega"]) < 1e-9), None)
    if k is None or k == 0 or k == len(pts) - 1:
        return None
    a, b = pts[k - 1], pts[k + 1]
    slope = (b["delta_d_over_l"] - a["delta_d_over_l"]) / (b["omega"] - a["omega"])
    if abs(slope) < 1e-9:
        return None
    return (m["mujoco_delta_d_over_l"] - m["hybrid_delta_d_over_l"]) / slope


def _absmax(xs) -> float:
    """Largest |x| of a slip difference, wheels MuJoCo cannot resolve (None) left out; 0 where none is left."""
    return max((abs(x) for x in xs if x is not None), default=0.0)


def _left_out(ms) -> str:
    n = sum(x is None for m in ms for x in m["slip_diff"])
    return (f" ({n} wheel reading(s) MuJoCo cannot resolve left out: friction at the cone, no motion above creep)"
            if n else "")


def engine_bullets(study: dict) -> list[str]:
    """Which orbit each engine picks, and MuJoCo against the hybrid model on the circle."""
    out = ["**Which orbit each engine picks.** The hybrid model's `snake periodic` returns the orbit reached "
           "from the paper's initial condition (`\"branch\": \"periodic\"` in `--json`: a short transient, then "
           "Newton on the Poincare map). MuJoCo runs from the same initial condition, period after period, until "
           "its section state repeats; its orbit is matched to the nearest hybrid orbit found at that omega."]
    match = study["mujoco_match"]
    good = [m for m in match if "delta_d_rel" in m]
    bad = [m for m in match if "delta_d_rel" not in m]
    on = (study.get("onset") or {}).get("omega") or math.inf
    if good:
        picks = sorted({m["branch"] for m in good})
        rel = [abs(m["delta_d_rel"]) * 100 for m in good]
        worst = max(good, key=lambda m: abs(m["delta_d_rel"]))
        text = (f"MuJoCo at {len(good)} frequencies ({_range([m['omega'] for m in good], 'g')} rad/s) picks "
                f"{' / '.join(esc(repr(b)) for b in picks)} (the branch of the nearest hybrid orbit; at most "
                f"{max(m['candidates'] for m in good)} "
                f"orbit(s) to choose from at any of them). Delta d differs by median {statistics.median(rel):.2f} %, "
                f"at most {max(rel):.2f} % (omega = {worst['omega']:g}: hybrid {worst['hybrid_delta_d_over_l']:.4f} l, "
                f"MuJoCo {worst['mujoco_delta_d_over_l']:.4f} l).")
        above = [m for m in good if m["omega"] > on]
        below = [m for m in good if m["omega"] < on]
        if above:
            sw = max(above, key=lambda m: _absmax(m["slip_diff"]))
            text += (" Above the onset slip time (each engine's own) differs by at most "
                     f"{_absmax(sw['slip_diff']):.1f} points (omega = {sw['omega']:g})" + _left_out(above) + ".")
        if below:
            sw = max(below, key=lambda m: _absmax(m["slip_diff"]))
            force = max((max(m.get("slip_force") or [0.0]) for m in below), default=0.0)
            text += (" Below it the hybrid orbit does not slip and MuJoCo's wheels "
                     + ("are not seen slipping either" if _absmax(sw["slip_diff"]) == 0 else
                        f"slip for up to {_absmax(sw['slip_diff']):.1f} % of the period (omega = {sw['omega']:g})")
                     + _left_out(below)
                     + f"; MuJoCo's friction sits at the cone for up to {force:.1f} % of the period there (near the "
                       "singular crossing: its contacts hold the wheels with the friction at its bound, the "
                       "three-method section has the verdict).")
        slow = max((p for p in study["mujoco"] if _ok(p) and p.get("periods")), key=lambda p: p["periods"],
                   default=None)
        if slow is not None:
            text += (f" MuJoCo's run takes the most periods to settle at omega = {slow['omega']:g} "
                     f"({slow['periods']} periods)")
            mu = {round(p["omega"], 9): max_multiplier(p.get("floquet")) for p in study["hybrid"] if _ok(p)}
            if mu.get(round(slow["omega"], 9)) is not None:
                text += f", where the hybrid orbit's largest |mu| is {mu[round(slow['omega'], 9)]:.4f}"
            text += "."
        shift = _equivalent_shift(worst, study["hybrid"])
        if shift is not None:
            text += (f" The largest gap, {worst['mujoco_delta_d_over_l'] - worst['hybrid_delta_d_over_l']:+.4f} l, "
                     f"is what the hybrid curve changes over an omega shift of {shift:+.3f} rad/s there.")
        out.append(text)
    if bad:
        def why(m: dict) -> str:
            if m["error"] or not m["mujoco_converged"]:
                return esc(m["error"] or "MuJoCo did not converge")
            return "no hybrid orbit there"

        out.append(f"MuJoCo points without a comparison ({len(bad)}): "
                   + "; ".join(f"omega = {m['omega']:g}: {why(m)}" for m in bad) + ".")
    return out


def other_gait_bullets(study: dict) -> list[str]:
    """The same search at the shifted circle and the ellipse: one orbit, or not."""
    out = []
    for s in study["others"]:
        n = len(s["orbits"])
        p = next((o for o in s["orbits"] if o["branch"] == "periodic"), None)
        txt = f"**{esc(s['gait'])}, omega = {s['omega']:g}** ({s['starts']} starts): "
        txt += ("a single orbit (confirmed)" if n == 1 else f"{n} orbits" if n else "no orbit")
        if p is not None:
            txt += (f"; the periodic branch has Delta d / l = {p['delta_d_over_l']:.6f}, "
                    f"basin {100 * p['basin']:.0f} %, slip {_slips(p['slip_percent'])} %")
        for o in s["orbits"]:
            if o["branch"] != "periodic":
                txt += f"; {esc(o['branch'])}: Delta d / l = {o['delta_d_over_l']:.6f}, basin {100 * o['basin']:.0f} %"
        if s["unresolved"]:
            txt += f"; {len(s['unresolved'])} start(s) unresolved ({esc(s['unresolved'][0][:80])})"
        out.append(txt + ".")
    return out


def circle_section(doc: Document, study: dict, fig: Path | None = None) -> None:
    """Write "The circle gait"; every number comes from ``study`` (snake_mj.studies.circle.circle_study)."""
    doc.heading("The circle gait")
    doc.para("The circle gait (alpha = 0, beta1 = beta2 = 0.3 pi; the paper's Figs. 3-4) crosses the singular "
             "line phi1 = phi2 with all wheels sticking, which the paper's integrator could not pass. Here it runs "
             "through the hybrid model (forced stick sets on their constraint manifold, the forces' limit at the "
             "crossing: docs/design.md) and MuJoCo over omega, with a multi-start search for coexisting orbits "
             "and a continuation in omega.")
    if fig is not None:
        doc.image(fig, "The circle gait's bifurcation diagram: Delta d / l (left), slip % per wheel (middle) and the "
                       "largest |Floquet multiplier| (right) against omega; line: the hybrid model's periodic branch; "
                       "squares: orbits of the multi-start search sized by basin; circles: MuJoCo (none where it "
                       "cannot resolve a wheel); dashed: slip onset; dotted: |mu| = 1 (right)")
    doc.bullets(branch_bullets(study))
    doc.bullets(engine_bullets(study))
    with doc.details("Coexisting orbits: the multi-start search and the continuation in omega"):
        doc.bullets(search_bullets(study))
        oth = other_gait_bullets(study)
        if oth:
            doc.para("The same search for the other gaits of the report (the single-orbit check):")
            doc.bullets(oth)
    doc.para(f"Points that failed or did not converge: {len(study['failed'])}"
             + (" (" + "; ".join(f"{esc(f['engine'])} omega = {f['omega']:g}: {esc(f['reason'])}"
                                 for f in study["failed"])
                + ")" if study["failed"] else "")
             + f". Study time {study['wall_s']:.1f} s ({study['computed']} searches and passes computed by this run, "
             "the rest reused from circle/orbits.json and the sweep files).")


def run_circle_stage(out: Path, robot, grid: str, jobs: int) -> tuple[dict, Path]:
    """The report's circle study (snake_mj.studies.circle on the report's grid) in OUT/circle and its figure."""
    from snake_mj.studies.circle import circle_study

    st = circle_study(out / "circle", robot=robot, grid=grid, jobs=jobs)
    return st, bifurcation_figure(st, out / "figures" / "circle_bifurcation.png")
