"""Optimal gait frequencies (Section 5.1, Fig. 9b-c): the omega that maximises the net displacement
per cycle Delta d or the mean speed v_bar = Delta d omega / (2 pi), on the Poincare fixed-point solver.

The objective is only piecewise smooth in omega (it has kinks where the stick-slip pattern of the
orbit changes, e.g. at the slip onset near omega = 2.7), so the search is a coarse scan that
brackets the best grid point, then a bounded Brent search (golden section + parabolic steps)
inside the bracket; the best point seen is returned, never a worse one.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from scipy.optimize import minimize_scalar

from analytic.gaits import Gait
from analytic.poincare import Kernel, periodic_fixed_point
from analytic.robot import RobotParams

Objective = Literal["delta_d", "mean_speed"]
_METRIC = {"delta_d": "delta_d_over_l", "mean_speed": "mean_speed"}


def objective_value(robot: RobotParams, gait: Gait, omega: float, objective: Objective = "delta_d",
                    kernel: Kernel = "auto") -> float:
    """Delta d / l or the mean speed [m/s] of the periodic orbit at ``omega``; raises if not converged."""
    res = periodic_fixed_point(robot, gait.with_omega(omega), kernel=kernel, floquet=False)
    if not res.converged:
        raise RuntimeError(f"no periodic orbit found at omega = {omega} (residual {res.info['residual']:.2e})")
    return float(getattr(res.metrics, _METRIC[objective]))


def optimal_frequency(robot: RobotParams, gait: Gait, objective: Objective = "delta_d", lo: float = 2.0,
                      hi: float = 10.0, *, n_coarse: int = 33, xtol: float = 1e-5,
                      kernel: Kernel = "auto") -> dict:
    """The frequency in [lo, hi] maximising ``objective`` ("delta_d": Delta d / l, "mean_speed": m/s).

    Returns {"omega", "value", "objective", "evaluations", "bracket", "at_boundary", "local_maxima",
    "coarse"}: the global maximum over everything evaluated; ``bracket`` the coarse-grid interval
    around it that the Brent search refined (to ``xtol`` rad/s); ``at_boundary`` whether it sits at
    lo or hi (a maximum of the range, not a stationary point); ``local_maxima`` every interior
    local maximum of the scan, refined ({"omega", "value", "bracket"}); ``coarse`` the scan as
    [omega, value] pairs. ``evaluations`` counts periodic orbits solved.
    """
    if objective not in _METRIC:
        raise ValueError(f"unknown objective {objective!r}; choose delta_d or mean_speed")
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"need 0 < lo < hi, got [{lo}, {hi}]")
    if n_coarse < 3:
        raise ValueError(f"n_coarse must be >= 3, got {n_coarse}")
    seen: dict[float, float] = {}

    def f(w: float) -> float:
        if w not in seen:
            seen[w] = objective_value(robot, gait, w, objective, kernel)
        return seen[w]

    grid = np.linspace(lo, hi, n_coarse)
    vals = np.array([f(float(w)) for w in grid])
    # Every interior local maximum of the scan is refined (Fig. 9c has local speed optima).
    peaks = [i for i in range(1, n_coarse - 1) if vals[i] >= vals[i - 1] and vals[i] >= vals[i + 1]]
    local = []
    for i in peaks:
        a, b = float(grid[i - 1]), float(grid[i + 1])
        r = minimize_scalar(lambda w: -f(float(w)), bounds=(a, b), method="bounded", options={"xatol": xtol})
        if not r.success:
            raise RuntimeError(f"bounded Brent search failed in [{a}, {b}]: {r.message}")
        w = max((w for w in seen if a <= w <= b), key=seen.get)
        local.append({"omega": w, "value": seen[w], "bracket": [a, b]})
    w_best = max(seen, key=seen.get)
    best = next((m for m in local if m["omega"] == w_best), None)
    k = int(np.argmax(vals))
    bracket = best["bracket"] if best else [float(grid[max(k - 1, 0)]), float(grid[min(k + 1, n_coarse - 1)])]
    return {"omega": w_best, "value": seen[w_best], "objective": objective, "evaluations": len(seen),
            "bracket": bracket, "at_boundary": bool(w_best in (lo, hi)), "local_maxima": local,
            "coarse": [[float(w), float(v)] for w, v in zip(grid, vals)]}
