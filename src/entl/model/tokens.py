"""Pose, action and goal tokens (DESIGN §4): pure numpy functions shared by training and the agent.

Pose tokens are relative to an origin frame (in training one at or before the window's first,
``entl.train.data``; the agent's episode start): position is rotated into that frame's heading, heading is the
difference. Bins are centred on multiples of the bin width so that the first frame is always
exactly ``(ORIGIN_BIN, ORIGIN_BIN, 0)``:

* x, y: bin ``b`` holds ``(b - 1000) * 0.1`` m ± 0.05 m; 2000 bins cover [-100.05, 99.95) m
  (values outside are clipped to the edge bins).
* θ: bin ``b`` holds ``b * 3.6``° ± 1.8°, 100 bins, wrapping around the circle.

Conventions for world poses: ``x, y`` in metres, θ in degrees counter-clockwise from +x, so a
heading θ points along ``(cos θ, sin θ)``. In the first frame's coordinates, +x is straight
ahead and +y is to the left.

Goal tokens are a fixed-length triple ``(task, a, b)`` so PointNav and ObjectNav fit one tensor
of shape ``(..., GOAL_LEN)``:

* ``(TASK_NONE, 0, 0)``          no goal (states after the last stop state of a window)
* ``(TASK_POINTNAV, xb, yb)``    PointNav: the goal offset in the first frame, pose x/y binning
* ``(TASK_OBJECTNAV, c, 0)``     ObjectNav: category index ``c``

Actions are the paper's 7, in this order (DESIGN §1).
"""

from __future__ import annotations

import numpy as np

ACTIONS = ("MoveAhead", "MoveBack", "RotateLeft", "RotateRight", "LookUp", "LookDown", "Stop")
NUM_ACTIONS = len(ACTIONS)
STOP = ACTIONS.index("Stop")

POS_BIN_M = 0.1
POS_BINS = 2000
ORIGIN_BIN = POS_BINS // 2  # bin of 0 m
HEADING_BIN_DEG = 3.6
HEADING_BINS = 100

GOAL_LEN = 3
TASK_NONE, TASK_POINTNAV, TASK_OBJECTNAV = 0, 1, 2
NUM_TASKS = 3


def relative_pose(pose: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
    """World poses ``(..., T, ≥3)`` (x, y, θ°) in the frame of ``origin`` (default: pose[..., 0, :]).

    Returns float64 ``(..., T, 3)``: forward, left (m) and heading change in [0, 360) degrees.
    """
    pose = np.asarray(pose, dtype=np.float64)[..., :3]
    origin = pose[..., :1, :] if origin is None else np.asarray(origin, np.float64)[..., None, :3]
    d = pose[..., :2] - origin[..., :2]
    th = np.deg2rad(origin[..., 2])
    c, s = np.cos(th), np.sin(th)
    fwd = c * d[..., 0] + s * d[..., 1]  # rotate by -θ0 so the origin heading becomes +x
    left = -s * d[..., 0] + c * d[..., 1]
    dth = np.mod(pose[..., 2] - origin[..., 2], 360.0)
    return np.stack([fwd, left, dth], axis=-1)


def position_bins(xy: np.ndarray) -> np.ndarray:
    """Metres → position bins (int64), clipped to [0, POS_BINS)."""
    b = np.floor(np.asarray(xy, np.float64) / POS_BIN_M + 0.5).astype(np.int64) + ORIGIN_BIN
    return np.clip(b, 0, POS_BINS - 1)


def heading_bins(theta_deg: np.ndarray) -> np.ndarray:
    """Degrees → heading bins (int64), wrapping around the circle."""
    b = np.floor(np.asarray(theta_deg, np.float64) / HEADING_BIN_DEG + 0.5).astype(np.int64)
    return np.mod(b, HEADING_BINS)


def pose_tokens(pose: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
    """World poses ``(..., T, ≥3)`` → tokens ``(..., T, 3)`` int64 relative to ``origin``.

    :param origin: reference pose (x, y, θ); default the first pose of the sequence.
    """
    rel = relative_pose(pose, origin)
    return np.concatenate([position_bins(rel[..., :2]), heading_bins(rel[..., 2:])], axis=-1)


def tokens_to_pose(tokens: np.ndarray) -> np.ndarray:
    """Pose tokens ``(..., 3)`` → bin centres (forward m, left m, θ°) in the first frame."""
    t = np.asarray(tokens, np.int64)
    xy = (t[..., :2] - ORIGIN_BIN) * POS_BIN_M
    th = t[..., 2:] * HEADING_BIN_DEG
    return np.concatenate([xy, th], axis=-1).astype(np.float64)


def to_world(rel: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`relative_pose`: first-frame poses ``(..., 3)`` → world (x, y, θ°)."""
    rel = np.asarray(rel, np.float64)
    origin = np.asarray(origin, np.float64)
    th = np.deg2rad(origin[..., 2])
    c, s = np.cos(th), np.sin(th)
    x = origin[..., 0] + c * rel[..., 0] - s * rel[..., 1]
    y = origin[..., 1] + s * rel[..., 0] + c * rel[..., 1]
    return np.stack([x, y, np.mod(origin[..., 2] + rel[..., 2], 360.0)], axis=-1)


def check_actions(action: np.ndarray) -> np.ndarray:
    """Validate action ids (0..6) and return them as int64."""
    a = np.asarray(action)
    if a.size and (a.min() < 0 or a.max() >= NUM_ACTIONS):
        raise ValueError(f"action ids must be in 0..{NUM_ACTIONS - 1} ({', '.join(ACTIONS)}); "
                         f"got range {a.min()}..{a.max()}")
    return a.astype(np.int64)


def no_goal() -> np.ndarray:
    return np.array([TASK_NONE, 0, 0], np.int64)


def objectnav_goal(category: int) -> np.ndarray:
    """ObjectNav goal tokens for a category index."""
    return np.array([TASK_OBJECTNAV, int(category), 0], np.int64)


def pointnav_goal(offset_xy: np.ndarray) -> np.ndarray:
    """PointNav goal tokens for an offset (forward, left) in metres in the sequence's first frame."""
    xb, yb = position_bins(np.asarray(offset_xy, np.float64)[:2])
    return np.array([TASK_POINTNAV, xb, yb], np.int64)


def pointnav_goal_world(goal_xy: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """PointNav goal tokens for a world position, relative to the ``origin`` pose (x, y, θ°)."""
    rel = relative_pose(np.array([[goal_xy[0], goal_xy[1], 0.0]]), np.asarray(origin)[:3])[0]
    return pointnav_goal(rel[:2])


def goal_offset(goal: np.ndarray) -> np.ndarray:
    """PointNav goal tokens ``(..., 3)`` → offset (forward, left) in metres."""
    g = np.asarray(goal, np.int64)
    if np.any(g[..., 0] != TASK_POINTNAV):
        raise ValueError("goal_offset needs PointNav goal tokens (task token 1)")
    return (g[..., 1:3] - ORIGIN_BIN) * POS_BIN_M
