"""Shared fixtures: the paper's robot and cached periodic solutions (deterministic, no randomness
beyond seeded generators)."""

from __future__ import annotations

import functools
import time

import pytest

from analytic import RobotParams, preset_gait
from analytic.periodic import periodic_solution


@pytest.fixture(scope="session")
def robot() -> RobotParams:
    return RobotParams()


@functools.cache
def cached_periodic(gait: str, omega: float, g: float = 9.81):
    return periodic_solution(RobotParams(g=g), preset_gait(gait, omega))


@pytest.fixture(scope="session")
def tiny_report(tmp_path_factory):
    """The tiny report (every section, two points a sweep), built once for every test that reads it, with its
    sweeps on a real dask scheduler and two `dask worker` processes started for it (what `snake report
    --scheduler` does; tests/test_maps.py checks that the tasks ran there): (directory, summary with
    ``scheduler_tasks``, wall seconds)."""
    from real_cluster import finished_tasks, real_cluster, stop

    from snake_mj.report.build import build_report
    from snake_mj.studies.executor import on_scheduler

    out = tmp_path_factory.mktemp("report")
    procs, address = real_cluster(tmp_path_factory.mktemp("cluster"), 2)
    try:
        t0 = time.perf_counter()
        with on_scheduler(address, quiet=True):
            summary = build_report(out, grid="tiny", jobs=2)
        wall = time.perf_counter() - t0
        summary["scheduler_tasks"] = finished_tasks(address)
    finally:
        for p in procs:
            stop(p)
    return out, summary, wall


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``-n``, with ``--dist loadgroup``), every test that reads the tiny report runs on one
    worker, so the report is built once per run rather than once per worker."""
    for item in items:
        if "tiny_report" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("tiny_report"))
