"""Characteristic frequencies of a frequency sweep, located by root-finding on an engine.

The sweep grid only brackets them; each is then refined on the engine itself: bisection for
slip onsets (a yes/no question), Brent's method for the reversal (d_p = 0), bounded Brent
minimisation for the maxima of Delta d and kappa.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

Evaluate = Callable[[float], dict]  # omega -> a `periodic --json` dict

FREQUENCY_KEYS = ("slip_onset", "all_slip_onset", "center_full_slip", "reversal", "max_delta_d", "max_kappa")


def _ok(r: dict) -> bool:
    return bool(r.get("converged")) and not r.get("error")


def _num(r: dict, k: str) -> float:
    if k.startswith("slip_percent_"):
        return float(r["slip_percent"][int(k[-1])])
    return float(r[k])


def _bisect(pred: Callable[[float], bool], lo: float, hi: float, xtol: float) -> float:
    """pred(lo) False, pred(hi) True -> the switching point to within xtol."""
    while hi - lo > xtol:
        mid = 0.5 * (lo + hi)
        if pred(mid):
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def _first_switch(omegas: Sequence[float], flags: Sequence[bool]) -> tuple[float, float] | None:
    for a, b, fa, fb in zip(omegas, omegas[1:], flags, flags[1:]):
        if not fa and fb:
            return a, b
    return None


class RefinementError(RuntimeError):
    """A refinement evaluation failed or did not converge: the frequency is not located."""


def onset_slip(r: dict) -> list[float]:
    """The slip % per wheel a slip onset or full slip is read from: Coulomb's events are the friction force
    reaching, or staying at, its bound. In the rigid engines that is the instant the wheel moves (slip_percent);
    MuJoCo's slowest slip hides under its contacts' creep, so its events are read from its friction-at-the-cone
    count (slip_percent_force) where the result has one (docs/design.md, "Slip %: one meaning")."""
    return r.get("slip_percent_force") or r["slip_percent"]


def characteristic_frequencies(evaluate: Evaluate, points: Sequence[dict], xtol: float = 1e-4,
                               slip_eps: float = 1e-6, flat_tol: float = 1e-6,
                               full_slip_percent: float = 100.0 - 1e-6,
                               failures: dict[str, str] | None = None) -> dict[str, float | None]:
    """Frequencies of a sweep (each point a dict with "omega" and the periodic --json keys).

    slip_onset: lowest omega where some wheel slips (slip % > slip_eps, read by :func:`onset_slip`).
    all_slip_onset: lowest omega where every wheel slips during the period.
    center_full_slip: lowest omega where wheel 0 slips the whole period (>= full_slip_percent; a
        time-stepping engine loses a step or two at each slip reversal, so it needs a lower bar).
    reversal: omega where d_p changes sign (the first sign change on the grid).
    max_delta_d, max_kappa: where Delta d / l and kappa peak (interior grid maximum, refined).
    None where the sweep range holds no such frequency (or the curve is flat to within flat_tol),
    or where a refinement evaluation failed or did not converge: then ``failures[key]`` says why.
    Refinement never uses a non-converged result.
    """
    failures = {} if failures is None else failures
    pts = sorted((p for p in points if _ok(p)), key=lambda p: p["omega"])
    om = [float(p["omega"]) for p in pts]
    out: dict[str, float | None] = {k: None for k in FREQUENCY_KEYS}
    if len(pts) < 3:
        return out
    cache: dict[float, dict] = {}

    def ev(w: float) -> dict:
        if w not in cache:
            try:
                cache[w] = evaluate(w)
            except Exception as exc:
                cache[w] = {"converged": False, "error": f"{type(exc).__name__}: {exc}"}
        r = cache[w]
        if not _ok(r):
            raise RefinementError(f"omega = {w:.6g}: {r.get('error') or 'not converged'}")
        return r

    def guarded(key: str, fn: Callable[[], float]) -> None:
        try:
            out[key] = fn()
        except RefinementError as exc:
            out[key] = None
            failures[key] = str(exc)

    def slip(r: dict) -> list[float]:
        return [float(s) for s in onset_slip(r)]

    from scipy.optimize import brentq, minimize_scalar  # here: importing scipy.optimize costs every command 0.6 s

    preds = {
        "slip_onset": lambda r: max(slip(r)) > slip_eps,
        "all_slip_onset": lambda r: min(slip(r)) > slip_eps,
        "center_full_slip": lambda r: slip(r)[0] >= full_slip_percent,
    }
    for key, pred in preds.items():
        br = _first_switch(om, [pred(p) for p in pts])
        if br:
            guarded(key, lambda pred=pred, br=br: _bisect(lambda w: pred(ev(w)), br[0], br[1], xtol))
    dp = [float(p["d_p_over_l"]) for p in pts]
    for a, b, fa, fb in zip(om, om[1:], dp, dp[1:]):
        if fa == 0.0:
            out["reversal"] = a
            break
        if fa * fb < 0:
            guarded("reversal", lambda a=a, b=b: brentq(lambda w: ev(w)["d_p_over_l"], a, b, xtol=xtol))
            break
    # |kappa|: a gait turning clockwise has negative kappa; its curvature is largest where |kappa| is.
    for key, col in (("max_delta_d", "delta_d_over_l"), ("max_kappa", "kappa")):
        sign = (lambda v: abs(v)) if col == "kappa" else (lambda v: v)
        vals = [sign(float(p[col])) for p in pts]
        if max((abs(v) for v in vals if math.isfinite(v)), default=0.0) < flat_tol:
            continue  # e.g. kappa of a symmetric gait: zero up to noise, no maximum to locate
        finite = [v if math.isfinite(v) else -math.inf for v in vals]
        i = max(range(len(finite)), key=finite.__getitem__)
        if 0 < i < len(pts) - 1 and math.isfinite(finite[i]):
            def peak(col=col, sign=sign, i=i) -> float:
                res = minimize_scalar(lambda w: -sign(ev(w)[col]), bounds=(om[i - 1], om[i + 1]),
                                      method="bounded", options={"xatol": xtol})
                return float(res.x)

            guarded(key, peak)
    return out
