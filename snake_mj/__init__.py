"""The wheeled three-link snake with Coulomb stick-slip (Yona & Or): the paper's hybrid model, a MuJoCo model and
the studies on both.

    import snake_mj
    robot = snake_mj.RobotParams()                              # the paper's robot (SI units)
    gait = snake_mj.preset_gait("shifted-circle", omega=4.0)    # Eq. 9; angles [rad], omega [rad/s]
    res = snake_mj.run_periodic(robot, gait)                    # res.metrics.delta_d_over_l, res.as_json()

The names below load on first use (module ``__getattr__``), so ``import snake_mj`` imports neither numpy, numba,
MuJoCo nor dask: RobotParams, ChainParams, LinkParams (robots), preset_gait, wave_gait, load_gait (gaits),
run_periodic, sweep, compare (studies; snake_mj.api), frange (a grid of frequencies).
"""

from __future__ import annotations

#: The package's version, its one source: pyproject.toml reads it (tool.setuptools.dynamic); `snake --version`.
__version__ = "0.2.0"

#: Public name -> the module that defines it.
_EXPORTS = {"RobotParams": "analytic.robot", "ChainParams": "analytic.robot", "LinkParams": "analytic.robot",
            "preset_gait": "analytic.gaits", "wave_gait": "analytic.gaits", "load_gait": "snake_mj.api",
            "run_periodic": "snake_mj.api", "sweep": "snake_mj.api", "compare": "snake_mj.api",
            "frange": "snake_mj.studies.sweep"}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'snake_mj' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # once: later lookups do not come here
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
