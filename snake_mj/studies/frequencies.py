"""Characteristic frequencies of a frequency sweep, located by root-finding on an engine.

The sweep grid only brackets them; each is then refined on the engine itself, on the lattice omega = k xtol
(integer k), so that the result does not depend on the grid that bracketed it: two studies that sweep
different grids of the same engine quote one value (issue 20, "one value per quantity").
- slip onsets and full slip (a yes/no question): bisection over k for the first lattice point where the
  predicate holds; the value is the middle of the lattice cell the switch lies in, good to xtol / 2;
- the reversal (d_p = 0): bisection over k for the lattice cell where d_p changes sign, then the linear
  interpolation of d_p in it (error O(xtol^2));
- the maxima of Delta d and kappa: golden-section search over k for the lattice maximum, then the vertex of
  the parabola through it and its two lattice neighbours.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence

from snake_mj.studies.executor import ClusterError

Evaluate = Callable[[float], dict]  # omega -> a `periodic --json` dict

FREQUENCY_KEYS = ("slip_onset", "all_slip_onset", "center_full_slip", "reversal", "max_delta_d", "max_kappa")
#: Each frequency with its definition, as tables and prose quote it.
FREQUENCY_LABELS = {
    "slip_onset": "slip onset (some wheel's friction reaches mu_i N_i)",
    "all_slip_onset": "all-slip onset (every wheel slips during the period)",
    "center_full_slip": "full slip (wheel 0 slips >= 99.5 % of the period)",
    "reversal": "reversal (d_p = 0)",
    "max_delta_d": "largest Delta d",
    "max_kappa": "largest |kappa|",
}


def _ok(r: dict) -> bool:
    return bool(r.get("converged")) and not r.get("error")


def _num(r: dict, k: str) -> float:
    if k.startswith("slip_percent_"):  # null where a soft engine cannot resolve the wheel's slip
        x = r["slip_percent"][int(k[len("slip_percent_"):])]
        return math.nan if x is None else float(x)
    return float(r[k])


#: Where a predicate switches, the value on the lattice (its cell's middle): FULL_SLIP_PERCENT and the others
#: are defined once here and quoted with their definition wherever they are used.
FULL_SLIP_PERCENT = 99.5  # "wheel 0 slips the whole period": >= 99.5 % of it (a fixed-step engine loses a step
#                           or two at each slip reversal, so every engine is held to this one bar)


#: The lattice step xtol [rad/s] on which each engine's frequencies are located: fine where a point is cheap (the
#: hybrid model's fixed point, ~10 ms), coarser where it is not (a MuJoCo or time-stepping point, ~1 s). Every
#: study of an engine uses its step, so each quantity has one value across the report.
FREQUENCY_XTOL = {"analytic": 1e-4, "smooth": 2e-3, "timestep": 2e-3, "mujoco": 2e-3}


def frequency_xtol(engine: str) -> float:
    """The lattice step of ``engine``'s characteristic frequencies (FREQUENCY_XTOL)."""
    return FREQUENCY_XTOL[engine]


def _cell(lo: float, hi: float, h: float) -> tuple[int, int]:
    """The lattice indices (i, j), i h <= lo and j h >= hi, of a grid bracket [lo, hi]."""
    return math.floor(lo / h + 1e-9), math.ceil(hi / h - 1e-9)


def _bisect(pred: Callable[[float], bool], lo: float, hi: float, xtol: float) -> float:
    """pred(lo) False, pred(hi) True -> the middle of the lattice cell ((k - 1) xtol, k xtol] in which it switches,
    k the first lattice index where pred holds (monotone between lo and hi): the same for every bracket."""
    i, j = _cell(lo, hi, xtol)  # pred(i xtol) False, pred(j xtol) True: monotone beyond the grid points
    while j - i > 1:
        mid = (i + j) // 2
        if pred(mid * xtol):
            j = mid
        else:
            i = mid
    return (j - 0.5) * xtol


def _lattice_root(f: Callable[[float], float], lo: float, hi: float, xtol: float) -> float:
    """f(lo) f(hi) < 0 -> the root by bisection over the lattice cell where f changes sign, then linear
    interpolation of f in that cell (the same for every bracket holding one sign change)."""
    i, j = _cell(lo, hi, xtol)
    fi, fj = f(i * xtol), f(j * xtol)
    if fi == 0.0:
        return i * xtol
    while j - i > 1:
        mid = (i + j) // 2
        fm = f(mid * xtol)
        if fm == 0.0:
            return mid * xtol
        if (fm < 0) == (fi < 0):
            i, fi = mid, fm
        else:
            j, fj = mid, fm
    return (i + fi / (fi - fj)) * xtol


def _lattice_peak(f: Callable[[float], float], lo: float, hi: float, xtol: float) -> float:
    """The maximum of a unimodal f on [lo, hi]: golden-section search over the lattice indices for the lattice
    maximum k, then the vertex of the parabola through f at k - 1, k, k + 1 (the same for every bracket)."""
    i, j = _cell(lo, hi, xtol)
    memo: dict[int, float] = {}

    def g(k: int) -> float:
        if k not in memo:
            memo[k] = f(k * xtol)
        return memo[k]

    r = (math.sqrt(5.0) - 1.0) / 2.0
    while j - i > 3:
        a, b = j - round(r * (j - i)), i + round(r * (j - i))
        if a >= b:
            a, b = (i + j) // 2, (i + j) // 2 + 1
        if g(a) < g(b):
            i = a
        else:
            j = b
    k = max(range(i, j + 1), key=g)
    y0, y1, y2 = g(k - 1), g(k), g(k + 1)
    den = y0 - 2.0 * y1 + y2
    if y0 > y1 or y2 > y1 or den >= 0:  # not a lattice maximum (the bracket's end): no vertex to fit
        return k * xtol
    return (k + 0.5 * (y0 - y2) / den) * xtol


def _first_switch(omegas: Sequence[float], flags: Sequence[bool]) -> tuple[float, float] | None:
    for a, b, fa, fb in zip(omegas, omegas[1:], flags, flags[1:]):
        if not fa and fb:
            return a, b
    return None


class _Stopped(Exception):
    """Raised in a search thread whose caller has left (characteristic_frequencies' ``parallel``)."""


class RefinementError(RuntimeError):
    """A refinement evaluation failed or did not converge: the frequency is not located."""


def onset_slip(r: dict) -> list[float]:
    """The slip % per wheel a slip onset or full slip is read from: Coulomb's events are the friction force
    reaching, or staying at, its bound. In the rigid engines that is the instant the wheel moves (slip_percent);
    MuJoCo's slowest slip hides under its contacts' creep, so its events are read from its friction-at-the-cone
    count (slip_percent_force) where the result has one (docs/design.md, "Slip %: one meaning")."""
    force = r.get("slip_percent_force")
    return r["slip_percent"] if force is None else force


def characteristic_frequencies(evaluate: Evaluate, points: Sequence[dict], xtol: float = 1e-4,
                               slip_eps: float = 1e-6, flat_tol: float = 1e-6,
                               full_slip_percent: float = FULL_SLIP_PERCENT,
                               failures: dict[str, str] | None = None, parallel: int = 1) -> dict[str, float | None]:
    """Frequencies of a sweep (each point a dict with "omega" and the periodic --json keys).

    slip_onset: lowest omega where some wheel slips (slip % > slip_eps, read by :func:`onset_slip`).
    all_slip_onset: lowest omega where every wheel slips during the period.
    center_full_slip: lowest omega where wheel 0 slips the whole period (>= full_slip_percent, FULL_SLIP_PERCENT
        = 99.5 % of it for every engine: a time-stepping engine loses a step or two at each slip reversal).
    reversal: omega where d_p changes sign (the first sign change on the grid).
    max_delta_d, max_kappa: where Delta d / l and kappa peak (interior grid maximum, refined).
    None where the sweep range holds no such frequency (or the curve is flat to within flat_tol),
    or where a refinement evaluation failed or did not converge: then ``failures[key]`` says why.
    Refinement never uses a non-converged result.
    parallel: how many of these searches run at once, each in its own thread (``evaluate`` must then be safe to
        call from several threads: compare.CachedEvaluate on a PointPool is). The searches are independent, so the
        result is the same for any value: each is a deterministic sequence of evaluations. On an engine whose points
        take a second (MuJoCo) one search after another left a core idle: 23 s on one core for the shifted circle.
    """
    failures = {} if failures is None else failures
    pts = sorted((p for p in points if _ok(p)), key=lambda p: p["omega"])
    om = [float(p["omega"]) for p in pts]
    out: dict[str, float | None] = {k: None for k in FREQUENCY_KEYS}
    if len(pts) < 3:
        return out
    cache: dict[float, dict] = {}
    stopped = threading.Event()  # set when the caller leaves: a search still running ends at its next evaluation

    def ev(w: float) -> dict:
        if stopped.is_set():
            raise _Stopped
        if w not in cache:
            try:
                cache[w] = evaluate(w)
            except ClusterError:  # the cluster failed, not the point: the job stops (as a sweep's does)
                raise
            except Exception as exc:
                cache[w] = {"converged": False, "error": f"{type(exc).__name__}: {exc}"}
        r = cache[w]
        if not _ok(r):
            raise RefinementError(f"omega = {w:.6g}: {r.get('error') or 'not converged'}")
        return r

    searches: list[tuple[str, Callable[[], float]]] = []  # (key, search), run below: side by side where parallel > 1
    found: dict[str, str] = {}

    def run(key: str, fn: Callable[[], float]) -> None:
        try:
            out[key] = fn()
        except RefinementError as exc:
            out[key] = None
            found[key] = str(exc)
        except _Stopped:
            pass

    def slip(r: dict) -> list[float]:
        return [float(s) for s in onset_slip(r)]

    preds = {
        "slip_onset": lambda r: max(slip(r)) > slip_eps,
        "all_slip_onset": lambda r: min(slip(r)) > slip_eps,
        "center_full_slip": lambda r: slip(r)[0] >= full_slip_percent,
    }
    for key, pred in preds.items():
        br = _first_switch(om, [pred(p) for p in pts])
        if br:
            searches.append((key, lambda pred=pred, br=br: _bisect(lambda w: pred(ev(w)), br[0], br[1], xtol)))
    dp = [float(p["d_p_over_l"]) for p in pts]
    for a, b, fa, fb in zip(om, om[1:], dp, dp[1:]):
        if fa == 0.0:
            out["reversal"] = a
            break
        if fa * fb < 0:
            searches.append(("reversal", lambda a=a, b=b: _lattice_root(lambda w: ev(w)["d_p_over_l"], a, b, xtol)))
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
                return _lattice_peak(lambda w: sign(ev(w)[col]), om[i - 1], om[i + 1], xtol)

            searches.append((key, peak))
    if parallel > 1 and len(searches) > 1:
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(max_workers=min(parallel, len(searches)), thread_name_prefix="frequency-search")
        try:
            for f in [pool.submit(run, key, fn) for key, fn in searches]:
                f.result()
        finally:  # a stop (a signal raised here, in the caller's thread) does not wait for the searches in flight,
            stopped.set()  # which end at their next evaluation (the one under way is the evaluator's to stop)
            pool.shutdown(wait=False, cancel_futures=True)
    else:
        for key, fn in searches:
            run(key, fn)
    failures.update((k, found[k]) for k in FREQUENCY_KEYS if k in found)  # in one order, whatever finished first
    return out
