"""The motion encoder's warp: a commanded turn, as the pinhole camera sees it."""

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from entl.model import tokens as tk
from entl.model.motion import MotionEncoder, commanded_yaw, turn_grid


def warp(img: np.ndarray, yaw: float) -> np.ndarray:
    x = torch.from_numpy(img).permute(2, 0, 1)[None].float()
    grid = turn_grid(torch.tensor([yaw]), *img.shape[:2])
    return F.grid_sample(x, grid, align_corners=False)[0].permute(1, 2, 0).numpy()


def test_no_turn_is_the_identity():
    img = np.random.default_rng(0).random((8, 8, 3)).astype(np.float32)
    np.testing.assert_allclose(warp(img, 0.0), img, atol=1e-5)


def test_a_left_turn_brings_the_left_edge_to_the_centre():
    # at a 60° field of view, what lay 30° left of the axis (the left edge) is now straight ahead
    centre = turn_grid(torch.tensor([30.0]), 1, 1)[0, 0, 0]  # one pixel: the optical axis
    assert float(centre[0]) == pytest.approx(-1.0) and float(centre[1]) == pytest.approx(0.0)
    # the right pixel of a 1×2 view (x = 1/2) lay 30° further left in the old view
    g = turn_grid(torch.tensor([30.0]), 1, 2)[0, 0, 1]  # pixel centres at x = ±1/2
    bearing = math.degrees(math.atan(0.5 * math.tan(math.radians(30)))) - 30
    assert float(g[0]) == pytest.approx(math.tan(math.radians(bearing)) / math.tan(math.radians(30)))
    # the left half of the new view was never seen: it samples outside the old frame
    g = turn_grid(torch.tensor([30.0]), 4, 4)[0]
    assert (g[:, :2, 0] < -1).all() and (g[:, 2:, 0].abs() < 1).all()


def test_commanded_yaw():
    actions = torch.tensor([0, 1, 2, 3, 4, 5, 6, tk.NUM_ACTIONS])
    assert commanded_yaw(actions).tolist() == [0, 0, 30, -30, 0, 0, 0, 0]


@pytest.mark.parametrize("action", [2, 3])
def test_the_warp_matches_a_rendered_turn(world, action):
    """Turning by the commanded 30° and warping the frame before it by the same yaw gives the
    frame after it, where both see the scene; the other way round does not."""
    from entl.envs.house import generate_house

    world.load(generate_house("train", 3))
    before = world.render_rgb().astype(np.float32)
    world.apply(action, "none", np.random.default_rng(0))
    after = world.render_rgb().astype(np.float32)
    yaw = 30.0 if action == 2 else -30.0
    seen = warp(np.ones_like(before), yaw) > 0.999  # pixels the warped frame fully covers
    err = np.abs(warp(before, yaw) - after)[seen].mean()
    wrong = np.abs(warp(before, -yaw) - after)[warp(np.ones_like(before), -yaw) > 0.999].mean()
    unwarped = np.abs(before - after).mean()
    assert seen.mean() > 0.3
    assert err < 0.5 * wrong and err < 0.5 * unwarped


def test_the_feature_is_zero_without_a_previous_frame():
    enc = MotionEncoder(4, 8)
    rgb = torch.randint(0, 256, (1, 3, 16, 16, 3), dtype=torch.uint8)
    prev = torch.cat([torch.zeros_like(rgb[:, :1]), rgb[:, :-1]], 1)
    out = enc(rgb, prev, torch.tensor([[tk.NUM_ACTIONS, 2, 0]]))
    assert (out[0, 0] == 0).all() and (out[0, 1:] != 0).any()


def test_the_cost_volume_reads_a_stochastic_turn(world):
    """Rendered turns under the stochastic profile (30° ± 2°): the residual of the cost volume's
    minimum is the turn's deviation from 30° to a fraction of a degree."""
    from entl.envs.house import generate_house
    from entl.model.motion import YAW_OFFSETS_DEG, yaw_costs, yaw_features

    rng = np.random.default_rng(0)
    errs, devs = [], []
    for house in range(4):
        world.load(generate_house("train", house))
        for _ in range(4):
            a = int(rng.integers(2, 4))
            before, p0 = world.render_rgb(), world.pose()
            world.apply(a, "stochastic", rng)
            after, p1 = world.render_rgb(), world.pose()
            nominal = 30.0 if a == 2 else -30.0
            dev = (p1[2] - p0[2] + 180) % 360 - 180 - nominal
            t = lambda x: torch.from_numpy(x).permute(2, 0, 1)[None].float() / 255 - 0.5  # noqa: E731
            est = float(yaw_features(yaw_costs(t(before), t(after), torch.tensor([nominal])))[0, -1]) * YAW_OFFSETS_DEG[-1]
            errs.append(abs(est - dev))
            devs.append(abs(dev))
    assert np.mean(devs) > 0.8  # the turns were noisy
    assert np.mean(errs) < 0.3, errs
