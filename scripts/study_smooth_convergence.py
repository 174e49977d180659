"""Study: does the smooth-friction engine converge to the hybrid model as the slip velocity v_s -> 0?

For the shifted circle at omega = 3.6 and 10 rad/s and the ellipse at 4.8 (the paper's robot) it prints,
per v_s, Delta d / l of the smooth engine (regularised Coulomb law), its relative error against the hybrid
model's fixed point, the slip % of each wheel and the largest slip % error; then per case the fitted
convergence rates (log-log slopes) and the v_s at which Delta d disagrees by 1 %.
(snake_mj.studies.smooth_convergence; the report's section: snake_mj.report.smooth_section.)

    python scripts/study_smooth_convergence.py            # default grid, 1e-3 .. 1e-6 m/s (~20 s)
    python scripts/study_smooth_convergence.py --full     # half decades from 1e-2 m/s
    python scripts/study_smooth_convergence.py --circle   # also the circle gait at omega = 6
    python scripts/study_smooth_convergence.py --json out.json --figure fig.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from snake_mj.studies.smooth_convergence import circle_limit, smooth_convergence


def _fmt_slip(s) -> str:
    return "[" + ", ".join(f"{x:5.1f}" for x in s) + "]"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--full", action="store_true", help="half-decade grid from 1e-2 m/s")
    p.add_argument("--circle", action="store_true", help="also the circle gait at omega = 6 (item 4)")
    p.add_argument("--json", default=None, metavar="FILE", help="write the study as JSON")
    p.add_argument("--figure", default=None, metavar="PNG", help="draw the convergence figure")
    a = p.parse_args(argv)
    st = smooth_convergence(full=a.full)
    for c in st.cases:
        print(f"\n{c.gait}, omega = {c.omega} rad/s: hybrid Delta d / l = {c.hybrid_delta_d_over_l:.6f}, "
              f"slip % = {_fmt_slip(c.hybrid_slip_percent)}")
        print(f"  {'v_s [m/s]':>10} {'Delta d / l':>12} {'rel. error':>11} {'slip %':>22} {'slip err':>9} "
              f"{'periods':>7} {'wall s':>7}")
        for q in c.points:
            flag = "" if q.converged else "  (not converged)"
            print(f"  {q.slip_velocity:10.2e} {q.delta_d_over_l:12.6f} {q.rel_error:11.2e} "
                  f"{_fmt_slip(q.slip_percent):>22} {q.slip_error:9.3f} {q.periods:7d} {q.wall_s:7.2f}{flag}")
        at = "n/a" if c.vs_at_1pct is None else f"{c.vs_at_1pct:.2e} m/s" + (
            " (extrapolated)" if c.vs_at_1pct_extrapolated else "")
        print(f"  rate: Delta d error ~ v_s^{c.rate:.2f}, slip % error ~ v_s^{c.slip_rate:.2f}; "
              f"1 % disagreement at v_s = {at}")
    print(f"\n{st.wall_s:.1f} s in all")
    out = {"convergence": st.as_dict()}
    if a.circle:
        cl = circle_limit()
        h = cl.hybrid
        print(f"\ncircle gait, omega = {cl.omega}: hybrid Delta d / l = {h['delta_d_over_l']:.6f} "
              f"(converged {h['converged']}), slip % = {_fmt_slip(h['slip_percent'])}")
        for q in cl.points:
            print(f"  v_s = {q.slip_velocity:8.1e}: Delta d / l = {q.delta_d_over_l:.6f} ({q.rel_error:+.2e}), "
                  f"slip % = {_fmt_slip(q.slip_percent)}, converged {q.converged}")
        out["circle"] = cl.as_dict()
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1, allow_nan=False))
    if a.figure:
        from snake_mj.report.smooth_section import convergence_figure

        convergence_figure(st, Path(a.figure))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
