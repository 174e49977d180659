"""The circle gait's bifurcation diagram (issue 12): every periodic orbit against omega, in both engines.

The circle gait (alpha = 0, beta1 = beta2 = 0.3 pi; the paper's Figs. 3-4) through the hybrid model and
MuJoCo, and the search for coexisting orbits (analytic.poincare.all_orbits) that says whether the branch
`snake periodic` returns is the only one:

  hybrid sweep     `snake periodic` (the orbit reached from the paper's initial condition: "branch" =
                   "periodic") over omega 0.5..10 (grid "tiny": 3 points, "default": 0.25 steps, "full": 0.05);
  MuJoCo sweep     its own run from the same initial condition, on a coarser grid (default 1..10 step 1);
  slip onset       from the last no-slip point omega_0 by the omega^2 law of Appendix A (on the no-slip orbit
                   Lambda ~ omega^2): omega* = omega_0 / sqrt(max_i u_i), u_i = max |lambda_i| / (mu_i N_i)
                   (``friction_usage``); checked by two runs at omega* (1 -+ 1e-3);
  orbit searches   all_orbits (multi-start over the Poincare section, mirror images, basin shares) at a few
                   frequencies (below the onset, just above it, 6, 8, 10; more and with more starts on "full");
  continuation     natural-parameter continuation along the hybrid grid: the periodic branch's section state
                   at the lowest (highest) omega used as the start at the next (previous) grid point, and so on,
                   and every orbit the searches found off the periodic branch followed both ways from where it
                   was found, until it reaches the periodic branch or no longer converges (where it folds or
                   ends); a continued orbit that differs from the periodic branch is a coexisting orbit;
  other gaits      the same search at the shifted circle (3.6, 10 rad/s) and the ellipse (4.8 rad/s).

Resumable: the sweeps are run_sweep CSVs (OUT/hybrid.csv, OUT/mujoco.csv); every search and continuation is
cached in OUT/orbits.json under a key holding the settings it was made with (robot, gait, omega, starts,
seed, tol, CACHE_VERSION), so a rerun with the same settings recomputes nothing and changed settings are
recomputed. Nothing is dropped: a point that failed or did not converge is kept with its reason.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analytic.gaits import preset_gait
from analytic.robot import Robot, RobotParams, robot_identity
from snake_mj.studies.compare import json_safe, row_to_result, slip_difference
from snake_mj.studies.engines import PeriodicPoint
from snake_mj.studies.store import (
    SLIP_RANGE,
    FileLock,
    atomic_write_text,
    check_output_dir,
    floquet_list_ok,
    is_number,
    number_list,
)
from snake_mj.studies.sweep import columns_for, frange, run_sweep

GRIDS = ("tiny", "default", "full")
#: Bump when a search's or a continuation's result would change (the cache keys carry it).
CACHE_VERSION = 3  # 3: slip % as motion in MuJoCo, slip_percent_common in the orbit records
#: Two orbits at one omega are "the same" when Delta d / l, Delta theta and every slip % agree to this.
SAME_ORBIT = 1e-6
#: The section tolerance of every fixed point here (periodic_fixed_point's default).
TOL = 1e-8


@dataclass(frozen=True)
class CirclePlan:
    """What a circle study runs on one grid: the omega grids, the search frequencies (the point just above
    the slip onset is added once the onset is known), the starts per search, the other gaits' searches."""

    hybrid: tuple[float, ...]
    mujoco: tuple[float, ...]
    search: tuple[float, ...]
    starts: int
    others: tuple[tuple[str, float], ...]
    other_starts: int
    above_onset: bool = True
    continuation: bool = True


PLANS = {
    "tiny": CirclePlan(hybrid=(2.0, 8.0, 10.0), mujoco=(2.0, 10.0), search=(2.0, 8.0), starts=2,
                       others=(("ellipse", 4.8),), other_starts=2, above_onset=False),
    "default": CirclePlan(hybrid=tuple(frange(0.5, 10.0, 0.25)), mujoco=(0.5,) + tuple(frange(1.0, 10.0, 1.0)),
                          search=(5.0, 6.0, 8.0, 10.0), starts=8,
                          others=(("shifted-circle", 3.6), ("shifted-circle", 10.0), ("ellipse", 4.8)),
                          other_starts=8),
    "full": CirclePlan(hybrid=tuple(frange(0.5, 10.0, 0.05)), mujoco=tuple(frange(0.5, 10.0, 0.5)),
                       search=(2.0, 5.0, 5.5, 6.0, 6.5, 7.0, 8.0, 9.0, 10.0), starts=32,
                       others=(("shifted-circle", 3.6), ("shifted-circle", 10.0), ("ellipse", 4.8)),
                       other_starts=32),
}


def plan_for(grid: str) -> CirclePlan:
    if grid not in PLANS:
        raise ValueError(f"unknown grid {grid!r}; choose one of {', '.join(GRIDS)}")
    return PLANS[grid]


# ---- orbits as plain JSON ------------------------------------------------------------------------


def orbit_record(res, extra: dict | None = None, robot: Robot | None = None) -> dict:
    """A PeriodicResult of the hybrid model as the study's JSON record of one orbit; with ``robot``, also its slip %
    at the common floor (slip_percent_common: what MuJoCo's slip % is compared with)."""
    from analytic.metrics import common_slip_percent

    m = res.metrics
    rec = {"omega": float(res.omega), "delta_d_over_l": float(m.delta_d_over_l), "delta_theta": float(m.delta_theta),
           "slip_percent": [float(s) for s in m.slip_percent],
           "slip_percent_common": None if robot is None else common_slip_percent(res, robot.length_scale),
           "floquet": res.info.get("floquet"),
           "stable": res.info.get("stable"), "section_mode": list(res.info.get("section_mode", [])),
           "section_state": res.info.get("section_state"), "coulomb_violation": res.info.get("coulomb_violation"),
           "method": res.info.get("method"), "converged": bool(res.converged)}
    rec.update(extra or {})
    return rec


def same_orbit(a: dict, b: dict, tol: float = SAME_ORBIT) -> bool:
    """Whether two orbit records at one omega are one orbit: Delta d / l, Delta theta and slip % within tol."""
    if None in (a.get("delta_d_over_l"), b.get("delta_d_over_l")):
        return False
    if abs(a["delta_d_over_l"] - b["delta_d_over_l"]) > tol or abs(a["delta_theta"] - b["delta_theta"]) > tol:
        return False
    return all(abs(x - y) <= 1e3 * tol for x, y in zip(a["slip_percent"], b["slip_percent"]))  # slip in %


def max_multiplier(floquet) -> float | None:
    """max |mu| of a Floquet list (reals or [re, im]); None without one."""
    if not floquet:
        return None
    return max(math.hypot(*m) if isinstance(m, list) else abs(m) for m in floquet)


def search_orbits(robot: Robot, gait: str, omega: float, starts: int, seed: int = 0) -> dict:
    """all_orbits at one point as JSON: every orbit with its basin, symmetry, mirror and branch label."""
    from analytic.poincare import all_orbits

    t0 = time.perf_counter()
    found = all_orbits(robot, preset_gait(gait, omega), n_starts=starts, seed=seed, tol=TOL)
    orbits = []
    for k, (res, extra) in enumerate(found["orbits"]):
        label = "periodic" if k == found["periodic_branch"] else f"start-{k}"
        orbits.append(orbit_record(res, {"basin": extra["basin"], "branch": label,
                                         **{key: extra[key] for key in ("symmetric", "mirror", "mirror_of")
                                            if key in extra}}, robot))
    return {"gait": gait, "omega": omega, "starts": starts, "seed": seed, "orbits": orbits,
            "unresolved": list(found["unresolved"]), "symmetric_gait": found["symmetric_gait"],
            "wall_s": round(time.perf_counter() - t0, 3)}


def _fixed_point(robot: Robot, omega: float, start: dict | None) -> dict:
    """The circle's orbit at omega from the paper's initial condition (start None) or from a section state."""
    from analytic.hybrid import HybridSimulationError
    from analytic.poincare import periodic_fixed_point

    kw = {} if start is None else {"xi0": np.array(start["section_state"]), "mode0": tuple(start["section_mode"]),
                                   "transient_periods": 1}
    try:
        res = periodic_fixed_point(robot, preset_gait("circle", omega), TOL, **kw)
    except HybridSimulationError as exc:
        return {"omega": omega, "converged": False, "reason": f"HybridSimulationError: {exc}"}
    if not res.converged:
        return {"omega": omega, "converged": False,
                "reason": res.info.get("reason") or f"not converged (residual {res.info.get('residual')})"}
    return orbit_record(res, robot=robot)


def continue_orbit(robot: Robot, omegas: Sequence[float], from_omega: float, start: dict,
                   periodic: dict[float, dict], direction: int, stop_on_join: bool) -> list[dict]:
    """Natural-parameter continuation from the orbit ``start`` at ``from_omega`` along the grid points of
    ``omegas`` beyond it in ``direction`` (+1 up, -1 down), one at a time, each orbit the start of the next
    fixed point.

    Each step's record says whether the orbit reached is the periodic branch there (``on_periodic``: same
    Delta d, Delta theta and slip % as ``periodic[omega]``). The branch ends where a step fails (its reason
    kept) or, with ``stop_on_join``, where it reaches the periodic branch.
    """
    ahead = sorted((w for w in omegas if direction * (w - from_omega) > 1e-9), key=lambda w: direction * w)
    steps, cur = [], start
    for w in ahead:
        rec = _fixed_point(robot, w, cur)
        ref = periodic.get(round(w, 9))
        rec["on_periodic"] = bool(rec.get("converged") and ref is not None and same_orbit(rec, ref))
        steps.append(rec)
        if not rec.get("converged") or (stop_on_join and rec["on_periodic"]):
            break
        cur = rec
    return steps


# ---- the cache -----------------------------------------------------------------------------------


#: slip % is a share of the period: [0, 100], 1e-9 over for the rounding of a sum of time steps (as the store's rows).
_SLIP = (0.0, SLIP_RANGE[1])


def _first_bad(rec: dict, checks: Sequence[tuple[str, bool]]) -> str:
    """ "KEY is VALUE" for the first failed (key, ok) check, or ""."""
    bad = next((k for k, ok in checks if not ok), None)
    return "" if bad is None else f"{bad} is {str(rec.get(bad))[:60]}"


def orbit_problem(o, n_links: int) -> str:
    """Why ``o`` is not a record :func:`orbit_record` (or, not converged, :func:`_fixed_point`) writes for a chain of
    ``n_links`` wheels, or "": finite numbers, Delta d >= 0, slip % in [0, 100] per wheel, section modes -1 / 0 / 1."""
    if not isinstance(o, dict):
        return "not a record"
    if not isinstance(o.get("converged"), bool):
        return _first_bad(o, [("converged", False)])
    if not o["converged"]:
        return _first_bad(o, [("omega", is_number(o.get("omega"), 0.0)), ("reason", isinstance(o.get("reason"), str))])
    mode = o.get("section_mode")
    return _first_bad(o, [
        ("omega", is_number(o.get("omega"), 0.0)), ("delta_d_over_l", is_number(o.get("delta_d_over_l"), 0.0)),
        ("delta_theta", is_number(o.get("delta_theta"))), ("slip_percent", number_list(o.get("slip_percent"),
                                                                                      n_links, *_SLIP)),
        ("slip_percent_common", o.get("slip_percent_common") is None
         or number_list(o["slip_percent_common"], n_links, *_SLIP)),
        ("floquet", o.get("floquet") is None or floquet_list_ok(o["floquet"])),
        ("stable", o.get("stable") is None or isinstance(o["stable"], bool)),
        ("section_mode", isinstance(mode, list) and all(type(m) is int and m in (-1, 0, 1) for m in mode)),
        ("section_state", o.get("section_state") is None or number_list(o["section_state"])),
        ("coulomb_violation", o.get("coulomb_violation") is None or is_number(o["coulomb_violation"])),
        ("method", o.get("method") is None or isinstance(o["method"], str))])


def _steps_problem(steps, n_links: int) -> str:
    """Why ``steps`` is not a list of :func:`continue_orbit` steps (orbit records with ``on_periodic``), or ""."""
    if not isinstance(steps, list):
        return "steps are not a list"
    for k, st in enumerate(steps):
        why = orbit_problem(st, n_links) or _first_bad(st, [("on_periodic", isinstance(st.get("on_periodic"), bool))])
        if why:
            return f"step {k}: {why}"
    return ""


def _search_problem(rec: dict, settings: dict, n_links: int) -> str:
    """Why ``rec`` is not what :func:`search_orbits` returns for ``settings``, or ""."""
    why = _first_bad(rec, [
        ("gait", rec.get("gait") == settings.get("gait")),
        ("omega", is_number(rec.get("omega")) and abs(rec["omega"] - settings.get("omega", math.nan)) <= 1e-9),
        ("starts", rec.get("starts") == settings.get("starts")), ("seed", rec.get("seed") == settings.get("seed")),
        ("orbits", isinstance(rec.get("orbits"), list)),
        ("unresolved", isinstance(rec.get("unresolved"), list) and all(isinstance(u, str) for u in rec["unresolved"])),
        ("symmetric_gait", isinstance(rec.get("symmetric_gait"), bool)), ("wall_s", is_number(rec.get("wall_s"), 0.0))])
    if why:
        return why
    for k, o in enumerate(rec["orbits"]):
        why = orbit_problem(o, n_links) or _first_bad(o, [
            ("converged", o["converged"]), ("basin", is_number(o.get("basin"), 0.0, 1.0)),
            ("branch", isinstance(o.get("branch"), str)),
            ("symmetric", "symmetric" not in o or isinstance(o["symmetric"], bool)),
            ("mirror", "mirror" not in o or type(o["mirror"]) in (int, str)),
            ("mirror_of", o.get("mirror_of") is None or type(o["mirror_of"]) is int)])
        if why:
            return f"orbit {k}: {why}"
    return ""


def _onset_problem(rec: dict, n_links: int) -> str:
    """Why ``rec`` is not what :func:`slip_onset` returns, or ""."""
    if rec.get("omega") is None:
        return _first_bad(rec, [("reason", isinstance(rec.get("reason"), str))])
    wheels, check = rec.get("wheels"), rec.get("check")
    why = _first_bad(rec, [
        ("omega", is_number(rec["omega"], 0.0)), ("from_omega", is_number(rec.get("from_omega"), 0.0)),
        ("friction_usage", number_list(rec.get("friction_usage"), n_links, 0.0)),
        ("wheels", isinstance(wheels, list) and bool(wheels)
         and all(type(i) is int and 0 <= i < n_links for i in wheels)),
        ("check", isinstance(check, dict) and all(isinstance(check.get(t), dict) for t in ("below", "above"))),
        ("confirmed", isinstance(rec.get("confirmed"), bool))])
    if why:
        return why
    for tag in ("below", "above"):
        c = check[tag]
        why = _first_bad(c, [
            ("omega", is_number(c.get("omega"), 0.0)), ("converged", isinstance(c.get("converged"), bool)),
            ("slip_percent", c.get("slip_percent") is None or number_list(c["slip_percent"], n_links, *_SLIP)),
            ("reason", c.get("reason") is None or isinstance(c["reason"], str))])
        if why:
            return f"check {tag}: {why}"
    return ""


def _continuation_problem(rec: dict, n_links: int) -> str:
    """Why ``rec`` is not what :func:`_continuation` returns, or ""."""
    why = _first_bad(rec, [("passes", isinstance(rec.get("passes"), list)),
                           ("other_orbits", isinstance(rec.get("other_orbits"), list)),
                           ("wall_s", is_number(rec.get("wall_s"), 0.0))])
    if why:
        return why
    for k, p in enumerate(rec["passes"]):
        failed = p.get("failed", []) if isinstance(p, dict) else None
        why = "not a record" if not isinstance(p, dict) else _first_bad(p, [
            ("name", isinstance(p.get("name"), str)), ("from_omega", is_number(p.get("from_omega"), 0.0)),
            ("off_periodic", "off_periodic" not in p or number_list(p["off_periodic"])),
            ("failed", isinstance(failed, list) and all(isinstance(f, dict) and is_number(f.get("omega"))
                                                        for f in failed))]) or _steps_problem(p.get("steps"), n_links)
        if why:
            return f"pass {k}: {why}"
    for k, o in enumerate(rec["other_orbits"]):
        why = "not a record" if not isinstance(o, dict) else _first_bad(o, [
            ("omega", is_number(o.get("omega"), 0.0)), ("branch", isinstance(o.get("branch"), str)),
            ("delta_d_over_l", is_number(o.get("delta_d_over_l"), 0.0))]) \
            or _steps_problem(o.get("up"), n_links) or _steps_problem(o.get("down"), n_links)
        if why:
            return f"other orbit {k}: {why}"
    return ""


def record_problem(settings: dict, rec, n_links: int) -> str:
    """Why ``rec`` cannot be the cached result of ``settings`` (its "what": a search, the onset or the
    continuation), or "" if it can; records of any other kind are only required to be JSON objects."""
    if not isinstance(rec, dict):
        return f"a JSON {type(rec).__name__}, not a record"
    what = settings.get("what")
    if what == "search":
        return _search_problem(rec, settings, n_links)
    if what == "onset":
        return _onset_problem(rec, n_links)
    if what == "continuation":
        return _continuation_problem(rec, n_links)
    return ""


class OrbitCache:
    """OUT/orbits.json: {key: record}, each key the JSON of the settings its record was made with.

    A record read back is reused only if its values are what its kind writes (:func:`record_problem`: finite
    numbers, slip % in [0, 100], the right types and one entry per wheel); one that is not (edited, or junk) is
    recomputed, said in one line on stderr, never used or raised from."""

    def __init__(self, path: Path, n_links: int = 3) -> None:
        self.path, self.n_links = path, n_links
        self.store: dict = self._read()
        self.computed = 0
        self._fresh: set[str] = set()  # keys computed by this process (checked where they were made)

    def _read(self) -> dict:
        if not self.path.is_file():
            return {}
        try:
            data = json.loads(self.path.read_text())
        except (ValueError, UnicodeDecodeError, RecursionError):  # junk: recomputed
            return {}
        return data if isinstance(data, dict) else {}

    def get(self, settings: dict, compute):
        key = json.dumps({**settings, "cache_version": CACHE_VERSION}, sort_keys=True)
        why = "" if key not in self.store or key in self._fresh else record_problem(settings, self.store[key],
                                                                                     self.n_links)
        if why:
            print(f"snake: {self.path}: the cached {settings.get('what', 'record')} "
                  f"({', '.join(f'{k} {v}' for k, v in settings.items() if k in ('gait', 'omega'))}) is not valid "
                  f"({why}): recomputed", file=sys.stderr)
        if key not in self.store or why:
            self.store[key] = compute()
            self._fresh.add(key)
            self.computed += 1
            # Read again under the lock: another study in the same directory may have added entries since.
            with FileLock(self.path, quiet=True):
                self.store = {**self._read(), **self.store}
                atomic_write_text(self.path, json.dumps(json_safe(self.store), allow_nan=False))
        return self.store[key]


# ---- the study -----------------------------------------------------------------------------------


def _rows(fn: PeriodicPoint, grid: Sequence[float], path: Path, label: str, jobs: int, progress: bool,
          extra: tuple[str, ...] = ()) -> list[dict]:
    raw = run_sweep(fn, list(grid), path, key="omega", jobs=jobs, label=label, progress=progress,
                    columns=columns_for(fn.robot.n_links) + extra)
    out = []
    for r in raw:
        p = row_to_result(r, "omega")
        p["floquet"] = json.loads(r["floquet"]) if r.get("floquet") else None
        p["stable"] = None if r.get("stable") in (None, "") else str(r["stable"]).lower() == "true"
        for k in extra:
            p[k] = json.loads(r[k]) if r.get(k) else None
        out.append(p)
    return out


def slip_onset(robot: Robot, points: Sequence[dict]) -> dict:
    """The circle's slip onset from the last no-slip point omega_0 of a sweep (Appendix A's omega^2 law):
    omega* = omega_0 / sqrt(max_i u_i), the wheel(s) with the largest u_i first (``wheels``: within 1e-9 of
    it); checked by the hybrid model at omega* (1 - 1e-3) (no slip expected) and omega* (1 + 1e-3) (slip expected)."""
    ok = sorted((p for p in points if p["converged"] and not p["error"]), key=lambda p: p["omega"])
    below = [p for p in ok if max(p["slip_percent"]) == 0.0 and p.get("friction_usage")]
    if not below:
        return {"omega": None, "reason": "no converged no-slip point with friction_usage on the grid"}
    p0 = below[-1]
    u = p0["friction_usage"]
    wheel = int(np.argmax(u))
    wheels = [i for i, x in enumerate(u) if x >= u[wheel] * (1 - 1e-9)]  # ties: wheels 1 and 2 of the circle
    est = p0["omega"] / math.sqrt(u[wheel])
    out = {"omega": est, "from_omega": p0["omega"], "friction_usage": u, "wheels": wheels, "check": {}}
    for tag, f in (("below", 1 - 1e-3), ("above", 1 + 1e-3)):
        rec = _fixed_point(robot, est * f, None)
        out["check"][tag] = {"omega": est * f, "converged": rec.get("converged", False),
                             "slip_percent": rec.get("slip_percent"), "reason": rec.get("reason")}
    b, a = out["check"]["below"], out["check"]["above"]
    out["confirmed"] = bool(b["converged"] and a["converged"] and max(b["slip_percent"]) == 0.0
                            and any(a["slip_percent"][i] > 0.0 for i in wheels))
    return out


def _match_mujoco(mj: Sequence[dict], hybrid: dict[float, dict], searches: list[dict]) -> list[dict]:
    """Per MuJoCo point: the hybrid orbits at that omega (search orbits where a search ran there, else the
    periodic branch), the nearest by Delta d, and MuJoCo's relative Delta d and slip % differences to it."""
    out = []
    for p in mj:
        w = p["omega"]
        cands = next((s["orbits"] for s in searches if abs(s["omega"] - w) < 1e-9), None)
        if cands is None:
            h = hybrid.get(round(w, 9))
            cands = [dict(h, branch="periodic")] if h and h["converged"] and not h["error"] else []
        rec = {"omega": w, "mujoco_converged": p["converged"], "error": p["error"], "candidates": len(cands)}
        if not p["error"] and p["converged"] and cands:
            best = min(cands, key=lambda c: abs(c["delta_d_over_l"] - p["delta_d_over_l"]))
            rec.update(branch=best["branch"], hybrid_delta_d_over_l=best["delta_d_over_l"],
                       mujoco_delta_d_over_l=p["delta_d_over_l"],
                       delta_d_rel=(p["delta_d_over_l"] - best["delta_d_over_l"]) / abs(best["delta_d_over_l"]),
                       # each engine's own slip %; None for a wheel MuJoCo cannot resolve (slip_unresolved)
                       slip_diff=slip_difference(p, best),
                       slip_force=p.get("slip_percent_force"))
        out.append(rec)
    return out


def circle_study(out: Path, robot: RobotParams | None = None, grid: str = "default", jobs: int = 2,
                 progress: bool = True, seed: int = 0) -> dict:
    """Run (or resume) the circle study in OUT and write OUT/circle.json; see the module docstring.

    Returns {"grid", "robot", "hybrid": points, "mujoco": points, "onset", "searches", "continuation",
    "others", "mujoco_match", "failed", "computed", "wall_s"}: points as `periodic --json` dicts (plus
    floquet, stable, friction_usage, error), every orbit as :func:`orbit_record`.
    """
    t0 = time.perf_counter()
    robot = robot or RobotParams()
    plan = plan_for(grid)
    out = check_output_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    cache = OrbitCache(out / "orbits.json", robot.n_links)
    ident = robot_identity(robot)
    # the orbit reached from the paper's initial condition at every point (its branch is the study's subject):
    # no continuation between the sweep's points (the study's own continuation follows every branch)
    hyb_fn = PeriodicPoint("analytic", robot, preset_gait("circle", plan.hybrid[0]), continuation=False)
    hybrid = _rows(hyb_fn, plan.hybrid, out / "hybrid.csv", "circle study: sweep analytic", jobs, progress,
                   ("friction_usage", "slip_percent_common"))
    mj_fn = PeriodicPoint("mujoco", robot, preset_gait("circle", plan.mujoco[0]))
    mujoco = _rows(mj_fn, plan.mujoco, out / "mujoco.csv", "circle study: sweep mujoco", jobs, progress,
                   ("slip_percent_force",))
    onset = cache.get({"what": "onset", "robot": ident, "grid": list(plan.hybrid)},
                      lambda: slip_onset(robot, hybrid))
    search_ws = list(plan.search)
    if plan.above_onset and onset.get("omega"):
        search_ws.append(round(onset["omega"] * 1.01, 6))
    search_ws = sorted(set(search_ws))
    searches = [cache.get({"what": "search", "robot": ident, "gait": "circle", "omega": w, "starts": plan.starts,
                           "seed": seed, "tol": TOL},
                          lambda w=w: search_orbits(robot, "circle", w, plan.starts, seed)) for w in search_ws]
    others = [cache.get({"what": "search", "robot": ident, "gait": g, "omega": w, "starts": plan.other_starts,
                         "seed": seed, "tol": TOL},
                        lambda g=g, w=w: search_orbits(robot, g, w, plan.other_starts, seed))
              for g, w in plan.others]
    by_w = {round(p["omega"], 9): p for p in hybrid}
    continuation = None
    if plan.continuation:
        continuation = cache.get({"what": "continuation", "robot": ident, "grid": list(plan.hybrid),
                                  "searches": search_ws, "starts": plan.starts, "seed": seed, "tol": TOL},
                                 lambda: _continuation(robot, list(plan.hybrid), by_w, searches))
    failed = [{"engine": eng, "omega": p["omega"], "reason": p["error"] or "not converged"}
              for eng, pts in (("analytic", hybrid), ("mujoco", mujoco)) for p in pts
              if p["error"] or not p["converged"]]
    result = {"grid": grid, "robot": ident, "plan": {"hybrid": list(plan.hybrid), "mujoco": list(plan.mujoco),
                                                     "search": search_ws, "starts": plan.starts,
                                                     "other_starts": plan.other_starts, "seed": seed},
              "hybrid": hybrid, "mujoco": mujoco, "onset": onset, "searches": searches, "others": others,
              "continuation": continuation, "mujoco_match": _match_mujoco(mujoco, by_w, searches),
              "failed": failed, "computed": cache.computed, "wall_s": round(time.perf_counter() - t0, 2)}
    atomic_write_text(out / "circle.json", json.dumps(result, indent=1, allow_nan=False))
    return result


def _continuation(robot: Robot, omegas: list[float], by_w: dict[float, dict], searches: list[dict]) -> dict:
    """The continuation passes of the module docstring: the periodic branch swept up from its lowest grid
    point and down from its highest, and every search orbit off the periodic branch followed both ways."""
    t0 = time.perf_counter()
    periodic = {k: p for k, p in by_w.items() if p["converged"] and not p["error"]}
    passes = []
    for k0, direction, name in ((0, 1, "up"), (len(omegas) - 1, -1, "down")):
        seed = _fixed_point(robot, omegas[k0], None)
        if not seed.get("converged"):
            passes.append({"name": name, "from_omega": omegas[k0], "steps": [], "reason": seed.get("reason")})
            continue
        steps = continue_orbit(robot, omegas, omegas[k0], seed, periodic, direction, stop_on_join=False)
        passes.append({"name": name, "from_omega": omegas[k0], "steps": steps,
                       "off_periodic": [s["omega"] for s in steps if s.get("converged") and not s["on_periodic"]],
                       "failed": [{"omega": s["omega"], "reason": s.get("reason")} for s in steps
                                  if not s.get("converged")]})
    extra = []
    for s in searches:
        ref = periodic.get(round(s["omega"], 9))
        for o in s["orbits"]:
            if o["branch"] == "periodic" or (ref is not None and same_orbit(o, ref)):
                continue
            extra.append({"omega": s["omega"], "branch": o["branch"], "delta_d_over_l": o["delta_d_over_l"],
                          "up": continue_orbit(robot, omegas, s["omega"], o, periodic, 1, stop_on_join=True),
                          "down": continue_orbit(robot, omegas, s["omega"], o, periodic, -1, stop_on_join=True)})
    return {"passes": passes, "other_orbits": extra, "wall_s": round(time.perf_counter() - t0, 3)}
