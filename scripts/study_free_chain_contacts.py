"""Study: why the MuJoCo prototype's free chain chatters at omega = 10 - physics or numerics?

Ladder rung (a) (a free chain on wheel pairs, track 0.08 m, wheel radius 0.02 m, centre of mass at the axle)
runs the shifted circle at omega = 10 while one solver or contact setting changes at a time: the timestep,
the contacts' solref time constant and damping ratio, impratio with and without the noslip pass, noslip
iterations, the friction cone, the per-tyre time-constant rescaling, the contact margin. For each it prints
whether ``periodic`` converged, the period-to-period residual, Delta d / l and slip %, the raw range of
N_i(t) / (m_i g), the same range of the running median over the contacts' time constant
(snake_mj.mujoco_engine.sim.normal_force_summary), the count of isolated one-step spikes, and the steps
with a wheel out of contact (hops). The hybrid model with the coupled normal forces (robot.load =
PrototypeOptions.load_geometry()) is the reference.

    python scripts/study_free_chain_contacts.py                # the table (about 5 minutes on one core)
    python scripts/study_free_chain_contacts.py --only base,nos0_imp1
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field, replace

import mujoco

import snake_mj.mujoco_engine.sim as sim
from analytic import RobotParams, preset_gait
from analytic.poincare import periodic_fixed_point
from snake_mj.mujoco_engine.prototype import PrototypeOptions, build_prototype_model
from snake_mj.mujoco_engine.sim import SimOptions, normal_force_summary, periodic

RUNG_A = PrototypeOptions(free_chain=True, track=0.08, wheel_radius=0.02)
#: solimp (dmin, dmax) of models/snake.xml (MuJoCo's default), which the free chain used before FREE_CHAIN_IMPEDANCE.
XML_IMPEDANCE = (0.9, 0.95)


@dataclass(frozen=True)
class Case:
    """One setting changed from the model as shipped (None keeps the model's value)."""

    name: str
    dt_max: float = 2e-4
    impratio: float | None = None
    noslip: int | None = None
    cone: str | None = None             # "pyramidal" | "elliptic"
    tc_scale: float = 1.0               # every pair's solref timeconst x this
    dampratio: float | None = None
    equal_tyres: bool = True            # False: one solref for every tyre (undo the rescaling)
    impedance: tuple[float, float] | None = None  # solimp (dmin, dmax); None: the build's (prototype.py)
    prototype: PrototypeOptions = field(default=RUNG_A)


_OLD = {"impedance": XML_IMPEDANCE}
#: Each setting with the XML's impedance (the free chain before FREE_CHAIN_IMPEDANCE), then the fix and its checks.
CASES = [
    Case("xml solimp", **_OLD),
    Case("dt/2", dt_max=1e-4, **_OLD),
    Case("dt/4", dt_max=5e-5, **_OLD),
    Case("tc x0.5", tc_scale=0.5, **_OLD),
    Case("tc x2", tc_scale=2.0, **_OLD),
    Case("tc x5", tc_scale=5.0, **_OLD),
    Case("damp 0.5", dampratio=0.5, **_OLD),
    Case("damp 2", dampratio=2.0, **_OLD),
    Case("imp 1e-4", impratio=1e-4, **_OLD),
    Case("imp 1e-2", impratio=1e-2, **_OLD),
    Case("imp 1e-2 nos0", impratio=1e-2, noslip=0, **_OLD),
    Case("imp 1 nos0", impratio=1.0, noslip=0, **_OLD),
    Case("imp 1e-6 nos0", noslip=0, **_OLD),
    Case("nos 5", noslip=5, **_OLD),
    Case("nos 200", noslip=200, **_OLD),
    Case("pyramidal", cone="pyramidal", **_OLD),
    Case("no tyre rescale", equal_tyres=False, **_OLD),
    Case("solimp 0.99", impedance=(0.99, 0.99)),
    Case("solimp 0.9", impedance=(0.9, 0.9)),
    Case("solimp 0.7", impedance=(0.7, 0.7)),
    Case("shipped (0.5)"),
    Case("solimp 0.3", impedance=(0.3, 0.3)),
    Case("shipped, dt/2", dt_max=1e-4),
    Case("shipped, tc x2", tc_scale=2.0),
    Case("shipped, nos 0", noslip=0),
]


def _builder(case: Case, dt: float):
    """build_prototype_model with the case's edits applied to the compiled model (what sim.Runner calls)."""

    def build(robot, prototype=None, options=None, path=None):
        kw = {} if path is None else {"path": path}
        m = build_prototype_model(robot, prototype, options, **kw)
        if case.impratio is not None:
            m.opt.impratio = case.impratio
        if case.noslip is not None:
            m.opt.noslip_iterations = case.noslip
        if case.cone is not None:
            m.opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL if case.cone == "pyramidal" else mujoco.mjtCone.mjCONE_ELLIPTIC
        if not case.equal_tyres:
            m.pair_solref[:, 0] = m.pair_solref[:, 0].min()
        m.pair_solref[:, 0] *= case.tc_scale
        if case.impedance is not None:
            m.pair_solimp[:, :2] = case.impedance
        if case.dampratio is not None:
            m.pair_solref[:, 1] = case.dampratio
        m.pair_solreffriction[:, 0] = 2.0 * dt / m.pair_solimp[:, 1]  # deadbeat noslip target (models/README.md)
        return m

    return build


def run_case(case: Case, robot, gait, max_periods: int) -> dict:
    dt = gait.period / math.ceil(gait.period / case.dt_max)
    orig = sim.build_prototype_model
    sim.build_prototype_model = _builder(case, dt)
    try:
        t0 = time.perf_counter()
        res = periodic(robot, gait, max_periods=max_periods, options=SimOptions(dt_max=case.dt_max),
                       prototype=case.prototype)
        wall = time.perf_counter() - t0
    finally:
        sim.build_prototype_model = orig
    tc = float(_builder(case, dt)(robot, case.prototype).pair_solref[:, 0].min())
    s = normal_force_summary(res.trajectory, robot, window=tc)
    return {"res": res, "summary": s, "wall": wall}


def _rng(pairs) -> str:
    return f"{min(p[0] for p in pairs):.3f}-{max(p[1] for p in pairs):.3f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--omega", type=float, default=10.0)
    ap.add_argument("--gait", default="shifted-circle")
    ap.add_argument("--com-height", type=float, default=0.0)
    ap.add_argument("--max-periods", type=int, default=60)
    ap.add_argument("--only", default="", help="comma-separated case names")
    ap.add_argument("--full-prototype", action="store_true", help="PrototypeOptions.prototype() (ladder rung e)")
    a = ap.parse_args()
    robot = RobotParams()
    gait = preset_gait(a.gait, a.omega)
    proto = PrototypeOptions.prototype() if a.full_prototype else replace(RUNG_A, com_height=a.com_height)
    hyb = periodic_fixed_point(replace(robot, load=proto.load_geometry()), gait)
    nfr = hyb.info.get("normal_force_ratio")
    print(f"{a.gait} omega = {a.omega:g}, {proto}; hybrid model (coupled N): "
          f"Delta d / l {hyb.metrics.delta_d_over_l:.5f}, slip % "
          f"{' / '.join(f'{x:.1f}' for x in hyb.metrics.slip_percent)}, N/mg {nfr}")
    only = {x.strip() for x in a.only.split(",") if x.strip()}
    hdr = (f"{'case':16s} {'conv':>4s} {'per':>4s} {'resid':>8s} {'dd/l':>8s} {'slip %':>17s} {'N/mg raw':>12s} "
           f"{'N/mg median':>12s} {'spikes':>6s} {'hops':>5s} {'wall':>5s}")
    print(hdr)
    for case in CASES:
        if only and case.name not in only:
            continue
        case = replace(case, prototype=proto)
        try:
            out = run_case(case, robot, gait, a.max_periods)
        except (RuntimeError, ValueError) as exc:
            print(f"{case.name:16s} failed: {exc}")
            continue
        res, s = out["res"], out["summary"]
        m = res.metrics
        print(f"{case.name:16s} {str(res.converged)[0]:>4s} {res.periods:4d} {res.info['residual']:8.1e} "
              f"{m.delta_d_over_l:8.5f} {' / '.join(f'{x:4.1f}' for x in m.slip_percent):>17s} "
              f"{_rng(s.raw):>12s} {_rng(s.filtered):>12s} {sum(s.spikes):6d} {sum(s.hops):5d} {out['wall']:5.1f}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
