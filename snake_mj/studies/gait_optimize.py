"""Optimal gaits: the Eq. 9 gait (alpha1, alpha2, beta1, beta2, omega, or any subset) that maximises the
net displacement per cycle or the mean speed, by a global search and a local polish.

The global search is scipy's differential evolution, its population evaluated through the study
executor (dask: snake_mj.studies.executor); the polish is a bounded Nelder-Mead from the best point.
Both objectives are only piecewise smooth (kinks where the stick-slip pattern changes), hence no
gradients. Constraint: the joint limit |alpha_j| + beta_j <= JOINT_LIMIT; an infeasible gait and a
point whose orbit does not converge get a penalty (never a value), and are counted in the result.
For comparison: the best of the paper's presets inside the box (each at its own best frequency) and
the no-slip optimum (the kinematic Delta d of Eq. 6 alone), which friction pulls the optimum away from.

Each stage shows a bar on stderr (the sweeps' convention: a terminal only) with its evaluations and the best value
so far: the search runs for minutes and printed nothing before (issue 20).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import differential_evolution, minimize

from analytic.gaits import Gait
from analytic.robot import Robot
from snake_mj.studies.engines import PeriodicPoint, periodic_json, releases_gil
from snake_mj.studies.executor import PointPool
from snake_mj.studies.sweep import progress_bar

PI = math.pi
OVER = ("alpha1", "alpha2", "beta1", "beta2", "omega")
#: The default box (the issue's): |alpha_j| <= 0.5 pi, 0 <= beta_j <= 0.3 pi, 1 <= omega <= 10 rad/s.
DEFAULT_BOUNDS = {"alpha1": (-0.5 * PI, 0.5 * PI), "alpha2": (-0.5 * PI, 0.5 * PI), "beta1": (0.0, 0.3 * PI),
                  "beta2": (0.0, 0.3 * PI), "omega": (1.0, 10.0)}
JOINT_LIMIT = 0.6 * PI
METRIC = {"delta_d": "delta_d_over_l", "mean_speed": "mean_speed"}
#: The objectives in the bars' words.
METRIC_TEXT = {"delta_d": "Delta d / l", "mean_speed": "mean speed [m/s]"}
#: A parameter within this share of its range from a bound sits "on the box edge" (as the joint limit within this
#: share of JOINT_LIMIT): the optimum is then the box's, not the gait's, and the result says so (issue 20).
EDGE_SHARE = 0.01
#: A gait whose |det W_b| falls below this share of h + 2 l (its largest possible value) during the period passes a
#: singular configuration: Eq. 6's no-slip velocity, and so the kinematic Delta d, grows without bound there.
SINGULAR_SHARE = 0.02
#: Objective value of an infeasible or failed point (DE minimises -objective; real values are ~0.1 .. 10).
PENALTY = 1e3


def parse_bounds(text: str | None, over: tuple[str, ...]) -> dict[str, tuple[float, float]]:
    """``alpha1=-1:1,omega=2:8`` on top of DEFAULT_BOUNDS; ValueError names --bounds."""
    bounds = {k: DEFAULT_BOUNDS[k] for k in over}
    for item in filter(None, (text or "").split(",")):
        try:
            name, rng = item.split("=")
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise ValueError(f"--bounds {item!r}: expected NAME=LO:HI") from None
        if name not in over:
            raise ValueError(f"--bounds {item!r}: {name!r} is not optimised (--over {','.join(over)})")
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"--bounds {item!r}: need finite LO < HI")
        if name == "omega" and lo <= 0:
            raise ValueError(f"--bounds {item!r}: omega must stay > 0")
        bounds[name] = (lo, hi)
    return bounds


def parse_over(text: str) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    bad = [n for n in names if n not in OVER]
    if not names or bad:
        raise ValueError(f"--over {text!r}: choose a comma-separated subset of {', '.join(OVER)}")
    return names


def joint_excess(g: Gait) -> float:
    """How far a gait exceeds the joint limit |alpha_j| + beta_j <= JOINT_LIMIT (0 inside) [rad]."""
    return max(0.0, abs(g.alpha1) + abs(g.beta1) - JOINT_LIMIT, abs(g.alpha2) + abs(g.beta2) - JOINT_LIMIT)


@dataclass(frozen=True)
class GaitObjective:
    """Picklable: the gait at a parameter vector, and the engine's objective there (a dict per point)."""

    engine: str
    robot: Robot
    base: Gait
    over: tuple[str, ...]
    objective: str = "delta_d"
    method: str = "fixed-point"

    def gait(self, x) -> Gait:
        vals = {k: getattr(self.base, k) for k in OVER}
        vals.update({k: float(v) for k, v in zip(self.over, x)})
        return Gait(vals["alpha1"], vals["alpha2"], vals["beta1"], vals["beta2"], vals["omega"], "optimised")

    @property
    def releases_gil(self) -> bool:
        return releases_gil(self.engine, self.method)

    def warm(self) -> None:
        """What the engine's points load, as a sweep's (engines.PeriodicPoint.warm)."""
        PeriodicPoint(self.engine, self.robot, self.base, method=self.method).warm()

    def __call__(self, item) -> dict:
        """item = (index, x): the periodic --json dict at x plus "cost" (what DE minimises)."""
        _, x = item
        g = self.gait(x)
        excess = joint_excess(g)
        if excess > 0:
            return {"cost": PENALTY * (1 + excess), "infeasible": True}
        try:
            out = periodic_json(self.engine, self.robot, g, self.method)
        except (ArithmeticError, RuntimeError) as exc:  # a failed simulation is a failed point, not a value
            return {"cost": PENALTY, "converged": False, "error": f"{type(exc).__name__}: {exc}"[:300]}
        ok = bool(out["converged"])
        out["cost"] = -float(out[METRIC[self.objective]]) if ok else PENALTY
        return out


class _Best:
    """The best cost seen, shown as the bar's postfix in the objective's words."""

    def __init__(self, bar, objective: str) -> None:
        self.bar, self.text, self.cost = bar, METRIC_TEXT[objective], math.inf

    def see(self, cost: float) -> None:
        self.bar.update(1)
        if cost < self.cost:
            self.cost = cost
            self.bar.set_postfix_str(f"best {self.text} {-cost:.6g}" if cost < PENALTY else "no feasible point yet",
                                     refresh=False)


class _PoolMap:
    """A map-like for scipy's ``workers=``: the population through one PointPool, results in input order."""

    def __init__(self, pool: PointPool, counts: dict, best: _Best, generations: int) -> None:
        self.pool, self.counts, self.best, self.generations = pool, counts, best, generations

    def __call__(self, func, xs) -> list[float]:
        xs = [np.asarray(x, dtype=float) for x in xs]
        if self.best.bar.total is None:  # the first call is the initial population: the bar's length follows
            self.best.bar.total = len(xs) * (self.generations + 1)
        costs = [PENALTY] * len(xs)
        for (i, _), res, _err in self.pool.results(list(enumerate(xs))):
            self.counts["evaluations"] += 1
            if res is None:
                self.counts["failed"] += 1
            elif res.get("infeasible"):
                self.counts["infeasible"] += 1
            elif res["cost"] >= PENALTY:
                self.counts["failed"] += 1
            if res is not None:
                costs[i] = res["cost"]
            self.best.see(costs[i])
        return costs


def _bar(total: int | None, label: str, progress: bool):
    """A bar of evaluations on stderr (snake_mj.studies.sweep.progress_bar: a terminal only)."""
    bar = progress_bar(total, 0, label, quiet=not progress)
    bar.unit = "eval"
    return bar


def optimise_gait(obj: GaitObjective, bounds: dict[str, tuple[float, float]], *, budget: int = 1500,
                  jobs: int = 1, scheduler: str | None = None, seed: int = 1, polish: int = 150,
                  progress: bool = True, label: str = "") -> dict:
    """The best gait in the box: differential evolution (about ``budget`` evaluations, population through
    the executor), then a bounded Nelder-Mead polish (at most ``polish`` evaluations, here). ``progress``: a bar
    per stage, named ``label`` (default "optimize ENGINE OBJECTIVE")."""
    if budget < 10 * len(obj.over):
        raise ValueError(f"--budget {budget} is too small for {len(obj.over)} parameters "
                         f"(at least {10 * len(obj.over)})")
    lo_hi = [bounds[k] for k in obj.over]
    popsize = 10
    maxiter = max(1, budget // (popsize * len(obj.over)) - 1)
    counts = {"evaluations": 0, "failed": 0, "infeasible": 0}
    label = label or f"optimize {obj.engine} {METRIC_TEXT[obj.objective]}"
    with _bar(None, f"{label}: global search", progress) as bar, \
            PointPool(obj, jobs, scheduler, quiet=True) as pool:
        de = differential_evolution(lambda x: 0.0, lo_hi, popsize=popsize, maxiter=maxiter, seed=seed, tol=1e-6,
                                    polish=False, updating="deferred", init="sobol",
                                    workers=_PoolMap(pool, counts, _Best(bar, obj.objective), maxiter))
        bar.total = bar.n  # it may stop early (tol): the bar ends full
    seen: dict[tuple, dict] = {}

    with _bar(polish, f"{label}: polish", progress) as bar:
        shown = _Best(bar, obj.objective)

        def cost(x) -> float:
            key = tuple(np.round(x, 12))
            if key not in seen:
                seen[key] = obj((0, x))
                counts["evaluations"] += 1
                shown.see(seen[key]["cost"])
            return seen[key]["cost"]

        x0 = np.clip(de.x, [b[0] for b in lo_hi], [b[1] for b in lo_hi])
        nm = minimize(cost, x0, method="Nelder-Mead", bounds=lo_hi,
                      options={"maxfev": polish, "xatol": 1e-5, "fatol": 1e-8})
        best_x = nm.x if nm.fun <= cost(x0) else x0
        bar.total = bar.n
    best = obj((0, best_x))
    g = obj.gait(best_x)
    converged = bool(best.get("converged")) and not best.get("infeasible")
    return {"gait": g, "result": best, "converged": converged, "de_message": str(de.message),
            "de_generations": int(de.nit), "polish_message": str(nm.message), **counts}


@dataclass(frozen=True)
class NoSlipObjective(GaitObjective):
    """The objective of the no-slip motion (Eq. 6 alone): the hybrid model with friction so high that no wheel
    can slip (forces scale with omega^2, Appendix A, and omega = 1 here); a gait whose orbit still slips
    crosses a singularity that violates Eq. 8 - it has no no-slip motion - and gets the penalty."""

    def __call__(self, item) -> dict:
        out = super().__call__(item)
        if not out.get("infeasible") and out["cost"] < PENALTY and max(out["slip_percent"]) > 0:
            out["cost"] = PENALTY
        return out


def kinematic_optimum(robot: Robot, bounds: dict[str, tuple[float, float]], over: tuple[str, ...], base: Gait,
                      objective: str, *, budget: int = 600, jobs: int = 1, scheduler: str | None = None,
                      progress: bool = True) -> dict:
    """The no-slip optimum: the shape maximising the kinematic Delta d (independent of omega and friction) in
    the same box and joint limit; for the mean speed, that shape's Delta d omega / 2 pi at the largest omega."""
    from snake_mj.studies.params import with_robot_param

    shape = tuple(k for k in over if k != "omega")
    omega_max = bounds["omega"][1] if "omega" in over else base.omega
    if not shape:
        g = base.with_omega(omega_max)
        res = {"gait": g, "result": NoSlipObjective("analytic", with_robot_param(robot, "mu", 1e6),
                                                    base.with_omega(1.0), ())((0, []))}
    else:
        obj = NoSlipObjective("analytic", with_robot_param(robot, "mu", 1e6), base.with_omega(1.0), shape)
        res = optimise_gait(obj, bounds, budget=budget, jobs=jobs, scheduler=scheduler, polish=60,
                            progress=progress, label="optimize: no-slip optimum")
        g = res["gait"].with_omega(omega_max)
    dd = -res["result"]["cost"] if res["result"]["cost"] < PENALTY else None
    speed = None if dd is None else dd * robot.l * g.omega / (2 * PI)
    return {"gait": g, "value": dd if objective == "delta_d" else speed, "delta_d_over_l": dd, "mean_speed": speed}


PRESETS = ("shifted-circle", "ellipse", "circle")


def best_preset(robot: Robot, bounds: dict[str, tuple[float, float]], objective: str, progress: bool = True
                ) -> dict | None:
    """The best of the paper's presets whose shape lies in the box and the joint limit, each at its best
    frequency in the box's omega range (analytic.optimize.optimal_frequency)."""
    from analytic.gaits import preset_gait
    from analytic.optimize import optimal_frequency

    lo, hi = bounds.get("omega", DEFAULT_BOUNDS["omega"])
    best = None
    with progress_bar(len(PRESETS), 0, "optimize: presets at their best frequency",
                      quiet=not progress) as bar:
        bar.unit = "preset"
        for name in PRESETS:
            bar.set_postfix_str(name)
            g = preset_gait(name, lo)
            inside = all(bounds[k][0] <= getattr(g, k) <= bounds[k][1] for k in bounds if k != "omega")
            if inside and joint_excess(g) <= 0:
                try:
                    r = optimal_frequency(robot, g, objective, lo, hi, n_coarse=17)
                except (RuntimeError, ArithmeticError) as exc:  # e.g. the circle gait's orbit does not converge
                    r = {"omega": None, "value": None, "error": f"{type(exc).__name__}: {exc}"}
                if r.get("value") is not None and (best is None or r["value"] > best["value"]):
                    best = {"preset": name, "omega": r["omega"], "value": r["value"]}
            bar.update(1)
    return best


def box_edges(g: Gait, over: tuple[str, ...], bounds: dict[str, tuple[float, float]]) -> list[str]:
    """Which searched parameters of ``g`` sit on their bound (EDGE_SHARE), and which joint limits are active: an
    optimum there is the box's edge, not an interior optimum of the gait."""
    out = []
    for k in over:
        lo, hi = bounds[k]
        v, tol = getattr(g, k), EDGE_SHARE * (hi - lo)
        if v - lo <= tol:
            out.append(f"{k} = {v:.4g} at its lower bound {lo:g}")
        elif hi - v <= tol:
            out.append(f"{k} = {v:.4g} at its upper bound {hi:g}")
    if any(k.startswith(("alpha", "beta")) for k in over):
        for j, (a, b) in enumerate(((g.alpha1, g.beta1), (g.alpha2, g.beta2)), start=1):
            if JOINT_LIMIT - (abs(a) + b) <= EDGE_SHARE * JOINT_LIMIT:
                out.append(f"|alpha{j}| + beta{j} = {abs(a) + b:.4g} at the joint limit {JOINT_LIMIT:.4g}")
    return out


def singular_margin(robot: Robot, g: Gait, samples: int = 1025) -> float:
    """min over the period of |det W_b(phi(t))| / (h + 2 l) (analytic.kinematics.det_wb, Eq. 7): 0 where the gait
    passes a singular configuration."""
    from analytic.kinematics import det_wb

    phi = g.shape(np.linspace(0.0, g.period, samples))[0]
    return float(np.min(np.abs(det_wb(phi[0], phi[1], robot))) / (robot.h + 2.0 * robot.l))


def optimal_gait(engine: str, robot: Robot, base: Gait, over: tuple[str, ...], objective: str,
                 bounds: dict[str, tuple[float, float]], *, budget: int = 1500, jobs: int = 1,
                 scheduler: str | None = None, method: str = "fixed-point", progress: bool = True) -> dict:
    """Everything `snake optimize --over` reports, as one JSON-ready dict (docs/schema.md): the optimal gait
    and its objective's value, its metrics under the names every command uses, slip %, Floquet multipliers, the
    other engine's values there, the best preset in the box and the no-slip optimum, with the evaluation counts.
    ``progress``: a bar per stage on stderr (a terminal only)."""
    obj = GaitObjective(engine, robot, base, over, objective, method)
    res = optimise_gait(obj, bounds, budget=budget, jobs=jobs, scheduler=scheduler, progress=progress)
    g, best = res["gait"], res["result"]
    other = "mujoco" if engine == "analytic" else "analytic"
    with progress_bar(1, 0, f"optimize: the optimum on {other}", quiet=not progress) as bar:
        try:
            cross = periodic_json(other, robot, g)
        except (ArithmeticError, RuntimeError, ValueError) as exc:
            cross = {"converged": False, "error": f"{type(exc).__name__}: {exc}"}
        bar.update(1)
    ok = bool(cross.get("converged"))
    cross_side = {"engine": other, "value": cross[METRIC[objective]] if ok else None,
                  "delta_d_over_l": cross["delta_d_over_l"] if ok else None,
                  "mean_speed": cross["mean_speed"] if ok else None, "converged": ok}
    if "error" in cross:
        cross_side["error"] = cross["error"]
    preset = best_preset(robot, bounds, objective, progress) if engine == "analytic" else None
    kin = kinematic_optimum(robot, bounds, over, base, objective, budget=max(100, budget // 2), jobs=jobs,
                            scheduler=scheduler, progress=progress)
    kg = kin["gait"]
    no_slip = {"alpha1": kg.alpha1, "alpha2": kg.alpha2, "beta1": kg.beta1, "beta2": kg.beta2, "omega": kg.omega,
               "value": kin["value"], "delta_d_over_l": kin["delta_d_over_l"], "mean_speed": kin["mean_speed"],
               # omega is not a choice of the no-slip optimum (Eq. 6's Delta d does not depend on it)
               "singular_margin": singular_margin(robot, kg),
               "on_box_edge": box_edges(kg, tuple(k for k in over if k != "omega"), bounds)}
    # Near a singular shape Eq. 6's velocity grows without bound: the search stops where the box or its step does
    no_slip["bounded"] = no_slip["singular_margin"] >= SINGULAR_SHARE
    out = {"alpha1": g.alpha1, "alpha2": g.alpha2, "beta1": g.beta1, "beta2": g.beta2, "omega": g.omega,
           "objective": objective, "value": best.get(METRIC[objective]), "engine": engine,
           "delta_d_over_l": best.get("delta_d_over_l"), "mean_speed": best.get("mean_speed"),
           "converged": res["converged"], "slip_percent": best.get("slip_percent"), "floquet": best.get("floquet"),
           "stable": best.get("stable"), "other_engine": cross_side, "best_preset": preset, "no_slip_optimum": no_slip,
           "evaluations": res["evaluations"], "failed": res["failed"], "infeasible": res["infeasible"],
           "over": list(over), "bounds": {k: list(v) for k, v in bounds.items()},
           "on_box_edge": box_edges(g, over, bounds), "singular_margin": singular_margin(robot, g)}
    return out
