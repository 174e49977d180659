"""The public Python interface, re-exported by ``import snake_mj``: a robot, a gait, and the three studies.

Units are SI throughout: lengths [m], masses [kg], g [m/s^2], angles [rad], omega [rad/s], time [s]. Results
are the `snake` command's (the same engines, options and cache files), so a sweep started here resumes from the
command line and back.

Worker processes import the script that started them again. A script that runs a study with ``jobs > 1`` at its
top level, without ``if __name__ == "__main__":``, has its points run on worker threads of its own process instead
(said on stderr; snake_mj.studies.main_guard), and a call made from such a re-import stops at once saying what to
add - never a silent wait.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from analytic.gaits import AnyGait, gait_from_file

if TYPE_CHECKING:
    from analytic.robot import Robot
    from analytic.trajectory import PeriodicResult
    from snake_mj.studies.sweep import SweepOutcome


def load_gait(path: str | Path, omega: float | None = None) -> AnyGait:
    """A Fourier gait read from a JSON or TOML file (docs/gaits.md, "Fourier gaits and the gait file").

    ``omega`` [rad/s] wins over the file's own "omega"; one of them must be given. The file has one entry per
    joint (N - 1 of them for a chain of N links), each phi_j(t) = offset + sum_k (sin_k sin(k omega t) +
    cos_k cos(k omega t)) [rad], or its amplitude/phase form. ValueError names the file and the field.
    """
    return gait_from_file(path, omega=omega)


def _engine_options(engine: str, options: dict) -> tuple:
    """The PeriodicPoint options `snake sweep --engine ENGINE` uses by default, updated by ``options``."""
    import argparse

    from snake_mj.cli.args import engine_options_from_args

    base = dict(engine_options_from_args(argparse.Namespace(engine=engine)))
    base.update(options)
    return tuple(base.items())


def run_periodic(robot: Robot, gait: AnyGait, engine: str = "analytic", method: str = "fixed-point",
                 **options) -> PeriodicResult:
    """The periodic steady state of ``gait`` on ``robot`` (`snake periodic`), in this process.

    robot: RobotParams (the paper's three links; lengths [m], masses [kg], g [m/s^2]) or ChainParams (N links).
    gait: preset_gait / wave_gait / load_gait (angles [rad], omega [rad/s]). engine: "analytic" (the paper's
    hybrid model), "mujoco", "smooth" (regularised Coulomb friction) or "timestep" (Moreau-Jean).
    method: "fixed-point" (Newton on the Poincare map, Floquet multipliers) or "transient" (period after period;
    analytic and smooth only). options: the engine's own settings (e.g. slip_velocity=1e-4 [m/s] for smooth,
    steps_per_period=4096 for timestep). Returns a PeriodicResult: ``.metrics`` (delta_d_over_l: net
    displacement per period over l; delta_theta [rad]; mean_speed [m/s]; slip_percent per wheel [%]),
    ``.converged``, ``.periods``, ``.wall_s`` [s]; ``.as_json()`` is `snake periodic --json`'s object.
    """
    from snake_mj.studies.engines import run_periodic as _run_periodic
    from snake_mj.studies.main_guard import check_not_reimported

    check_not_reimported("snake_mj.run_periodic")
    return _run_periodic(engine, robot, gait, method=method, **dict(_engine_options(engine, options)))


def sweep(robot: Robot, gait: AnyGait, omegas: Sequence[float], out: str | Path, engine: str = "analytic",
          method: str = "fixed-point", jobs: int = 1, scheduler: str | None = None, progress: bool = True,
          **options) -> SweepOutcome:
    """A frequency sweep of ``gait`` on ``robot`` to the CSV file ``out`` (`snake sweep`): written as it goes,
    resumed by a rerun (finished points are reused), refused where the file holds another sweep's points.

    omegas: the gait frequencies [rad/s] (snake_mj.studies.sweep.frange(lo, hi, step) makes a grid); the gait's
    own omega is ignored. engine, method, options: as :func:`run_periodic`. jobs: points at once (1: in this
    process; more: an embedded dask cluster, threads where the engine releases the GIL). scheduler: a dask
    scheduler address (tcp://host:8786) to run on instead. Returns a SweepOutcome: ``.rows`` (one dict per omega,
    the CSV's columns: delta_d_over_l, delta_theta [rad], mean_speed [m/s], slip_percent_i [%], converged,
    error ...), ``.computed``, ``.reused``, ``.held`` (points in the file), ``.path``.
    """
    from snake_mj.studies.engines import PeriodicPoint
    from snake_mj.studies.main_guard import check_not_reimported
    from snake_mj.studies.sweep import sweep as _sweep

    check_not_reimported("snake_mj.sweep")
    omegas = [float(w) for w in omegas]
    if not omegas:
        raise ValueError("omegas is empty: give the frequencies [rad/s] to sweep")
    fn = PeriodicPoint(engine, robot, gait.with_omega(omegas[0]), method=method,
                       options=_engine_options(engine, options))
    return _sweep(fn, omegas, Path(out), jobs=jobs, label=f"sweep {engine} {gait.name}", scheduler=scheduler,
                  progress=progress)


def compare(gait: str | AnyGait, out: str | Path, robot: Robot | None = None, omegas: Sequence[float] | None = None,
            engines: tuple[str, str] = ("analytic", "mujoco"), jobs: int = 2, grid: str = "default",
            scheduler: str | None = None, progress: bool = True) -> dict:
    """Two engines on one gait's sweep (`snake compare`): both sweeps to OUT/<engine>.csv (resumable), their
    point-by-point differences and summary to OUT/agreement.json, which is also returned.

    gait: a preset's name ("shifted-circle", "ellipse", "circle": omega sweeps; "amplitude-shifted-circle",
    "amplitude-ellipse": sweeps of the amplitude beta [rad] at omega 0.3 rad/s) or a gait object (preset_gait,
    wave_gait, load_gait), swept over omega. robot: as :func:`run_periodic` (default: the paper's).
    omegas: the grid [rad/s] (or the betas [rad] of an amplitude preset); default the plan's ``grid``
    ("tiny", "default", "full"). engines: the reference side and the engine held against it (analytic, mujoco,
    smooth, timestep). The summary gives delta_d_rel_max (relative |Delta d| difference), delta_d_abs_max
    (|Delta d| / l), delta_theta_abs_max [rad], slip_percent_abs_max [% points], and for the paper's three-link
    omega sweeps the characteristic frequencies' differences [rad/s].
    """
    from snake_mj.studies.compare import compare as _compare
    from snake_mj.studies.main_guard import check_not_reimported

    check_not_reimported("snake_mj.compare")
    return _compare(gait, Path(out), robot=robot, values=None if omegas is None else [float(w) for w in omegas],
                    jobs=jobs, engines=tuple(engines), progress=progress, grid=grid, scheduler=scheduler)
