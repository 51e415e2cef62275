"""Closed-loop shortest-path planner over (position, heading) with the paper's actions.

Every step it replans from the agent's true pose: of the twelve headings reachable by
rotations (current heading + k·30°), it takes the one whose next 0.25 m step lands where the
geodesic distance field is lowest, counting a tiny cost per rotation so it never dithers. It
moves when that heading is the current one and rotates towards it otherwise. Because the
distance field comes from the true map and the pose is re-read each step, motion noise only
changes which action comes next, never derails the plan. Where the map keeps clear of walls
(``Occupancy.keep_clear``), it plans on the keep-clear costs (``plan_field``) and stays off
door frames and walls; the goal's ``field`` stays the plain geodesic distance.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from entl.envs.world import MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, STEP, STOP, TURN

TURN_COST = 0.005            # metres-equivalent per rotation: breaks ties towards fewer turns
POINT_STOP_RADIUS = 0.19     # the task's success radius is 0.2 m; stop with a hair to spare
_K = np.arange(-5, 7)        # rotations: negative = right, positive = left, 6 = about turn
_TURNS = np.abs(_K)


class PointGoal:
    """Reach a point (x, z in MiniWorld coordinates) and stop within ``POINT_STOP_RADIUS``."""

    def __init__(self, world, xz, occupancy=None):
        """:param occupancy: the map to plan on (default: the house's true map)."""
        self.xz = np.asarray(xz, float)
        self.occupancy = world.occupancy if occupancy is None else occupancy
        self.field = self.occupancy.distance_field(self.xz[None])

    @cached_property
    def plan_field(self) -> np.ndarray:
        """The planner's cost to the goal (the plain field where the map does not keep clear)."""
        if self.occupancy.keep_clear <= 0:
            return self.field
        return self.occupancy.distance_field(self.xz[None], plan=True)

    def reached(self, world) -> bool:
        return float(np.linalg.norm(world.agent_xz() - self.xz)) < POINT_STOP_RADIUS

    def in_region(self, world) -> bool:
        return False


class ViewGoal:
    """See one of the object instances ``instances`` (in view, unoccluded, within 1.5 m)."""

    def __init__(self, world, instances, max_dist: float = 1.45, occupancy=None):
        """:param max_dist: the view region's radius, tested at cell centres.
        :param occupancy: the map to plan on (default: the house's true map)."""
        self.instances = np.atleast_1d(np.asarray(instances, int))
        self.max_dist = max_dist
        self.region = world.view_region(self.instances, max_dist)
        self.occupancy = world.occupancy if occupancy is None else occupancy
        self.field = self.occupancy.region_field(self.region)

    @cached_property
    def plan_field(self) -> np.ndarray:
        """The planner's cost to the view region (the plain field where the map does not keep clear)."""
        if self.occupancy.keep_clear <= 0:
            return self.field
        return self.occupancy.region_field(self.region, plan=True)

    def reached(self, world) -> bool:
        return bool(world.visible_instances()[self.instances].any())

    def in_region(self, world) -> bool:
        """Whether the agent would see an instance from where it stands once it faced it.

        Tested at the agent's own point, not its cell's centre: up to half a cell diagonal
        (0.07 m) away, the centre could see what the agent cannot (an object 1.501 m away, a
        wall's corner in the line of sight), and the agent, facing it and never seeing it,
        turned back and forth for the rest of the episode."""
        return bool(world.viewable(world.agent_xz(), self.instances, self.max_dist).any())

    def bearing(self, world) -> float:
        """Signed angle (rad, left positive) from the heading to the nearest instance it would see."""
        xz = world.agent_xz()
        seen = self.instances[world.viewable(xz, self.instances, self.max_dist)[0]]
        d = world.object_xz[seen if len(seen) else self.instances] - xz[None]
        i = int(np.argmin(np.hypot(d[:, 0], d[:, 1])))
        b = np.arctan2(-d[i, 1], d[i, 0]) - world.agent.dir
        return float((b + np.pi) % (2 * np.pi) - np.pi)


def reachable(world, goal) -> bool:
    return bool(np.isfinite(world.occupancy.lookup(goal.field, world.agent_xz())))


def expert_action(world, goal, reached: bool | None = None, occupancy=None) -> int:
    """The next action towards ``goal`` from the agent's current true pose (Stop when reached).

    :param reached: whether the goal is already reached, when the caller knows (saves a test).
    :param occupancy: the map ``goal.field`` was planned on (default: the house's true map).
    """
    if goal.reached(world) if reached is None else reached:
        return STOP
    if goal.in_region(world):
        b = goal.bearing(world)
        if abs(b) > np.radians(TURN / 2):
            return ROTATE_LEFT if b > 0 else ROTATE_RIGHT
    xz = world.agent_xz()
    dirs = world.agent.dir + np.radians(TURN) * _K
    nxt = xz[None] + STEP * np.stack([np.cos(dirs), -np.sin(dirs)], -1)   # (12, 2) in (x, z)
    occ = world.occupancy if occupancy is None else occupancy
    reach = occ.lookup(goal.plan_field, nxt) + TURN_COST * _TURNS
    cost = np.where(occ.is_free(nxt), reach, np.inf)
    here = occ.lookup(goal.plan_field, xz[None])[0]
    if here > 0 and not cost.min() < here:
        # No step the grid calls free gets closer. In a passage one cell wide, a heading a few
        # degrees off its axis steps out of the cell row, into cells that the grid's margin (for
        # its rounding) marks blocked but the agent fits: without this, the planner turned about
        # and stepped back and forth between two cells until the episode ran out.
        fits = np.array([np.isfinite(r) and world.fits(p) for r, p in zip(reach, nxt)])
        cost = np.where(fits, reach, cost)
    if not np.isfinite(cost).any():
        return ROTATE_LEFT  # boxed in: turning opens new headings
    k = int(_K[int(np.argmin(cost))])
    if k == 0:
        return MOVE_AHEAD
    return ROTATE_LEFT if k > 0 else ROTATE_RIGHT
