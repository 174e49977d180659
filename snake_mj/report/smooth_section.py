"""The report's smooth-friction material: the convergence figure and a paragraph written from the numbers.

``convergence_figure(study, path)`` draws |Delta d error| and the slip % error against v_s (log-log) for
every case of a snake_mj.studies.smooth_convergence study, with the 1 % line; ``smooth_paragraph(study)``
is a short markdown paragraph stating what the run measured. Either takes the ConvergenceStudy or its
``as_dict()`` form (e.g. read back from JSON).
"""

from __future__ import annotations

from pathlib import Path

from snake_mj.report.plotting import legend_below, save, subplots


def _as_dict(study) -> dict:
    return study if isinstance(study, dict) else study.as_dict()


def _power(rate) -> str:
    """v_s^rate, or why there is no rate (fewer than two non-zero errors: e.g. no slip in either engine)."""
    return "(no rate: fewer than two non-zero errors)" if rate is None else f"v_s^{rate:.2f}"


def _label(c: dict) -> str:
    return f"{c['gait']}, omega = {c['omega']:g}"


def convergence_figure(study, path: Path) -> Path:
    """Two log-log panels against v_s: |relative Delta d / l error| in % (like every relative difference of the
    report) and the slip % error (percentage points)."""
    st = _as_dict(study)
    fig, (a0, a1) = subplots(1, 2, figsize=(10, 4))
    for c in st["cases"]:
        pts = c["points"]
        vs = [p["slip_velocity"] for p in pts]
        lab = f"{_label(c)} (slope {c['rate']:.2f})" if c["rate"] is not None else _label(c)
        a0.loglog(vs, [max(100 * abs(p["rel_error"]), 1e-14) for p in pts], "o-", label=lab)
        lab = f"{_label(c)} (slope {c['slip_rate']:.2f})" if c["slip_rate"] is not None else _label(c)
        a1.loglog(vs, [max(p["slip_error"], 1e-6) for p in pts], "s-", label=lab)
    a0.axhline(1.0, color="0.5", ls="--", lw=1, label="1 %")
    a0.set_xlabel("slip velocity v_s [m/s]")
    a0.set_ylabel("|Delta d / l smooth - hybrid| / hybrid [%]")
    a0.set_title("Delta d against the hybrid model")
    a1.set_xlabel("slip velocity v_s [m/s]")
    a1.set_ylabel("max over wheels |slip % smooth - hybrid| [points]")
    a1.set_title("slip % against the hybrid model")
    for ax in (a0, a1):
        ax.grid(True, which="both", alpha=0.3)
        legend_below(ax)
    return save(fig, Path(path))


def smooth_paragraph(study) -> str:
    """A short markdown paragraph from the study's numbers (no number in it is typed in by hand)."""
    st = _as_dict(study)
    cases = st["cases"]
    smallest = min(p["slip_velocity"] for c in cases for p in c["points"])
    largest = max(p["slip_velocity"] for c in cases for p in c["points"])
    parts = []
    for c in cases:
        last = min(c["points"], key=lambda p: p["slip_velocity"])
        at = ("never reached in the range" if c["vs_at_1pct"] is None else
              f"{c['vs_at_1pct']:.1e} m/s" + (" (extrapolated)" if c["vs_at_1pct_extrapolated"] else ""))
        parts.append(f"{_label(c)}: hybrid Delta d / l = {c['hybrid_delta_d_over_l']:.4f}, smooth "
                     f"{last['delta_d_over_l']:.4f} at v_s = {last['slip_velocity']:.0e} m/s "
                     f"(error {100 * last['rel_error']:+.2g} %, slip % off by at most {last['slip_error']:.2f} "
                     f"points); error ~ {_power(c['rate'])}, slip % error ~ {_power(c['slip_rate'])}; 1 % "
                     f"disagreement at v_s = {at}")
    bad = list(st.get("notes", []))

    def falls(c: dict, key: str) -> bool:
        pts = sorted(c["points"], key=lambda p: p["slip_velocity"])
        return abs(pts[0][key]) < abs(pts[-1][key])

    fall_d = [_label(c) for c in cases if falls(c, "rel_error")]
    fall_s = [_label(c) for c in cases if falls(c, "slip_error")]
    text = (f"**Smooth friction.** The smooth-friction engine (`--engine smooth`: lambda_i = -mu_i N_i v_i / "
            f"sqrt(v_i^2 + v_s^2), no stick-slip modes, a stiff integrator) was run at v_s = {largest:.0e} .. "
            f"{smallest:.0e} m/s and held against the hybrid model's periodic orbit. " + "; ".join(parts) + ". ")
    n = len(cases)
    text += (f"The Delta d error falls with v_s in {len(fall_d)} of {n} cases"
             + ("" if len(fall_d) == n else f" (only {', '.join(fall_d) or 'none'})")
             + f", the slip % error in {len(fall_s)} of {n}. ")
    if all(c["slip_rate"] is not None and c["rate"] is not None and c["slip_rate"] < c["rate"] for c in cases):
        text += ("Slip % converges more slowly than Delta d: the smooth law has no sharp stick/slip boundary, and "
                 "a wheel counts as slipping only above a threshold that itself shrinks with v_s "
                 "(analytic/smooth.py). ")
    if bad:
        text += "Not converged: " + "; ".join(bad) + ". "
    text += f"(Computed in {st['wall_s']:.0f} s.)"
    return text
