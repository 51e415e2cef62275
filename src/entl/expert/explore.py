"""The exploring expert: it plans over what it has seen, nothing more (PointNav and ObjectNav).

The planner of :mod:`entl.expert.planner` reads the whole map, so it goes the right way round
a wall before it has ever seen the wall. A map-less policy cannot copy that: trained on such
paths it heads for the goal, meets a wall it cannot see past, and times out. This expert keeps
a map of what it has seen and plans under the free-space assumption (a cell never seen counts
as free; Koenig & Likhachev's D* Lite setting): it heads straight for the goal, and when a
wall comes into view it plans round the part it has seen, through a doorway in view or past
the wall's unseen end. That is a search a policy can learn from its own frames (DESIGN §2,
the exploring expert).

For ObjectNav it explores the nearest frontier (a seen free cell next to an unseen one, more
than ``FRONTIER_MIN`` away) until an instance of the goal category comes into view within
``SEE_RANGE``, then takes the shortest path over the seen map to where that instance counts as
found, and stops. The omniscient tours walk straight to objects they could not have seen.

A cell is seen when its centre lies within ``SEE_RANGE`` in the horizontal field of view with
no wall between camera and centre, or within ``NEAR`` of the agent, walls or not, where it is
blocked (the agent would bump into it: a wall's inflation) or no wall stands in between (a free
cell just beyond a wall stays unseen). Seen cells take their true occupancy; the belief only ever loses
free cells, so a PointNav plan is recomputed only when a step reveals a blocked cell.
"""

from __future__ import annotations

import math

import numpy as np

from entl.envs.occupancy import Occupancy, segments_cross
from entl.envs.tasks import sample_point_goal
from entl.envs.visibility import GOAL_RADIUS, visible_instances
from entl.envs.world import CAM_HEIGHT, FOV, STOP
from entl.expert.planner import PointGoal, ViewGoal, expert_action
from entl.expert.tour import Perturbation, episode_arrays

NO_TARGET = -1   # ``target`` of frames that head for a point, not an object

SEE_RANGE = 4.0  # metres: walls farther off are too few pixels at 64×64 to plan round
NEAR = 0.5       # metres: the agent knows its immediate surroundings in every direction
FRONTIER_MIN = 1.0  # metres: nearer frontiers are left to the view as the agent turns and moves


class SeenMap:
    """What the agent has seen of ``occupancy``, and the optimistic map it plans on."""

    def __init__(self, occupancy: Occupancy, fov_deg: float = FOV):
        self.truth = occupancy
        self.half_fov = np.radians(fov_deg / 2)
        self.seen = np.zeros(occupancy.shape, bool)
        self.centres = occupancy.cell_center(np.argwhere(np.ones(occupancy.shape, bool))).reshape(*occupancy.shape, 2)
        self.belief = Occupancy(np.ones(occupancy.shape, bool), occupancy.origin, occupancy.walls,
                                occupancy.keep_clear)

    def observe(self, xz: np.ndarray, heading_rad: float) -> bool:
        """Mark the cells in view from ``xz`` (MiniWorld ``dir`` heading) as seen.

        :returns: whether a blocked cell was revealed (the belief changed).
        """
        d = self.centres - np.asarray(xz, float)
        dist = np.hypot(d[..., 0], d[..., 1])
        bearing = (np.arctan2(-d[..., 1], d[..., 0]) - heading_rad + np.pi) % (2 * np.pi) - np.pi
        near = np.flatnonzero(~self.seen & (dist <= NEAR))
        idx = np.flatnonzero(~self.seen & (dist > NEAR) & (dist <= SEE_RANGE) & (np.abs(bearing) <= self.half_fov))
        centres = self.centres.reshape(-1, 2)

        def in_sight(cells):
            return ~segments_cross(np.repeat(np.asarray(xz, float)[None], len(cells), 0), centres[cells],
                                   self.truth.walls)

        near = near[~self.truth.free.flat[near] | in_sight(near)]
        idx = np.concatenate([near, idx[in_sight(idx)]])
        self.seen.flat[idx] = True
        blocked = idx[~self.truth.free.flat[idx]]
        if len(blocked) == 0:
            return False
        free = self.belief.free.copy()
        free.flat[blocked] = False
        self.belief = Occupancy(free, self.truth.origin, self.truth.walls, self.truth.keep_clear)
        return True

    def frontier(self, xz: np.ndarray | None = None) -> np.ndarray:
        """Seen free cells with an unseen 4-neighbour: bool (nz, nx). With ``xz``, those more than
        ``FRONTIER_MIN`` from it (all of them when none is that far): where to head next."""
        unseen = np.pad(~self.seen, 1, constant_values=False)
        beside = unseen[:-2, 1:-1] | unseen[2:, 1:-1] | unseen[1:-1, :-2] | unseen[1:-1, 2:]
        out = self.seen & self.truth.free & beside
        if xz is None:
            return out
        far = out & (np.hypot(*(self.centres - np.asarray(xz, float)).transpose(2, 0, 1)) > FRONTIER_MIN)
        return far if far.any() else out


class ExploringPointExpert:
    """Labels a PointNav episode: each call observes, replans if needed, and returns the action."""

    def __init__(self, world, goal_xz: np.ndarray):
        self.seen = SeenMap(world.occupancy)
        self.goal_xz = np.asarray(goal_xz, float)
        self.goal: PointGoal | None = None

    def __call__(self, world) -> int:
        if self.seen.observe(world.agent_xz(), world.agent.dir) or self.goal is None:
            self.goal = PointGoal(world, self.goal_xz, occupancy=self.seen.belief)
        return expert_action(world, self.goal, occupancy=self.seen.belief)


class ExploringObjectExpert:
    """Labels an ObjectNav episode: frontier exploration until an instance of ``category`` is in
    view, then the shortest path over the seen map to where it counts as found (Stop there).

    ``None`` is returned when the whole reachable house is seen and no instance was found."""

    def __init__(self, world, category: int):
        self.seen = SeenMap(world.occupancy)
        self.wanted = world.object_category == category
        self.spotted = np.zeros(len(self.wanted), bool)
        self.goal: ViewGoal | None = None
        # the frontier cell being explored: kept until it is no frontier any more, so the
        # expert does not swing between frontiers that each step's view re-ranks
        self.target: tuple | None = None
        self.target_goal: PointGoal | None = None

    def __call__(self, world) -> int | None:
        changed = self.seen.observe(world.agent_xz(), world.agent.dir)
        in_view = visible_instances(world.agent_xz(), world.agent.dir, world.agent.cam_pitch, CAM_HEIGHT, FOV,
                                    world.object_xz, world.object_height, world.occupancy.walls, radius=SEE_RANGE)
        new = in_view & self.wanted & ~self.spotted
        if new.any() or (changed and self.goal is not None):
            self.spotted |= new
            self.goal = ViewGoal(world, np.flatnonzero(self.spotted), occupancy=self.seen.belief)
        if self.goal is not None:
            return expert_action(world, self.goal, occupancy=self.seen.belief)
        if self.target is None or not self.seen.frontier()[self.target]:  # a near target is still kept
            here = self.seen.belief.distance_field(world.agent_xz()[None])
            d = np.where(self.seen.frontier(world.agent_xz()), here, np.inf)
            if not np.isfinite(d).any():
                return None
            self.target = np.unravel_index(int(np.argmin(d)), d.shape)
            changed = True
        if changed or self.target_goal is None:
            xz = self.seen.centres[self.target]
            self.target_goal = PointGoal(world, xz, occupancy=self.seen.belief)
        return expert_action(world, self.target_goal, occupancy=self.seen.belief)


class PlannerPointExpert:
    """The omniscient planner's PointNav labels, behind the same interface."""

    def __init__(self, world, goal_xz: np.ndarray):
        self.goal = PointGoal(world, goal_xz)

    def __call__(self, world) -> int:
        return expert_action(world, self.goal)


POINT_EXPERTS = {"planner": PlannerPointExpert, "explore": ExploringPointExpert}


# -- PointNav episodes --------------------------------------------------------------------------
def start_point_episode(world, rng: np.random.Generator) -> np.ndarray | None:
    """Put the agent at a random free start, heading anywhere; its PointNav goal (x, z), or None
    when the house has no goal in PointNav's distance range from there."""
    random_start(world, rng)
    return sample_point_goal(world, rng)


def random_start(world, rng: np.random.Generator) -> None:
    """Put the agent at a random free cell of the loaded house, heading anywhere."""
    free = world.occupancy.free_points()
    start = free[int(rng.integers(len(free)))]
    world.set_agent(start[0], start[1], float(rng.uniform(-math.pi, math.pi)))


def point_episode_arrays(frames: dict, goal_xz: np.ndarray) -> dict:
    """Per-frame lists ``rgb, action, expert_action, pose, visible`` → the store's arrays, with
    ``point_goal`` in the poses' world (x, y) frame."""
    n = len(frames["action"])
    goal_xy = np.array([goal_xz[0], -goal_xz[1]], np.float32)
    return episode_arrays(frames | {"target": [NO_TARGET] * n}) | {"point_goal": np.tile(goal_xy, (n, 1)),
                                                                   "target_order": []}


def run_explore_episode(world, rng: np.random.Generator, noise: str = "none", max_steps: int = 300,
                        perturb: float = 0.0) -> dict | None:
    """One PointNav episode in the loaded house, driven by the exploring expert.

    With ``perturb`` > 0 its actions are perturbed as tours are (DART); the expert's action
    stays the label. Returns per-frame ``rgb, action, expert_action, pose, visible, target,
    point_goal``, or None when the house has no goal in range of the drawn start.
    """
    goal_xz = start_point_episode(world, rng)
    if goal_xz is None:
        return None
    frames = _drive(world, rng, ExploringPointExpert(world, goal_xz), noise, max_steps, perturb)
    return point_episode_arrays(frames, goal_xz)


def sample_object_goal(world, rng: np.random.Generator) -> int | None:
    """A category present in the house whose nearest instance is more than 1 m of path from
    the agent (as ObjectNav's episodes are drawn), or None."""
    for c in rng.permutation(np.unique(world.object_category)):
        goal = ViewGoal(world, np.flatnonzero(world.object_category == c), max_dist=GOAL_RADIUS)
        d = float(world.occupancy.lookup(goal.field, world.agent_xz()))
        if np.isfinite(d) and d > 1.0:
            return int(c)
    return None


def run_explore_objectnav_episode(world, rng: np.random.Generator, noise: str = "none", max_steps: int = 300,
                                  perturb: float = 0.0) -> dict | None:
    """One ObjectNav episode in the loaded house, driven by the exploring expert (perturbed as
    tours are with ``perturb`` > 0). Per-frame ``rgb, action, expert_action, pose, visible,
    target`` and ``object_goal`` (the category), or None when no category is in range or the
    expert found none within ``max_steps``."""
    random_start(world, rng)
    category = sample_object_goal(world, rng)
    if category is None:
        return None
    frames = _drive(world, rng, ExploringObjectExpert(world, category), noise, max_steps, perturb)
    if frames is None or frames["action"][-1] != STOP:
        return None  # no demonstration of finding it
    n = len(frames["action"])
    return episode_arrays(frames | {"target": [category] * n}) | {"object_goal": np.full(n, category, np.int16),
                                                                  "target_order": []}


def _drive(world, rng: np.random.Generator, expert, noise: str, max_steps: int, perturb: float) -> dict | None:
    """Run ``expert`` (perturbed with probability ``perturb``) until it stops or for ``max_steps``
    frames: per-frame lists ``rgb, action, expert_action, pose, visible``; None when the expert
    gives up (an ObjectNav house seen whole without finding the category)."""
    noise_rng = np.random.default_rng(int(rng.integers(2**63)))
    perturbation = Perturbation(np.random.default_rng(int(rng.integers(2**63))) if perturb > 0 else None, perturb)
    frames = {k: [] for k in ("rgb", "action", "expert_action", "pose", "visible")}
    for _ in range(max_steps):
        label = expert(world)
        if label is None:
            return None
        action = STOP if label == STOP else perturbation(label)
        frames["rgb"].append(world.render_rgb())
        frames["action"].append(action)
        frames["expert_action"].append(label)
        frames["pose"].append(world.pose())
        frames["visible"].append(world.visible())
        if action == STOP:
            break
        if not world.apply(action, noise, noise_rng):
            perturbation.blocked()
    return frames
