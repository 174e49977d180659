"""Record the slip signals of the hybrid model and MuJoCo on a few points (issue 32's measurements).

For each named point: the hybrid model's measured period (t, slipping, v) and MuJoCo's last period
(t, v_i, lam_i, N_i, friction-at-the-cone flags), saved to OUT/<name>.npz, so the slip estimators can be
measured against the exact slip intervals without re-simulating.

    python3 scripts/measure_slip.py OUT NAME [NAME ...]     (names: see POINTS)
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from analytic.gaits import preset_gait, wave_gait
from analytic.robot import ChainParams, RobotParams
from snake_mj.mujoco_engine.sim import periodic
from snake_mj.studies.compare import _BETAS_FULL
from snake_mj.studies.engines import run_periodic

P = RobotParams()
POINTS = {
    "sc3.6": (P, lambda r: preset_gait("shifted-circle", 3.6)),
    "sc6": (P, lambda r: preset_gait("shifted-circle", 6.0)),
    "sc10": (P, lambda r: preset_gait("shifted-circle", 10.0)),
    "ell4.8": (P, lambda r: preset_gait("ellipse", 4.8)),
    "ell4.0": (P, lambda r: preset_gait("ellipse", 4.0)),
    "circ4": (P, lambda r: preset_gait("circle", 4.0)),
    "circ5": (P, lambda r: preset_gait("circle", 5.0)),
    "circ6": (P, lambda r: preset_gait("circle", 6.0)),
    "asc13": (P, lambda r: preset_gait("amplitude-shifted-circle", 0.3, _BETAS_FULL[13])),
    "asc10": (P, lambda r: preset_gait("amplitude-shifted-circle", 0.3, _BETAS_FULL[10])),
    "aell13": (P, lambda r: preset_gait("amplitude-ellipse", 0.3, _BETAS_FULL[13])),
    "aell10": (P, lambda r: preset_gait("amplitude-ellipse", 0.3, _BETAS_FULL[10])),
    "m0heavy-sc5": (RobotParams(m0=0.3), lambda r: preset_gait("shifted-circle", 5.0)),
    "m1light-ell4.8": (RobotParams(m1=0.1, m2=0.1), lambda r: preset_gait("ellipse", 4.8)),
    "mu0.3-sc6": (RobotParams.with_mu(0.3), lambda r: preset_gait("shifted-circle", 6.0)),
    "mu0.1-ell4": (RobotParams.with_mu(0.1), lambda r: preset_gait("ellipse", 4.0)),
    "eta0.8-sc6": (RobotParams(h=0.08), lambda r: preset_gait("shifted-circle", 6.0)),
    "eta1.3-ell4.8": (RobotParams(h=0.13), lambda r: preset_gait("ellipse", 4.8)),
    "N4w3": (ChainParams.uniform(4), lambda r: wave_gait(3, 0.3, 1.2, 3.0)),
    "N4w6": (ChainParams.uniform(4), lambda r: wave_gait(3, 0.3, 1.2, 6.0)),
    "N4b.5w3": (ChainParams.uniform(4), lambda r: wave_gait(3, 0.5, 1.0, 3.0)),
    "N4b.8w6": (ChainParams.uniform(4), lambda r: wave_gait(3, 0.8, 0.5 * math.pi, 6.0)),
    "N5w4": (ChainParams.uniform(5), lambda r: wave_gait(4, 0.5, 0.5 * math.pi, 4.0)),
    "N5w3": (ChainParams.uniform(5), lambda r: wave_gait(4, 0.5, 0.5 * math.pi, 3.0)),
}


def main(out: str, names: list[str]) -> None:
    Path(out).mkdir(parents=True, exist_ok=True)
    for name in names:
        robot, make = POINTS[name]
        gait = make(robot)
        t0 = time.perf_counter()
        method = "transient" if robot.n_links > 3 else "fixed-point"
        ra = run_periodic("analytic", robot, gait, method=method)
        ta = ra.trajectory.window(ra.trajectory.t[-1] - ra.trajectory.period, ra.trajectory.t[-1])
        t1 = time.perf_counter()
        rm = periodic(robot, gait, start="hybrid", min_periods=2)
        tm = rm.trajectory
        np.savez(Path(out) / f"{name}.npz", a_t=ta.t, a_slip=ta.slipping, a_v=ta.slip_velocity,
                 a_pct=np.array(ra.metrics.slip_percent), m_t=tm.t, m_v=tm.slip_velocity, m_lam=tm.lam,
                 m_normal=tm.normal, m_bound=tm.friction_at_bound, mus=robot.mus, l=robot.length_scale,
                 omega=gait.omega, m_pct=np.array(rm.metrics.slip_percent),
                 m_force=np.array(rm.info["slip_percent_force"]), a_conv=ra.converged, m_conv=rm.converged,
                 dd=[ra.metrics.delta_d_over_l, rm.metrics.delta_d_over_l])
        print(f"{name}: hybrid {time.perf_counter() - t0 - (time.perf_counter() - t1):.1f} s, mujoco "
              f"{time.perf_counter() - t1:.1f} s, {rm.periods} periods, exact {np.round(ra.metrics.slip_percent, 2)}"
              f" mj {np.round(rm.metrics.slip_percent, 2)} force {np.round(rm.info['slip_percent_force'], 2)}",
              flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
