"""PointNav and ObjectNav as ``gymnasium.Env``s over the procedural houses.

Description
    The agent starts at a random free pose of a house drawn from the split's pool and must
    reach a goal with the paper's 7 actions (``entl.envs.world.ACTIONS``), at most 500 steps.
Action Space
    ``Discrete(7)``: MoveAhead, MoveBack, RotateLeft, RotateRight, LookUp, LookDown, Stop.
Observation
    ``{"rgb": (H, W, 3) uint8, "goal": ...}`` — PointNav: the goal's offset from the start pose
    in the start frame, (forward, left) metres, float32; ObjectNav: the category index.
    There is no pose sensor: ``info["pose"]`` is for evaluation, not for the agent.
Info
    ``pose`` (X, Y, θ°, pitch°) world frame, ``visible`` (bool per category), ``geodesic_distance``
    to the goal (m), ``success``, ``path_length`` travelled (m), ``shortest_path_length`` (m).
Success
    PointNav: Stop within 0.2 m of the goal. ObjectNav: Stop while an instance of the goal
    category is visible (in view, unoccluded, within 1.5 m).
Reward
    Decrease in geodesic distance, −0.01 per step, +2.5 on success (for RL baselines).
"""

from __future__ import annotations

import hashlib
import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from entl.envs.house import CATEGORY_NAMES, EVAL_SPLITS, SHIFT_FACTORS, base_split, generate_house, randomize_appearance
from entl.envs.visibility import GOAL_RADIUS
from entl.errors import check_choice

TASKS = ("pointnav", "objectnav")
MAX_STEPS = 500
POINT_SUCCESS_RADIUS = 0.2
# Houses each split draws from; train's pool is effectively unbounded.
HOUSE_POOL = {"train": 1_000_000, "val": 1000, "shift": 1000, "dev": 1000}
HOUSE_POOL.update({f: HOUSE_POOL[base_split(f)] for f in SHIFT_FACTORS})
POINTNAV_RANGE = (1.5, 12.0)   # geodesic start→goal distance (m) of PointNav episodes


def episode_seed(split: str, seed: int, index: int) -> int:
    """Seed of evaluation episode ``index`` in the fixed set ``(split, seed)``; a shift factor
    family draws its base family's episodes (the same houses, starts and goals)."""
    digest = hashlib.sha256(f"entl-episode/{base_split(split)}/{seed}/{index}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def sample_point_goal(world, rng: np.random.Generator) -> np.ndarray | None:
    """A free cell (x, z) at a geodesic distance in ``POINTNAV_RANGE`` from the agent, or None."""
    occ = world.occupancy
    d = occ.distance_field(world.agent_xz()[None])[occ.free]
    ok = np.flatnonzero((d >= POINTNAV_RANGE[0]) & (d <= POINTNAV_RANGE[1]))
    if len(ok) == 0:
        return None
    return occ.free_points()[ok[int(rng.integers(len(ok)))]]


def goal_offset_in(pose, goal_xz) -> np.ndarray:
    """(forward, left) metres of the world point ``goal_xz`` (x, z) in the frame of ``pose`` (x, y, θ°)."""
    dx, dy = goal_xz[0] - pose[0], -goal_xz[1] - pose[1]
    th = math.radians(float(pose[2]))
    return np.array([math.cos(th) * dx + math.sin(th) * dy, -math.sin(th) * dx + math.cos(th) * dy], np.float32)


class NavEnv(gym.Env):
    """Shared machinery of the two tasks (subclasses define the goal)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    task = ""

    def __init__(self, split: str = "val", seed: int | None = None, resolution: int = 64,
                 noise: str = "none", max_steps: int = MAX_STEPS, render_mode: str | None = None,
                 house_episodes: int = 1, randomize_appearance: bool = False):
        from entl.envs.world import ACTIONS, NOISE_PROFILES, HouseWorld

        check_choice("split", split, EVAL_SPLITS)
        check_choice("noise profile", noise, NOISE_PROFILES)
        if resolution not in (64, 128, 256):
            raise ValueError(f"unknown resolution {resolution}; valid: 64, 128, 256")
        if house_episodes < 1:
            raise ValueError(f"house_episodes must be ≥ 1, got {house_episodes}")
        self.split, self.noise, self.resolution, self.max_steps = split, noise, resolution, max_steps
        self.house_episodes, self._house_uses = int(house_episodes), 0
        self.randomize_appearance = bool(randomize_appearance)
        self.render_mode = render_mode
        self._default_seed = seed
        self.world = HouseWorld(resolution)
        self.action_space = spaces.Discrete(len(ACTIONS))
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (resolution, resolution, 3), np.uint8),
            "goal": self._goal_space(),
        })
        self._last_rgb = None

    def close(self) -> None:
        self.world.close()

    # -- episode -----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None:  # the constructor's seed seeds the first reset only, and only an unseeded one
            seed = self._default_seed
        self._default_seed = None
        # a seeded reset is one fixed episode: it draws its own house
        reuse = seed is None and 0 < self._house_uses < self.house_episodes
        super().reset(seed=seed)
        rng = self.np_random
        for attempt in range(100):
            if attempt == 0 and reuse:
                house = self.house
            else:
                house = int(rng.integers(HOUSE_POOL[self.split]))
                self._house_uses = 0
            spec = generate_house(self.split, house)
            self.world.load(randomize_appearance(spec) if self.randomize_appearance else spec)
            free = self.world.occupancy.free_points()
            start = free[int(rng.integers(len(free)))]
            self.world.set_agent(start[0], start[1], float(rng.uniform(-math.pi, math.pi)))
            if self._sample_goal(rng):
                break
        else:
            raise RuntimeError("could not sample a reachable episode in 100 houses")
        self._noise_rng = np.random.default_rng(int(rng.integers(2**63)))
        self.house = house
        self._house_uses += 1
        self.steps = 0
        self.path_length = 0.0
        self.start_pose = self.world.pose()
        self.shortest_path_length = self._geodesic()
        self._prev_geodesic = self.shortest_path_length
        obs = self._obs()
        return obs, self._info(success=False)

    def step(self, action):
        from entl.envs.world import STOP

        action = int(action)
        if not self.action_space.contains(action):
            raise ValueError(f"action {action} outside Discrete(7)")
        before = self.world.agent_xz()
        self.world.apply(action, self.noise, self._noise_rng)
        self.steps += 1
        self.path_length += float(np.linalg.norm(self.world.agent_xz() - before))
        success = action == STOP and self._success()
        terminated = action == STOP
        truncated = not terminated and self.steps >= self.max_steps
        geo = self._geodesic()
        reward = (self._prev_geodesic - geo if np.isfinite(geo) else 0.0) - 0.01 + (2.5 if success else 0.0)
        self._prev_geodesic = geo
        return self._obs(), float(reward), terminated, truncated, self._info(success=success, geodesic=geo)

    def render(self):
        return self._last_rgb

    # -- helpers -----------------------------------------------------------------------------
    def _obs(self) -> dict:
        self._last_rgb = self.world.render_rgb()
        return {"rgb": self._last_rgb, "goal": self._goal_obs()}

    def _geodesic(self) -> float:
        return float(self.world.occupancy.lookup(self.expert_goal.field, self.world.agent_xz()))

    def _info(self, success: bool, geodesic: float | None = None) -> dict:
        return {
            "pose": self.world.pose(),
            "visible": self.world.visible(),
            "geodesic_distance": self._geodesic() if geodesic is None else geodesic,
            "success": bool(success),
            "path_length": self.path_length,
            "shortest_path_length": self.shortest_path_length,
            "house": (self.split, self.house),
        }


class PointNavEnv(NavEnv):
    __doc__ = __doc__
    task = "pointnav"

    def _goal_space(self):
        return spaces.Box(-50.0, 50.0, (2,), np.float32)

    def _sample_goal(self, rng) -> bool:
        from entl.expert.planner import PointGoal

        goal = sample_point_goal(self.world, rng)
        if goal is None:
            return False
        self.goal_xz = goal
        self.expert_goal = PointGoal(self.world, goal)
        return True

    def _goal_obs(self) -> np.ndarray:
        # offset in the start frame: forward along the start heading, left perpendicular
        return goal_offset_in(self.start_pose if hasattr(self, "start_pose") else self.world.pose(), self.goal_xz)

    def _success(self) -> bool:
        return float(np.linalg.norm(self.world.agent_xz() - self.goal_xz)) <= POINT_SUCCESS_RADIUS

    def reset(self, *, seed=None, options=None):
        if hasattr(self, "start_pose"):
            del self.start_pose  # the goal offset is measured from the new start
        return super().reset(seed=seed, options=options)


class ObjectNavEnv(NavEnv):
    __doc__ = __doc__
    task = "objectnav"

    def _goal_space(self):
        return spaces.Discrete(len(CATEGORY_NAMES))

    def _sample_goal(self, rng) -> bool:
        from entl.expert.planner import ViewGoal

        w = self.world
        cats = [c for c in np.unique(w.object_category)]
        for c in rng.permutation(cats):
            inst = np.flatnonzero(w.object_category == c)
            # shortest paths end where success becomes possible (up to the full 1.5 m)
            metric = ViewGoal(w, inst, max_dist=GOAL_RADIUS)
            l = float(w.occupancy.lookup(metric.field, w.agent_xz()))
            if np.isfinite(l) and l > 1.0:
                self.goal_category = int(c)
                self.metric_goal = metric
                self.expert_goal = ViewGoal(w, inst)
                return True
        return False

    def _geodesic(self) -> float:
        return float(self.world.occupancy.lookup(self.metric_goal.field, self.world.agent_xz()))

    def _goal_obs(self) -> int:
        return int(self.goal_category)

    def _success(self) -> bool:
        return bool(self.world.visible()[self.goal_category])


def make_env(task: str, split: str = "val", seed: int = 0, resolution: int = 64, noise: str = "none",
             max_steps: int = MAX_STEPS, house_episodes: int = 1, randomize_appearance: bool = False) -> NavEnv:
    """A gymnasium env for ``task`` in {pointnav, objectnav}; the first reset uses ``seed``.

    ``house_episodes`` > 1: unseeded resets keep the house for that many episodes (new start
    and goal each), skipping the house's build: for RL, whose early episodes are a few steps
    long and would otherwise spend most of their time building houses. ``randomize_appearance``:
    each house's textures and light as ``entl collect --randomize-appearance`` draws them (the
    same episodes, other pixels), for an agent trained in the simulator on the tours' appearance."""
    check_choice("task", task, TASKS)
    cls = PointNavEnv if task == "pointnav" else ObjectNavEnv
    return cls(split=split, seed=seed, resolution=resolution, noise=noise, max_steps=max_steps,
               house_episodes=house_episodes, randomize_appearance=randomize_appearance)
