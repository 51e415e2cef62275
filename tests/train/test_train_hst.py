"""HST relabelling on hand-built sequences."""

import numpy as np
import pytest

from entl.model import tokens as tk
from entl.train.hst import hindsight_relabel

F, L, R, STOP = 0, 2, 3, tk.STOP
NONE = [tk.TASK_NONE, 0, 0]
OBJ, PN = tk.TASK_OBJECTNAV, tk.TASK_POINTNAV


def poses(T, step=1):
    """A straight walk: x grows and y falls by ``step`` bins per frame."""
    return np.stack([1000 + step * np.arange(T), 1000 - step * np.arange(T), np.zeros(T, int)], 1)


def test_objectnav_states_and_next_stop_goals():
    T = 6
    vis = np.zeros((T, 3), bool)
    vis[2, 1] = True  # category 1 visible at t=2
    act = np.array([F, F, L, F, R, F])
    goal, label = hindsight_relabel(vis, poses(T), act, np.random.default_rng(0), task=OBJ)
    assert label.tolist() == [F, F, STOP, F, R, F]
    assert goal[:3].tolist() == [[OBJ, 1, 0]] * 3  # t=0,1 take the goal of the next stop
    assert goal[3:].tolist() == [NONE] * 3  # nothing stops after t=2


def test_objectnav_several_visible_categories_deterministic_per_seed():
    T = 40
    vis = np.ones((T, 4), bool)
    act = np.full(T, F)
    a = hindsight_relabel(vis, poses(T), act, np.random.default_rng(5), task=OBJ)
    b = hindsight_relabel(vis, poses(T), act, np.random.default_rng(5), task=OBJ)
    c = hindsight_relabel(vis, poses(T), act, np.random.default_rng(6), task=OBJ)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    assert set(a[0][:, 1]) == {0, 1, 2, 3} and (a[0][:, 0] == OBJ).all()
    assert (a[1] == STOP).all()


def test_pointnav_gap_one_makes_every_state_its_own_goal():
    T = 5
    goal, label = hindsight_relabel(np.zeros((T, 2), bool), poses(T, step=3), np.full(T, F),
                                    np.random.default_rng(0), task=PN, max_gap=1)
    assert (label == STOP).all()
    assert goal.tolist() == [[PN, 1000 + 3 * t, 1000 - 3 * t] for t in range(T)]


def test_pointnav_goals_point_at_the_next_stop_state():
    T = 300
    vis = np.zeros((T, 2), bool)
    vis[10:20, 0] = True  # an ObjectNav state does not matter to a PointNav sequence
    act = np.array([F, L, R] * 100)
    goal, label = hindsight_relabel(vis, poses(T, step=3), act, np.random.default_rng(2), task=PN, max_gap=40)
    stops = np.flatnonzero(label == STOP)
    assert stops[0] < 40 and len(stops) >= T // 40 and np.diff(stops).max() <= 40  # gaps ≤ max_gap
    assert (goal[:stops[-1] + 1, 0] == PN).all()
    for t in range(stops[-1] + 1):
        nxt = stops[stops >= t][0]  # every state's goal is the position of the next stop state
        assert goal[t].tolist() == [PN, 1000 + 3 * nxt, 1000 - 3 * nxt]
    assert goal[stops[-1] + 1:].tolist() == [NONE] * (T - 1 - stops[-1])
    other = label != STOP  # only goals and labels changed: non-stop labels are the actions taken
    assert np.array_equal(label[other], act[other])


def test_pointnav_states_near_their_goal_stop_and_recorded_stop_is_kept():
    # the agent turns on the spot for frames 2..4 (same position), then moves on; a recorded Stop
    # at the end. With max_gap=T, stop states are the recorded Stop plus one drawn state.
    T = 8
    p = np.array([[1000, 1000, 0], [1001, 1000, 0], [1002, 1000, 0], [1002, 1000, 10], [1002, 1000, 20],
                  [1003, 1000, 20], [1004, 1000, 20], [1005, 1000, 20]])
    act = np.array([F, F, L, L, F, F, F, STOP])
    for seed in range(20):
        goal, label = hindsight_relabel(np.zeros((T, 1), bool), p, act, np.random.default_rng(seed),
                                        task=PN, max_gap=T)
        assert label[-1] == STOP and goal[-1].tolist() == [PN, 1005, 1000]
        for t in range(T):  # Stop exactly where the state is within 1.5 bins of its own goal
            near = np.hypot(*(p[t, :2] - goal[t, 1:3])) <= 1.5
            assert (label[t] == STOP) == near or act[t] == STOP
            if goal[t].tolist() == [PN, 1002, 1000]:
                assert label[t] in (STOP, F) and (label[t] == STOP) == (t >= 1)


def test_task_drawn_from_rng_when_not_given():
    T = 30
    vis = np.zeros((T, 2), bool)
    vis[5, 1] = True
    tasks = {int(hindsight_relabel(vis, poses(T), np.full(T, F), np.random.default_rng(s), max_gap=5)[0][0, 0])
             for s in range(20)}
    assert tasks == {PN, OBJ}
    with pytest.raises(ValueError):
        hindsight_relabel(vis, poses(T), np.full(T, F), np.random.default_rng(0), task=tk.TASK_NONE)


def test_pointnav_goals_never_reach_past_a_tour_leg():
    # a tour reaches a target at t=4 and t=11 (leg starts); whatever the renewal process draws,
    # every state's goal is the next stop state's position and no leg start lies before it
    T = 16
    legs = np.zeros(T, bool)
    legs[[4, 11]] = True
    act = np.full(T, F)
    act[-1] = STOP
    for seed in range(30):
        goal, label = hindsight_relabel(np.zeros((T, 1), bool), poses(T, step=3), act, np.random.default_rng(seed),
                                        task=PN, max_gap=T, leg_start=legs)
        stops = np.flatnonzero(label == STOP)
        assert {4, 11, T - 1} <= set(stops.tolist())
        for t in range(T):
            nxt = stops[stops >= t][0]
            assert goal[t].tolist() == [PN, 1000 + 3 * nxt, 1000 - 3 * nxt]
            assert not legs[t + 1:nxt].any()  # the goal lies inside t's own leg


def test_leg_starts_come_from_the_recorded_target_and_skip_episode_starts():
    from entl.train.data import WindowDataset

    n = 12
    target = np.array([0, 0, 1, 1, 1, 2, 0, 0, 0, 1, 1, 1])  # episode 2 starts at frame 6
    arrays = {"action": np.zeros(n, np.int8), "pose": np.zeros((n, 4)), "visible": np.zeros((n, 2), bool),
              "target": target}
    ds = WindowDataset(np.zeros((n, 4)), arrays, [0, 6], [6, 12], window=3)
    assert np.flatnonzero(ds.leg_start).tolist() == [2, 5, 9]


def test_two_targets_of_one_category_in_a_row_are_two_legs_when_the_instance_is_recorded():
    from entl.train.data import UNKNOWN_INSTANCE, WindowDataset

    n = 12
    target = np.array([0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0])  # episode 2 starts at frame 6
    instance = np.array([4, 4, 7, 7, 2, 2, 3, 3, 3, 5, 5, 5])  # objects 4 and 7 are both category 0
    arrays = {"action": np.zeros(n, np.int8), "pose": np.zeros((n, 4)), "visible": np.zeros((n, 2), bool),
              "target": target}
    spans = ([0, 6], [6, 12])
    assert np.flatnonzero(WindowDataset(np.zeros((n, 4)), arrays, *spans, window=3).leg_start).tolist() == [4]
    ds = WindowDataset(np.zeros((n, 4)), arrays | {"target_instance": instance}, *spans, window=3)
    assert np.flatnonzero(ds.leg_start).tolist() == [2, 4, 9]
    # a second dataset that did not record instances keeps its category boundaries only
    instance[6:] = UNKNOWN_INSTANCE
    ds = WindowDataset(np.zeros((n, 4)), arrays | {"target_instance": instance}, *spans, window=3)
    assert np.flatnonzero(ds.leg_start).tolist() == [2, 4]


def test_objectnav_with_targets_keeps_the_legs_goal_past_other_objects():
    # leg 1 heads for category 2 (reached at t=3), leg 2 for category 0 (reached at t=7);
    # category 1 is in view at t=1 and t=5, on the way
    T = 8
    target = np.array([2, 2, 2, 2, 0, 0, 0, 0])
    vis = np.zeros((T, 3), bool)
    vis[3, 2] = vis[7, 0] = True
    vis[1, 1] = vis[5, 1] = True
    act = np.array([F, L, F, R, F, F, L, F])
    seen = set()
    for seed in range(40):
        goal, label = hindsight_relabel(vis, poses(T), act, np.random.default_rng(seed), task=OBJ,
                                        target=target, incidental=0.5)
        assert (goal[:, 0] == OBJ).all()
        for t in (0, 2, 4, 6):  # nothing in view: the leg's goal, the expert's action
            assert goal[t, 1] == target[t] and label[t] == act[t]
        for t in (3, 7):  # the target in view: stop
            assert goal[t, 1] == target[t] and label[t] == STOP
        for t in (1, 5):  # another category in view: stop for it, or go on to the leg's target
            assert (goal[t, 1], label[t]) in {(1, STOP), (target[t], act[t])}
            seen.add(int(label[t] == STOP))
    assert seen == {0, 1}  # both happen
    never = hindsight_relabel(vis, poses(T), act, np.random.default_rng(0), task=OBJ, target=target, incidental=0.0)
    assert never[1].tolist() == [F, L, F, STOP, F, F, L, STOP]
