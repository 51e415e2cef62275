"""Which object categories the agent sees: in the camera's view, unoccluded by walls, near.

Computed geometrically rather than with GL occlusion queries (one extra render per step):
an instance counts as visible when its centre is within the horizontal field of view, part of
its height is within the vertical field of view at the current camera pitch, no wall segment
crosses the line from the camera to it, and it is within ``GOAL_RADIUS`` (1.5 m).
"""

from __future__ import annotations

import numpy as np

from entl.envs.occupancy import segments_cross

GOAL_RADIUS = 1.5


def visible_instances(cam_xz: np.ndarray, heading_rad: float, pitch_deg: float, cam_height: float,
                      fov_deg: float, obj_xz: np.ndarray, obj_height: np.ndarray, walls: np.ndarray,
                      radius: float = GOAL_RADIUS) -> np.ndarray:
    """Bool (n,) over object instances. ``heading_rad`` is MiniWorld's ``dir``."""
    n = len(obj_xz)
    if n == 0:
        return np.zeros(0, bool)
    d = obj_xz - cam_xz[None]                              # (n, 2) in (x, z)
    dist = np.hypot(d[:, 0], d[:, 1])
    near = dist <= radius
    # MiniWorld forward is (cos dir, -sin dir) in (x, z): bearing of an object = atan2(-dz, dx)
    bearing = np.arctan2(-d[:, 1], d[:, 0]) - heading_rad
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    half = np.radians(fov_deg / 2)
    in_h = np.abs(bearing) <= half
    horiz = np.maximum(dist * np.cos(bearing), 1e-3)      # depth along the view axis
    low = np.degrees(np.arctan2(-cam_height, horiz))
    high = np.degrees(np.arctan2(obj_height - cam_height, horiz))
    in_v = (high >= pitch_deg - fov_deg / 2) & (low <= pitch_deg + fov_deg / 2)
    cand = near & in_h & in_v
    out = np.zeros(n, bool)
    if cand.any():
        idx = np.flatnonzero(cand)
        blocked = segments_cross(np.repeat(cam_xz[None], len(idx), 0), obj_xz[idx], walls)
        out[idx] = ~blocked
    return out


def visible_categories(instances: np.ndarray, categories: np.ndarray, num_categories: int) -> np.ndarray:
    """Per-category mask from a per-instance mask."""
    out = np.zeros(num_categories, bool)
    out[categories[instances]] = True
    return out
