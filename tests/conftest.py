"""Shared fixtures: the paper's robot and cached periodic solutions (deterministic, no randomness
beyond seeded generators)."""

from __future__ import annotations

import functools

import pytest

from analytic import RobotParams, preset_gait
from analytic.periodic import periodic_solution


@pytest.fixture(scope="session")
def robot() -> RobotParams:
    return RobotParams()


@functools.cache
def cached_periodic(gait: str, omega: float, g: float = 9.81):
    return periodic_solution(RobotParams(g=g), preset_gait(gait, omega))
