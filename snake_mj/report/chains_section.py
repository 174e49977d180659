"""The report's "Longer chains" section: chains of N = 2, 4, 5 links on a wave gait through both engines, its
figure, table, the stick-set evidence and the prose on why slip % is secondary for N >= 4 (issue 20, item 8)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analytic.robot import ChainParams
from snake_mj.report.comparison_section import agreement_table
from snake_mj.report.document import Document, esc
from snake_mj.report.plotting import legend_below, save, subplots
from snake_mj.studies.compare import CHAIN_PLANS, row_to_result
from snake_mj.studies.store import keyed_result
from snake_mj.studies.sweep import run_sweep


def chain_figure(chains: dict[int, dict], path: Path) -> Path:
    """Delta d / l vs omega, both engines, one column per chain; below it MuJoCo - analytic in percent."""
    fig, axs = subplots(2, len(chains), figsize=(4.6 * len(chains), 6.5), squeeze=False)
    for k, (n, c) in enumerate(chains.items()):
        top, bot = axs[0, k], axs[1, k]
        ok = [p for p in c["points"] if "error" not in p["difference"]]
        a_pts = [p for p in c["points"] if not p["analytic"]["error"]]  # converged: error is "" then
        m_pts = [p for p in c["points"] if not p["mujoco"]["error"]]
        top.plot([p["omega"] for p in a_pts], [p["analytic"]["delta_d_over_l"] for p in a_pts], "-", marker=".",
                 color="k", label="hybrid model")
        top.plot([p["omega"] for p in m_pts], [p["mujoco"]["delta_d_over_l"] for p in m_pts], "o", mfc="none",
                 color="tab:orange", label="MuJoCo")
        failed = len(c["points"]) - len(ok)
        g = c["gait"]
        title = f"N = {n}: beta = {g['beta']:g}, lag = {g['lag']:.4g}" + (f" ({failed} failed)" if failed else "")
        top.set(xlabel="omega [rad/s]", ylabel="Delta d / l", title=title)
        legend_below(top, ncol=2)
        rel = [p for p in ok if p["difference"]["delta_d_rel"] is not None]  # undefined where Delta d = 0
        bot.plot([p["omega"] for p in rel], [100 * p["difference"]["delta_d_rel"] for p in rel], "o-",
                 color="tab:blue")
        bot.axhline(0, color="k", lw=0.5)
        bot.set(xlabel="omega [rad/s]", ylabel="MuJoCo - hybrid model, Delta d [%]")
    fig.suptitle("Longer chains on the wave gait phi_j = beta sin(omega t - (j - 1) lag)")
    return save(fig, path)


def _stick_fractions(robot, gait, more_than: int = 3) -> dict[str, float]:
    """Percent of the measured period during which more than ``more_than`` wheels stick, per engine: sticking by
    Coulomb's law, friction inside the cone (the force split is what is indeterminate), so MuJoCo's force flags."""
    from snake_mj.studies.engines import run_periodic

    out = {}
    for eng, method in (("analytic", "transient"), ("mujoco", "fixed-point")):
        tr = run_periodic(eng, robot, gait, method=method).trajectory
        dt = np.diff(tr.t)
        at_bound = tr.slipping if tr.friction_at_bound is None else tr.friction_at_bound
        sticking = (~at_bound[:-1]).sum(axis=1)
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
    points = [(n, w) for n in chains if n >= 4
              for w in CHAIN_PLANS[n].grid("tiny" if grid == "tiny" else "default")[::2]]  # ends and middle
    key = {"what": "stick fractions", "version": 1, "more_than": StickFractions.more_than,
           "points": [[n, w, *StickFractions.identities(n, w)] for n, w in points]}
    found = keyed_result(out / "stick_fractions.json", key, lambda: _stick_fractions_of(points, jobs))
    notes["stick"] = {}
    for rec in found:
        notes["stick"].setdefault(rec.pop("n"), []).append(rec)
    return notes


@dataclass(frozen=True)
class StickFractions:
    """A point function (picklable) of the stick-set evidence: ``p`` = (N, omega) of CHAIN_PLANS[N] ->
    ``_stick_fractions`` there, both engines (a MuJoCo run and a hybrid transient: ~1 s)."""

    more_than = 3

    def __call__(self, p: tuple) -> dict:
        n, w = p
        plan = CHAIN_PLANS[n]
        return _stick_fractions(plan.robot, plan.gait(w), self.more_than)

    @staticmethod
    def identities(n: int, w: float) -> list[dict]:
        """What the point's result depends on: both engines' run identities (robot, gait, method, engine)."""
        from snake_mj.studies.engines import PeriodicPoint

        plan = CHAIN_PLANS[n]
        return [PeriodicPoint(eng, plan.robot, plan.gait(w), method=method).identity()
                for eng, method in (("analytic", "transient"), ("mujoco", "fixed-point"))]


def _stick_fractions_of(points: list[tuple], jobs: int) -> list[dict]:
    """{"n", "omega", "analytic", "mujoco"} (or "error": evidence only, so say why it is missing) at every point,
    in their order; the points run as a job of the report's cluster, as its sweeps do."""
    from snake_mj.studies.executor import PointPool

    got = {}
    with PointPool(StickFractions(), min(jobs, len(points)) if points else 1, quiet=True) as pool:
        for p, res, err in pool.results(points):
            got[p] = res if res is not None else {"error": err}
    return [{"n": n, "omega": w, **got[(n, w)]} for n, w in points]


def _range(vals: list[float], fmt: str = ".4f") -> str:
    lo, hi = min(vals), max(vals)
    return f"{lo:{fmt}}" if lo == hi else f"{lo:{fmt}} .. {hi:{fmt}}"


def chain_table(chains: dict[int, dict]) -> tuple[list[str], list[list]]:
    head = ["N", "beta [rad]", "lag [rad]", "omega [rad/s]", "points", "failed", "Delta d/l (hybrid)",
            "max |Delta d| diff [%]", "median |Delta d| diff [%]", "max |Delta theta| diff [rad]",
            "max slip % diff [points]", "wheels unresolved by MuJoCo"]
    rows = []
    for n, c in chains.items():
        s, g = c["summary"], c["gait"]
        om = [p["omega"] for p in c["points"]]
        dd = [p["analytic"]["delta_d_over_l"] for p in c["points"] if not p["analytic"].get("error")]
        rows.append([n, g["beta"], g["lag"], _range(om, "g"), s["points"], s["failed"],
                     _range(dd) if dd else None, 100 * s["delta_d_rel_max"] if "delta_d_rel_max" in s else None,
                     100 * s["delta_d_rel_median"] if "delta_d_rel_median" in s else None,
                     s.get("delta_theta_abs_max"), s.get("slip_percent_abs_max"), s.get("slip_unresolved")])
    return head, rows


def chain_section(doc: Document, chains: dict[int, dict], notes: dict, fig: Path,
                  three_link_slip: float | None = None) -> None:
    """The 'Longer chains' section: figure, agreement table, prose from the numbers, per-point tables."""
    doc.heading("Longer chains")
    doc.para("Chains of N links (link 0 the body link, analytic.robot) on the travelling wave phi_j = beta "
             "sin(omega t - (j - 1) lag), j = 1 .. N-1, through both engines over an omega sweep. The analytic "
             "engine uses the method named per chain below; a point that fails in either engine is listed with "
             "its reason. **Delta d is the primary measure here**, slip time a secondary one (why: below).")
    doc.image(fig, "Longer chains: Delta d / l of both engines (top) and MuJoCo minus the hybrid model in percent "
                   "(bottom)")
    doc.table(*chain_table(chains))
    bullets = []
    for n, c in chains.items():
        s, plan = c["summary"], CHAIN_PLANS[n]
        good = [p for p in c["points"] if "error" not in p["difference"]]
        what = (f"**N = {n}** ({plan.why}; hybrid model's method {c['analytic_method']}, {s['points']} omegas "
                f"{_range([p['omega'] for p in c['points']], 'g')} rad/s)")
        if not good:
            bullets.append(what + ": no point could be compared.")
        elif "delta_d_rel_max" not in s:  # the hybrid model does not move (Delta d below 1e-6 l at every point)
            bullets.append(what + ": Delta d is zero in the hybrid model at every omega; MuJoCo's differs by at most "
                           f"{s['delta_d_abs_max']:.2e} l.")
        else:
            worst = max((p for p in good if p["difference"]["delta_d_rel"] is not None),
                        key=lambda p: abs(p["difference"]["delta_d_rel"]))
            pairs = [(abs(x), i, p["omega"]) for p in good for i, x in enumerate(p["difference"]["slip_percent"])
                     if x is not None]  # wheels MuJoCo cannot resolve are left out, and counted
            lost = sum(x is None for p in good for x in p["difference"]["slip_percent"])
            slip_text = (f"Slip time differs by at most {max(pairs)[0]:.1f} points (wheel {max(pairs)[1]} at omega = "
                         f"{max(pairs)[2]:g})" if pairs else "No wheel's slip time could be compared")
            slip_text += f"; {lost} (point, wheel) pairs MuJoCo cannot resolve are left out." if lost else "."
            th = max(max(abs(p["analytic"]["delta_theta"]), abs(p["mujoco"]["delta_theta"])) for p in good)
            bullets.append(
                what + f": Delta d / l is {_range([p['analytic']['delta_d_over_l'] for p in good])} in the hybrid "
                f"model; MuJoCo differs by median {100 * s['delta_d_rel_median']:.3f} %, at most "
                f"{100 * s['delta_d_rel_max']:.3f} % (omega = {worst['omega']:g}: hybrid "
                f"{worst['analytic']['delta_d_over_l']:.5f} l, MuJoCo {worst['mujoco']['delta_d_over_l']:.5f} l). "
                f"|Delta theta| is at most {th:.1e} rad in either engine (zero by the gait's symmetry phi(t + T/2) "
                f"= -phi(t) on a chain whose wheels lie on its axis). " + slip_text)
        failed = [p for p in c["points"] if "error" in p["difference"]]
        if failed:
            bullets.append(f"**N = {n}**: {len(failed)} point(s) failed: " + "; ".join(
                f"omega = {p['omega']:g}: {esc(p['difference']['error'][:200])}" for p in failed))
    doc.bullets(bullets)
    u = notes.get("uniform2")
    if u:
        if u["delta_d_abs_max"] is None:
            doc.para("**N = 2, uniform chain**: the hybrid model failed at every omega: "
                     + "; ".join(f"{r['omega']:g}: {esc(r['error'][:80])}" for r in u["failed"]))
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
            parts.append(f"N = {n}, omega = {_range([v['omega'] for v in ok], 'g')}: at most {fa['analytic']:.1f} % "
                         f"of the period in the hybrid model (omega = {fa['omega']:g}), {fm['mujoco']:.1f} % in "
                         f"MuJoCo (omega = {fm['omega']:g})")
        parts += [f"N = {n}, omega = {v['omega']:g}: not measured ({esc(v['error'][:80])})" for v in bad]
    measured = "; ".join(parts) if parts else "(not measured in this run)"
    with doc.details("Why slip % is secondary for N >= 4"):
        doc.para("(1) Three sticking wheels already fix the body velocity (the shape is prescribed). When more than "
                 "three stick at once, the lateral forces are statically indeterminate and each engine picks its own "
                 "split (the hybrid model a solution of its constraint equations, MuJoCo whatever its soft contacts "
                 "settle to): the motion is the same, but which wheel reaches its Coulomb bound first, and so the "
                 "slip time per wheel, is not (models/README.md has a uniform 4-chain with lag 2 pi / 3 where Delta d "
                 "agrees and slip % does not).")
        doc.para("(2) MuJoCo sees a wheel slip only where it moves faster than its sticking wheels creep, and a "
                 "chain's wheels often slide slower than that: such a wheel is unresolved (its slip % null, with the "
                 "reason) and the tables leave it out; slip slower than the creep is invisible to MuJoCo (the "
                 "three-method section measures it). Delta d integrates the motion and has no floor.")
        doc.para("Measured here, more than three wheels stick together for " + measured + ". "
                 + (("On this gait that is a small part of the period. " if parts and worst_frac < 5.0 else "")
                    + (f"For the three-link robot, where (1) cannot occur, slip time differs by up to "
                       f"{three_link_slip:.1f} points (headline table), from (2) and soft contacts alone."
                       if three_link_slip is not None else "")))
    for n, c in chains.items():
        doc.heading(f"N = {n}: point by point", 3)
        with doc.details(f"N = {n}: every point's values"):
            doc.table(*agreement_table(c))
