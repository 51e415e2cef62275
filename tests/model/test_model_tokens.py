"""Pose/action/goal tokens: binning round trips within half a bin, relative frames, goals."""

import numpy as np
import pytest

from entl.model import tokens as tk


def test_position_round_trip_within_half_bin():
    x = np.random.default_rng(0).uniform(-99.9, 99.9, size=10000)
    back = tk.tokens_to_pose(np.stack([tk.position_bins(x), tk.position_bins(-x), np.zeros_like(x, int)], -1))
    assert np.abs(back[:, 0] - x).max() <= tk.POS_BIN_M / 2 + 1e-9
    assert np.abs(back[:, 1] + x).max() <= tk.POS_BIN_M / 2 + 1e-9
    assert tk.position_bins(np.array([-100.0, 0.0, 99.9, 500.0])).tolist() == [0, 1000, 1999, 1999]


def test_heading_round_trip_within_half_bin_and_wraps():
    th = np.random.default_rng(1).uniform(0, 360, size=10000)
    back = tk.heading_bins(th) * tk.HEADING_BIN_DEG
    err = np.abs((back - th + 180) % 360 - 180)
    assert err.max() <= tk.HEADING_BIN_DEG / 2 + 1e-9
    assert tk.heading_bins(np.array([0.0, 3.6, 359.0, -3.6, 720.0])).tolist() == [0, 1, 0, 99, 0]


def test_pose_tokens_relative_to_first_frame():
    # start at (5, 5) facing +y (90°); a step "forward" is +y in the world
    pose = np.array([[5.0, 5.0, 90.0, 0.0], [5.0, 6.0, 90.0, 0.0], [4.0, 6.0, 120.0, 30.0]])
    tok = tk.pose_tokens(pose)
    assert tok[0].tolist() == [tk.ORIGIN_BIN, tk.ORIGIN_BIN, 0]
    assert tok[1].tolist() == [tk.ORIGIN_BIN + 10, tk.ORIGIN_BIN, 0]   # 1 m ahead
    assert tok[2].tolist() == [tk.ORIGIN_BIN + 10, tk.ORIGIN_BIN + 10, round(30 / 3.6)]  # 1 m left
    rel = tk.tokens_to_pose(tok)
    world = tk.to_world(rel, pose[0, :3])
    assert np.abs(world[:, :2] - pose[:, :2]).max() <= 0.05 * np.sqrt(2) + 1e-9


def test_relative_pose_inverse_random():
    rng = np.random.default_rng(2)
    pose = np.c_[rng.uniform(-20, 20, (50, 2)), rng.uniform(0, 360, 50)]
    rel = tk.relative_pose(pose)
    world = tk.to_world(rel, pose[0])
    assert np.allclose(world[:, :2], pose[:, :2], atol=1e-9) and np.allclose(world[:, 2], pose[:, 2], atol=1e-9)
    # batched: each sequence uses its own first frame
    both = tk.pose_tokens(np.stack([pose, pose[::-1]]))
    assert both.shape == (2, 50, 3) and (both[:, 0] == [1000, 1000, 0]).all()


def test_goals():
    assert tk.objectnav_goal(4).tolist() == [tk.TASK_OBJECTNAV, 4, 0]
    assert tk.no_goal().tolist() == [tk.TASK_NONE, 0, 0]
    g = tk.pointnav_goal([1.23, -4.56])
    assert g[0] == tk.TASK_POINTNAV and np.allclose(tk.goal_offset(g), [1.2, -4.6])
    gw = tk.pointnav_goal_world([5.0, 7.0], origin=np.array([5.0, 5.0, 90.0]))  # 2 m ahead
    assert gw.tolist() == [tk.TASK_POINTNAV, 1020, 1000]
    with pytest.raises(ValueError):
        tk.goal_offset(tk.objectnav_goal(1))


def test_actions():
    assert tk.ACTIONS[tk.STOP] == "Stop" and tk.NUM_ACTIONS == 7
    assert tk.check_actions(np.array([0, 6], np.int8)).dtype == np.int64
    with pytest.raises(ValueError, match="0..6"):
        tk.check_actions(np.array([7]))
