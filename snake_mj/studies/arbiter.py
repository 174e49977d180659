"""Three methods on the gaits where two disagree: the rigid time stepper decides (analytic.timestep).

Each case (``CASES``) is run by the hybrid model (both drivers where they are in question), MuJoCo (started
from the hybrid orbit, as the comparison does) and the time-stepping engine with --converge; the time
stepper's ladder of levels is also the convergence data (|Delta d(h) - hybrid| against h). A verdict is read
from the numbers with one rule (``verdict``): the hybrid model and the time stepper agree when their Delta d
differ by less than max(3 x the time stepper's error estimate, 1e-5 relative) and their slip % by less than
0.5 points; then MuJoCo's difference from them is what its compliance and step add. For the circle gait below
its slip onset MuJoCo is also run with stiffer contacts and a smaller step (``COMPLIANCE``).

``arbiter_study(out, grid, jobs)``: cached in OUT/arbiter/arbiter.json (store.keyed_result) under what it depends
on; the cases run on the study executor (dask workers for jobs > 1).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from analytic.gaits import preset_gait, wave_gait
from analytic.robot import ChainParams, RobotParams, robot_identity

#: (name, what is in question, robot builder key, gait builder) of every disagreement the time stepper decides.
CASES = (
    ("shifted-circle 3.6", "the paper's gait: convergence and agreement", "paper", ("shifted-circle", 3.6)),
    ("shifted-circle 10", "the paper's gait above full slip: a slip reversal coincides with slip onsets",
     "paper", ("shifted-circle", 10.0)),
    ("ellipse 4.8", "the paper's gait (singular crossings breaking Eq. 8)", "paper", ("ellipse", 4.8)),
    ("circle 4", "below the slip onset: MuJoCo's wheel 0 slips where the hybrid orbit sticks", "paper",
     ("circle", 4.0)),
    ("circle 6", "just above the onset: MuJoCo's Delta d is 1.7 % below the hybrid model's", "paper",
     ("circle", 6.0)),
    ("wave N4 b0.3 lag1.2 w6", "four links: per-wheel slip differs between the engines (indeterminate forces)",
     "N4", ("wave", 0.3, 1.2, 6.0)),
    ("wave N4 b0.5 lag1.0 w3", "four links: the compiled driver's long steps miss a short slip interval",
     "N4", ("wave", 0.5, 1.0, 3.0)),
    ("wave N5 b0.5 lag pi/2 w4", "five links", "N5", ("wave", 0.5, 0.5 * math.pi, 4.0)),
)

#: Time-stepping settings per report grid: (first level, finest level, tolerance on Delta d).
GRID_LADDER = {"tiny": (512, 1 << 13, 1e-3), "default": (2048, 1 << 15, 1e-4), "full": (4096, 1 << 18, 1e-5)}

#: MuJoCo towards the rigid limit on the circle gait below its onset: (label, solref time constant [s] or None
#: for the model's, dt_max [s] or None for the default).
COMPLIANCE = (("as shipped", None, None), ("solref 0.002 s", 0.002, None), ("dt 5e-5 s", None, 5e-5),
              ("solref 0.002 s, dt 5e-5 s", 0.002, 5e-5))

#: Agreement rule of ``verdict``.
AGREE_SIGMAS, AGREE_REL_FLOOR, AGREE_SLIP = 3.0, 1e-5, 0.5


def case_robot_gait(name: str):
    """(robot, gait) of a case in ``CASES``."""
    for n, _, rkey, g in CASES:
        if n == name:
            robot = {"paper": RobotParams(), "N4": ChainParams.uniform(4), "N5": ChainParams.uniform(5)}[rkey]
            gait = (preset_gait(g[0], g[1]) if g[0] != "wave"
                    else wave_gait(robot.n_links - 1, g[1], g[2], g[3]))
            return robot, gait
    raise ValueError(f"unknown arbiter case {name!r}")


@dataclass(frozen=True)
class ArbiterRun:
    """One case by the three methods (a picklable point function for the executor)."""

    grid: str

    def warm(self) -> None:
        from analytic.timestep import warm
        from snake_mj.studies.engines import warm_kernel

        warm_kernel()
        warm()

    def __call__(self, name: str) -> dict:
        from analytic.periodic import body_frame_velocity
        from analytic.timestep import timestep_periodic
        from snake_mj.studies.engines import run_periodic

        robot, gait = case_robot_gait(name)
        n0, nmax, rtol = GRID_LADDER[self.grid]
        t0 = time.perf_counter()
        hyb = run_periodic("analytic", robot, gait)
        hybrid = {"compiled": _metrics(hyb, robot)}
        if robot.n_links > 3 or name.startswith("circle"):  # the reference driver too, where drivers are in question
            hybrid["reference"] = _metrics(run_periodic("analytic", robot, gait, method="transient"), robot)
        # started from the hybrid orbit's section state (as MuJoCo is): fewer transient periods; the time
        # stepper's own periodicity test decides, so another attractor would still show
        tr = hyb.trajectory
        xi0 = body_frame_velocity(np.r_[tr.q[0, :3], tr.qd[0, :3]], robot, gait.omega) if hyb.converged else None
        ts = timestep_periodic(robot, gait, converge=True, steps_per_period=n0, max_steps_per_period=nmax,
                               converge_rtol=rtol, xi0=xi0)
        tj = ts.as_json()
        out = {"case": name, "omega": gait.omega, "hybrid": hybrid,
               "timestep": {**_metrics(ts, robot), "delta_d_error": tj.get("delta_d_error"),
                            "observed_order": tj.get("observed_order"), "slip_percent_error":
                                tj.get("slip_percent_error"), "levels": tj.get("levels"),
                            "failed_levels": ts.info.get("failed_levels"), "reason": ts.info.get("reason"),
                            "refined_steps": ts.info.get("refined_steps")},
               "mujoco": _metrics(run_periodic("mujoco", robot, gait, start="hybrid"), robot)}
        if name == "circle 4":
            # the textbook midpoint constraint (W at q_m, qdot_s at t_k+1) on the gait whose crossings it breaks
            out["midpoint_constraint"] = [
                {"steps_per_period": n, **_metrics(timestep_periodic(robot, gait, steps_per_period=n, xi0=xi0,
                                                                     constraint_at_end=False), robot)}
                for n in ((2048, 8192) if self.grid == "tiny" else (16384, 65536))]
            if self.grid != "tiny":
                out["compliance"] = compliance_runs(robot, gait)
        out["wall_s"] = time.perf_counter() - t0
        return out


def _metrics(res, robot) -> dict:
    """The compared numbers of one engine's result: slip % (the engine's own; MuJoCo's null where unresolved, with
    slip_unresolved), the count at the common floor and MuJoCo's friction-at-the-cone count."""
    from analytic.metrics import COMMON_SLIP_FLOOR, common_slip_percent

    tr = res.trajectory
    last = tr.window(tr.t[-1] - tr.period, tr.t[-1])
    common = res.info.get("slip_percent_common")
    if common is None:  # a run made here, not through engines.run_periodic
        common = common_slip_percent(res, robot.length_scale)
    return {"delta_d_over_l": res.metrics.delta_d_over_l, "delta_theta": res.metrics.delta_theta,
            "slip_percent": list(res.metrics.slip_percent), "slip_percent_common": list(common),
            "slip_percent_force": res.info.get("slip_percent_force"), "common_floor": COMMON_SLIP_FLOOR,
            "slip_unresolved": res.info.get("slip_unresolved"),
            "max_lateral_velocity": float(np.max(np.abs(last.slip_velocity))) / (robot.length_scale * res.omega),
            "converged": bool(res.converged), "periods": res.periods, "wall_s": res.wall_s,
            "reason": res.info.get("reason")}


def compliance_runs(robot, gait) -> list[dict]:
    """MuJoCo on ``gait`` with stiffer contacts and smaller steps (``COMPLIANCE``)."""
    from snake_mj.mujoco_engine.model import ModelOptions
    from snake_mj.mujoco_engine.sim import SimOptions, periodic

    rows = []
    for label, tc, dt in COMPLIANCE:
        kw = {}
        if tc is not None:
            kw["model"] = ModelOptions(solref=(tc, 1.0), solreffriction=(tc, 1.0))
        if dt is not None:
            kw["dt_max"] = dt
        res = periodic(robot, gait, options=SimOptions(**kw), start="hybrid")
        rows.append({"setting": label, "solref": tc, "dt_max": dt, **_metrics(res, robot)})
    return rows


def verdict_numbers(case: dict) -> dict:
    """What ``verdict`` reads, each Delta d gap relative to the hybrid model's Delta d: ``outcome`` ("agree",
    "disagree" or "undecided"), ``delta_d_gap`` (time stepper - hybrid), ``error_bar`` (the time stepper's error
    estimate), ``tolerance`` (max(AGREE_SIGMAS error bars, AGREE_REL_FLOOR): the bar the gap is held against),
    ``slip_gap`` (time stepper - hybrid, the largest over the wheels [points]), MuJoCo's ``mujoco_delta_d_gap``
    (MuJoCo - hybrid), ``mujoco_slip_gap`` (its slip % against the time stepper's, wheels it cannot resolve left
    out and counted in ``mujoco_unresolved``) and ``mujoco_force_gap``
    (its friction-at-the-cone count against the rigid slip), and ``drivers`` (which hybrid driver is nearer the
    time stepper where the two differ, else "")."""
    h, t, m = case["hybrid"]["compiled"], case["timestep"], case["mujoco"]
    ref_d = h["delta_d_over_l"]

    def rel(x: float) -> float:
        return x / ref_d if ref_d else math.nan

    d_ht = t["delta_d_over_l"] - ref_d
    err = t.get("delta_d_error")
    bar = max(AGREE_SIGMAS * err if err is not None else 0.0, AGREE_REL_FLOOR * abs(ref_d))
    slip_ht = max(abs(a - b) for a, b in zip(t["slip_percent"], h["slip_percent"]))
    # MuJoCo's slip % against the time stepper's (wheels MuJoCo cannot resolve skipped); its force count likewise
    mt = [abs(a - b) for a, b in zip(m["slip_percent"], t["slip_percent"]) if a is not None]
    slip_mt = max(mt) if mt else None  # None: MuJoCo resolves no wheel of the case
    unresolved = sum(a is None for a in m["slip_percent"])
    force_mt = max(abs(a - b) for a, b in zip(m["slip_percent_force"], t["slip_percent"]))
    ref = case["hybrid"].get("reference")
    drivers = ""
    if ref is not None:
        dr = max(abs(a - b) for a, b in zip(ref["slip_percent"], t["slip_percent"]))
        dc = slip_ht
        if abs(dr - dc) > AGREE_SLIP:
            drivers = (f"of the hybrid drivers the {'reference' if dr < dc else 'compiled'} one is nearer "
                       f"(slip within {min(dr, dc):.2f} points of the time stepper, the other {max(dr, dc):.2f})")
    if not t["converged"] and err is None:
        outcome = "undecided"
    else:
        outcome = "agree" if abs(d_ht) <= bar and slip_ht <= AGREE_SLIP else "disagree"
    return {"outcome": outcome, "delta_d_gap": rel(d_ht), "error_bar": None if err is None else rel(err),
            "tolerance": rel(bar), "slip_gap": slip_ht, "mujoco_delta_d_gap": rel(m["delta_d_over_l"] - ref_d),
            "mujoco_slip_gap": slip_mt, "mujoco_unresolved": unresolved, "mujoco_force_gap": force_mt,
            "common_floor": m["common_floor"], "drivers": drivers}


def verdict(case: dict) -> str:
    """One line from the numbers (:func:`verdict_numbers`): whether the rigid methods agree within the time
    stepper's error bar, and what that makes of MuJoCo (module docstring)."""
    t = case["timestep"]
    v = verdict_numbers(case)
    if v["outcome"] == "undecided":
        return f"undecided: the time stepper did not converge ({t.get('reason')})"
    drivers = "; " + v["drivers"] if v["drivers"] else ""
    if v["outcome"] == "agree":
        return (f"the hybrid model is right: the time stepper agrees ({v['delta_d_gap']:+.1e} in Delta d, "
                f"bar {v['tolerance']:.1e}; slip within {v['slip_gap']:.2f} points); MuJoCo differs from it by "
                f"{100 * v['mujoco_delta_d_gap']:+.2f} % in Delta d and "
                + ("no wheel's slip compared" if v["mujoco_slip_gap"] is None else
                   f"{v['mujoco_slip_gap']:.1f} slip points")
                + (f" ({v['mujoco_unresolved']} wheel(s) MuJoCo cannot resolve left out)"
                   if v["mujoco_unresolved"] else "")
                + f", {v['mujoco_force_gap']:.1f} as its friction-at-the-cone count: its compliance and step"
                + drivers)
    return (f"the rigid methods disagree beyond the bar: Delta d {v['delta_d_gap']:+.1e} (bar "
            f"{v['tolerance']:.1e}), slip {v['slip_gap']:.2f} points" + (" (time stepper not settled: "
            f"{t.get('reason')})" if not t["converged"] else "") + drivers)


def arbiter_study(out, robot=None, grid: str = "default", jobs: int = 1) -> dict:
    """Every case by the three methods (module docstring), cached under OUT/arbiter/arbiter.json."""
    from pathlib import Path

    from analytic.timestep import TimestepOptions
    from snake_mj.studies.store import keyed_result

    if grid not in GRID_LADDER:
        raise ValueError(f"unknown grid {grid!r}; choose one of {', '.join(GRID_LADDER)}")
    robot = robot or RobotParams()
    if robot != RobotParams():
        raise ValueError("the three-method study runs the paper's robot and the uniform chains (CASES)")
    names = [c[0] for c in CASES] if grid != "tiny" else ["shifted-circle 3.6", "circle 4"]
    key = {"version": 4, "grid": grid, "cases": names, "ladder": list(GRID_LADDER[grid]),
           "robot": robot_identity(robot), "timestep": asdict(TimestepOptions()),
           "compliance": [list(c) for c in COMPLIANCE]}

    def compute() -> dict:
        from snake_mj.studies.engines import engine_identity
        from snake_mj.studies.executor import PointPool

        start = time.perf_counter()
        cases, failed = {}, {}
        with PointPool(ArbiterRun(grid), jobs, quiet=True) as pool:
            for name, res, err in pool.results(names):
                if res is None:
                    failed[name] = err
                else:
                    res["verdict"] = verdict(res)
                    cases[name] = res
        return {"cases": [cases[n] for n in names if n in cases], "failed": failed,
                "questions": {c[0]: c[1] for c in CASES}, "mujoco": engine_identity("mujoco"),
                "wall_s": time.perf_counter() - start}

    return keyed_result(Path(out) / "arbiter" / "arbiter.json", key, compute, field="study")
