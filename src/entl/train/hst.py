"""Hindsight trajectory superposition (HST, DESIGN §6): relabel goals and Stop labels of a sequence.

The expert stops once per episode, so Stop is rare and goals are fixed. HST superimposes many
tasks on one trajectory, changing only goal tokens and action labels (never the encoder's
inputs I, p, a):

1. every state that is a valid ObjectNav goal (``visible[t, c]`` for some category c) becomes
   a stop state with goal ``(OBJECTNAV, c)``; with several categories visible, one is drawn
   from ``rng`` (so a seed fixes it);
2. about as many other states (``pointnav_ratio`` × that number, at least ``min_pointnav``)
   become PointNav stop states whose goal is their own position; a recorded ``Stop`` that is
   not an ObjectNav state is always one of them;
3. every other state gets the goal of the next stop state after it, and keeps its action
   label; states after the last stop state get no goal ``(TASK_NONE, 0, 0)``.

Stop states get the action label ``Stop``.
"""

from __future__ import annotations

import numpy as np

from entl.model import tokens as tk


def hindsight_relabel(visible: np.ndarray, pose_tokens: np.ndarray, action: np.ndarray,
                      rng: np.random.Generator, *, pointnav_ratio: float = 1.0,
                      min_pointnav: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Relabel one sequence.

    :param visible: (T, C) bool, valid ObjectNav goal state per category.
    :param pose_tokens: (T, 3) pose tokens relative to the sequence's first frame.
    :param action: (T,) the actions taken (labels before relabelling).
    :param rng: numpy Generator; the same state gives the same relabelling.
    :return: ``goal`` (T, GOAL_LEN) int64 and ``action_label`` (T,) int64.
    """
    visible = np.asarray(visible, bool)
    pose_tokens = np.asarray(pose_tokens, np.int64)
    action = np.asarray(action, np.int64)
    T = len(action)
    goal = np.zeros((T, tk.GOAL_LEN), np.int64)  # TASK_NONE
    label = action.copy()

    obj = visible.any(axis=1)
    # uniform choice among the visible categories: argmax of random scores over them
    scores = np.where(visible, rng.random(visible.shape), -1.0)
    category = scores.argmax(axis=1)

    forced = (action == tk.STOP) & ~obj
    candidates = np.flatnonzero(~obj & ~forced)
    n_point = max(int(round(pointnav_ratio * obj.sum())), min_pointnav) - int(forced.sum())
    n_point = min(max(n_point, 0), len(candidates))
    point = forced.copy()
    point[rng.choice(candidates, size=n_point, replace=False)] = True

    stop = obj | point
    goal[obj, 0] = tk.TASK_OBJECTNAV
    goal[obj, 1] = category[obj]
    goal[point, 0] = tk.TASK_POINTNAV
    goal[point, 1:3] = pose_tokens[point, :2]
    label[stop] = tk.STOP

    # next stop state at or after t (for a non-stop t: strictly after); T = none
    idx = np.where(stop, np.arange(T), T)
    nxt = np.minimum.accumulate(idx[::-1])[::-1]
    has_next = ~stop & (nxt < T)
    goal[has_next] = goal[nxt[has_next]]
    return goal, label
