"""Shared fixtures: one MiniWorld world per test session (GL start-up costs seconds)."""

import pytest


@pytest.fixture(scope="session")
def world():
    from entl.envs.world import HouseWorld

    return HouseWorld(64)
