"""The PointNav goal in the agent's frame (``ego_goal_features``) and the motion since the last
frame (``motion_features``), on hand-checkable poses."""

import math

import torch

from entl.model import tokens as tk
from entl.model.model import ego_goal_features, motion_features

O = tk.ORIGIN_BIN


def tail(pose, goal):
    """(sin bearing, cos bearing, log1p distance, within 0.2 m, within 0.5 m) of one state."""
    f = ego_goal_features(torch.tensor([[pose]]), torch.tensor([[goal]]))
    return f[0, 0, -5:].tolist()


def close(a, b):
    return all(abs(x - y) < 1e-5 for x, y in zip(a, b))


def test_bearing_and_distance_in_the_agents_frame():
    one_m_left = [tk.TASK_POINTNAV, O, O + 10]  # 1 m to the left of the first frame's heading
    # facing the first frame's heading: the goal is 90° to the left, 1 m away
    assert close(tail([O, O, 0], one_m_left), [1.0, 0.0, math.log(2.0), 0.0, 0.0])
    # turned 90° left (25 bins of 3.6°): the same goal is straight ahead
    assert close(tail([O, O, 25], one_m_left), [0.0, 1.0, math.log(2.0), 0.0, 0.0])
    # walked 0.8 m left, facing left: 0.2 m ahead, within the success radius
    assert close(tail([O, O + 8, 25], one_m_left), [0.0, 1.0, math.log(1.2), 1.0, 1.0])
    # behind the agent
    assert close(tail([O, O + 20, 25], one_m_left), [0.0, -1.0, math.log(2.0), 0.0, 0.0])


def test_zero_for_objectnav_and_no_goal():
    for goal in ([tk.TASK_OBJECTNAV, 3, 0], [tk.TASK_NONE, 0, 0]):
        f = ego_goal_features(torch.tensor([[[O + 5, O - 7, 40]]]), torch.tensor([[goal]]))
        assert f.abs().sum() == 0


def motion(prev, pose):
    """(forward, left in 0.25 m steps, sin turn, cos turn − 1, stayed) of one state."""
    return motion_features(torch.tensor([[prev]]), torch.tensor([[pose]]))[0, 0].tolist()


def test_motion_since_the_last_frame_in_its_frame():
    # 0.2 m along the first frame's x axis while facing it: 0.8 steps ahead
    assert close(motion([O, O, 0], [O + 2, O, 0]), [0.8, 0.0, 0.0, 0.0, 0.0])
    # facing 90° left (25 bins), the same axis is to the right; a 0.2 m move along y is ahead
    assert close(motion([O, O, 25], [O + 2, O, 25]), [0.0, -0.8, 0.0, 0.0, 0.0])
    assert close(motion([O, O, 25], [O, O + 2, 25]), [0.8, 0.0, 0.0, 0.0, 0.0])
    # a turn of 25 bins to the left (across the wrap-around as well)
    assert close(motion([O, O, 90], [O, O, 15]), [0.0, 0.0, 1.0, -1.0, 0.0])
    # a blocked move: nothing changed
    assert close(motion([O, O, 40], [O, O, 40]), [0.0, 0.0, 0.0, 0.0, 1.0])
    # the first frame has no previous pose: no motion features at all
    assert close(motion([tk.POS_BINS, tk.POS_BINS, tk.HEADING_BINS], [O, O, 0]), [0.0] * 5)
