"""Shared fixtures: one MiniWorld world per test session (GL start-up costs seconds), and
single-threaded torch (tests use tiny tensors; spinning threads on a shared machine cost 10x)."""

import pytest


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def world():
    from entl.envs.world import HouseWorld

    return HouseWorld(64)
