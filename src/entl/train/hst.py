"""Hindsight trajectory superposition (HST, DESIGN §6): relabel goals and Stop labels of a sequence.

The expert stops once per episode, so Stop is rare and goals are fixed. HST superimposes many
tasks on one trajectory, changing only goal tokens and action labels (never the encoder's
inputs I, p, a). Each sequence is relabelled for one task, as an evaluation episode has one.

Where this departs from DESIGN §6's wording, each argued below: PointNav stop states are sparse
(not "about as many" as ObjectNav's); in tours with recorded targets, a state that sees only
another category than the leg's target stops with probability ``incidental`` (not always), and
the states of a leg take its target as goal (the goal of the leg's own stop state, which is the
next stop state but for those incidental ones):

* ObjectNav: every state that is a valid ObjectNav goal (``visible[t, c]`` for some category
  c) becomes a stop state with goal ``(OBJECTNAV, c)``; with several categories visible, one is
  drawn from ``rng``;
* PointNav: stop states are a sparse renewal process along the sequence, gaps drawn uniformly
  from ``1..max_gap`` frames, plus any recorded ``Stop``; their goal is their own position.
  Sparse on purpose: a goal a state must reach is then anywhere from one step to ``max_gap``
  steps of expert path away, the range of distances evaluation asks for (1.5–12 m), where
  dense stop states would teach only goals a step or two ahead. With ``leg_start`` (the
  frames where a tour's expert has just reached a target and turns to the next), those
  frames are stop states too: a tour is a chain of shortest paths, one per target, and only
  inside one leg is the expert's action a step along a shortest path to a later state. Goals
  that reach across a leg's end would label "head for the next object" where the goal lies
  elsewhere, and teach the policy to ignore the goal.

* ObjectNav with ``target`` (the category the tour's expert heads for, per frame): a leg's
  states get its target as goal, and the states where the target category is visible are its
  stop states (the leg's end is one). A state where only *other* categories are visible is,
  with probability ``incidental``, a stop state for one of them (superposition); otherwise it
  keeps the leg's goal and the expert's action. Without ``target``, every visible state stops
  and the states before it take its category: the data then never shows an object in view
  that is not the goal, and the policy learns to stop at the first object it sees, whatever
  the goal. The leg's goal is also the one the expert's actions head for.

  An incidental stop's goal lasts one frame, so the goal changes there and back, which the
  action head could read a Stop from without looking at the frame. Giving the states since
  the previous stop the incidental category instead (the literal rule below) removed the
  Stop's dependence on the goal (docs/experiments.md, "Can the agent see which object is in view?"): a
  state whose goal is in view must then stop, and 72% of the states seeing only other
  categories became Stops, against 50%, so few states showed an object passed by.

Every other state gets the goal of the next stop state after it and keeps its action label;
states after the last stop state get no goal ``(TASK_NONE, 0, 0)``. A PointNav state already
within ``stop_radius`` bins of its goal is a valid goal state too and is labelled ``Stop``
(otherwise the expert's turns on the goal's spot would teach "turn" where the task says stop).
Both tasks together give Stop labels for every goal the data holds: "superposition".
"""

from __future__ import annotations

import numpy as np

from entl.model import tokens as tk

TASKS = (tk.TASK_POINTNAV, tk.TASK_OBJECTNAV)


def hindsight_relabel(visible: np.ndarray, pose_tokens: np.ndarray, action: np.ndarray,
                      rng: np.random.Generator, *, task: int | None = None, max_gap: int = 100,
                      stop_radius: float = 1.5, leg_start: np.ndarray | None = None,
                      target: np.ndarray | None = None, incidental: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Relabel one sequence for one task.

    :param visible: (T, C) bool, valid ObjectNav goal state per category.
    :param pose_tokens: (T, 3) pose tokens relative to the sequence's origin frame.
    :param action: (T,) the expert's actions (the labels before relabelling).
    :param rng: numpy Generator; the same state gives the same relabelling.
    :param task: ``tk.TASK_POINTNAV`` or ``tk.TASK_OBJECTNAV``; ``None`` draws one (50/50).
    :param max_gap: PointNav: largest gap between consecutive stop states (frames).
    :param stop_radius: PointNav: a state this close to its goal (in 0.1 m bins) is a stop state.
    :param leg_start: PointNav: (T,) bool, the states where the expert reached a target (the
        first state of its next leg); they become stop states.
    :param target: ObjectNav: (T,) category index the expert heads for at each state.
    :param incidental: ObjectNav with ``target``: probability that a state seeing only other
        categories is relabelled as a stop state for one of them.
    :return: ``goal`` (T, GOAL_LEN) int64 and ``action_label`` (T,) int64.
    """
    visible = np.asarray(visible, bool)
    pose_tokens = np.asarray(pose_tokens, np.int64)
    action = np.asarray(action, np.int64)
    T = len(action)
    if task is None:
        task = TASKS[int(rng.integers(2))]
    if task not in TASKS:
        raise ValueError(f"task must be TASK_POINTNAV or TASK_OBJECTNAV, got {task}")
    goal = np.zeros((T, tk.GOAL_LEN), np.int64)  # TASK_NONE
    label = action.copy()

    if task == tk.TASK_OBJECTNAV:
        # uniform choice among the visible categories: argmax of random scores over them
        scores = np.where(visible, rng.random(visible.shape), -1.0)
        if target is not None:
            target = np.asarray(target, np.int64)
            goal[:, 0], goal[:, 1] = tk.TASK_OBJECTNAV, target
            stop = visible[np.arange(T), target]
            other = ~stop & visible.any(axis=1) & (rng.random(T) < incidental)
            goal[other, 1] = scores.argmax(axis=1)[other]
            label[stop | other] = tk.STOP
            return goal, label
        stop = visible.any(axis=1)
        goal[stop, 0] = tk.TASK_OBJECTNAV
        goal[stop, 1] = scores.argmax(axis=1)[stop]
    else:
        stop = action == tk.STOP
        if leg_start is not None:
            stop |= np.asarray(leg_start, bool)
        t = int(rng.integers(max_gap))  # the renewal process started in the past
        while t < T:
            stop[t] = True
            t += int(rng.integers(1, max_gap + 1))
        goal[stop, 0] = tk.TASK_POINTNAV
        goal[stop, 1:3] = pose_tokens[stop, :2]

    # next stop state at or after t (for a non-stop t: strictly after); T = none
    idx = np.where(stop, np.arange(T), T)
    nxt = np.minimum.accumulate(idx[::-1])[::-1]
    has_next = ~stop & (nxt < T)
    goal[has_next] = goal[nxt[has_next]]
    if task == tk.TASK_POINTNAV:
        near = np.hypot(*(pose_tokens[:, :2] - goal[:, 1:3]).T) <= stop_radius
        stop |= (goal[:, 0] == tk.TASK_POINTNAV) & near
    label[stop] = tk.STOP
    return goal, label
