"""HST relabelling on hand-built sequences."""

import numpy as np

from entl.model import tokens as tk
from entl.train.hst import hindsight_relabel

F, L, R, STOP = 0, 2, 3, tk.STOP
NONE = [tk.TASK_NONE, 0, 0]


def poses(T):
    return np.stack([1000 + np.arange(T), 1000 - np.arange(T), np.zeros(T, int)], 1)


def test_objectnav_states_and_next_stop_goals():
    T = 6
    vis = np.zeros((T, 3), bool)
    vis[2, 1] = True  # category 1 visible at t=2
    act = np.array([F, F, L, F, R, F])
    goal, label = hindsight_relabel(vis, poses(T), act, np.random.default_rng(0), pointnav_ratio=0, min_pointnav=0)
    assert label.tolist() == [F, F, STOP, F, R, F]
    assert goal[:3].tolist() == [[tk.TASK_OBJECTNAV, 1, 0]] * 3  # t=0,1 take the goal of the next stop
    assert goal[3:].tolist() == [NONE] * 3  # nothing stops after t=2


def test_pointnav_states_get_own_position_and_count():
    T = 10
    vis = np.zeros((T, 2), bool)
    vis[[3, 7], 0] = True
    act = np.full(T, F)
    goal, label = hindsight_relabel(vis, poses(T), act, np.random.default_rng(1))
    stops = np.flatnonzero(label == STOP)
    point = [t for t in stops if goal[t, 0] == tk.TASK_POINTNAV]
    assert len(stops) == 4 and len(point) == 2  # as many PointNav as ObjectNav states
    for t in point:
        assert goal[t].tolist() == [tk.TASK_POINTNAV, 1000 + t, 1000 - t]
    for t in range(T):  # every non-stop state carries the next stop state's goal
        later = [s for s in stops if s > t]
        if label[t] != STOP:
            assert goal[t].tolist() == (goal[later[0]].tolist() if later else NONE)
    # only goals and labels changed: non-stop labels are the original actions
    assert (label[label != STOP] == F).all()


def test_recorded_stop_becomes_pointnav_and_min_one_stop():
    T = 5
    vis = np.zeros((T, 2), bool)
    act = np.array([F, F, R, F, STOP])
    goal, label = hindsight_relabel(vis, poses(T), act, np.random.default_rng(0))
    assert label.tolist() == [F, F, R, F, STOP]
    assert goal.tolist() == [[tk.TASK_POINTNAV, 1004, 996]] * T
    # no stop at all → still one PointNav stop state
    goal, label = hindsight_relabel(vis, poses(T), np.full(T, F), np.random.default_rng(0))
    assert (label == STOP).sum() == 1 and (goal[:, 0] != tk.TASK_NONE).sum() >= 1


def test_several_visible_categories_deterministic_per_seed():
    T = 40
    vis = np.ones((T, 4), bool)
    act = np.full(T, F)
    a = hindsight_relabel(vis, poses(T), act, np.random.default_rng(5))
    b = hindsight_relabel(vis, poses(T), act, np.random.default_rng(5))
    c = hindsight_relabel(vis, poses(T), act, np.random.default_rng(6))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    assert set(a[0][:, 1]) == {0, 1, 2, 3} and (a[0][:, 0] == tk.TASK_OBJECTNAV).all()
    assert (a[1] == STOP).all()
