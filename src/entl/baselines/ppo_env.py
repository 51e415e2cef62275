"""The PPO baseline's view of the navigation envs: shaped reward, policy observation, seeded workers.

    GeodesicReward(env)        reward = (d_before − d_after) − 0.01 + 2.5·[success]   (d geodesic, m)
    PolicyObservation(env, obs) {"image": (H, W, 3|4) uint8, "goal": float32 vector}
    policy_observation(obs, task, depth)   the same mapping, for the evaluation agent
    make_ppo_env(...), make_vec_env(...)   Monitor-wrapped train-split envs, one per worker

The reward is the PointNav literature's (Wijmans et al. 2020, DD-PPO), computed here from
``info["geodesic_distance"]`` so its terms are settings of the run rather than of the env.
The image is the env's ``rgb``, plus for ``rgbd`` a fourth channel of depth: MiniWorld leaves
the depth buffer of the frame it just drew in the observation framebuffer, so reading it costs
about 20 µs (a fresh ``render_depth`` would cost a second render, ~3 ms at 64×64). Depth is
clipped at 10 m (DD-PPO's range) and stored as uint8 so SB3 treats the 4 channels as one
image. The goal is the PointNav offset (forward, left) m in the start frame, or a one-hot of
the ObjectNav category. No pose: the envs give the agent none.

Workers are separate processes started with ``forkserver`` (a forked MiniWorld hangs); each
imports MiniWorld through ``entl.envs.tasks`` → ``entl.envs.render`` (headless pyglet), never
directly.
"""

from __future__ import annotations

import hashlib
import math
from functools import partial

import gymnasium as gym
import numpy as np
from gymnasium import spaces

OBS_KINDS = ("rgb", "rgbd")
SUCCESS_BONUS = 2.5
TIME_PENALTY = 0.01
DEPTH_MAX = 10.0  # metres; farther reads as 255 (the sky is 100 m away)
# far and near planes MiniWorld renders with (miniworld.MiniWorldEnv.render_obs)
_Z_NEAR, _Z_FAR = 0.04, 100.0


def env_seed(seed: int, index: int, start_frame: int = 0) -> int:
    """First-reset seed of worker ``index`` of a run with ``seed``, (re)started at ``start_frame``.

    Hashed rather than ``seed + index`` so runs with neighbouring seeds share no worker stream,
    and a resumed run meets new episodes instead of replaying its first ones."""
    digest = hashlib.sha256(f"entl-ppo/{seed}/{index}/{start_frame}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


# -- observation ---------------------------------------------------------------------------------

def goal_space(task: str) -> spaces.Box:
    from entl.envs.house import CATEGORY_NAMES

    if task == "pointnav":
        return spaces.Box(-50.0, 50.0, (2,), np.float32)
    return spaces.Box(0.0, 1.0, (len(CATEGORY_NAMES),), np.float32)


def image_space(resolution: int, obs_kind: str) -> spaces.Box:
    return spaces.Box(0, 255, (resolution, resolution, 4 if obs_kind == "rgbd" else 3), np.uint8)


def depth_to_uint8(depth_m: np.ndarray) -> np.ndarray:
    """Metres (H, W[, 1]) → (H, W, 1) uint8, 0 m → 0 and ≥ DEPTH_MAX → 255."""
    d = np.asarray(depth_m, np.float32).reshape(depth_m.shape[0], depth_m.shape[1], 1)
    return np.round(np.clip(d / DEPTH_MAX, 0.0, 1.0) * 255.0).astype(np.uint8)


def last_depth(world) -> np.ndarray:
    """Depth (H, W, 1) m of the frame ``world`` last rendered into its observation framebuffer.

    Valid only right after that render (an env's reset/step): callers that cannot be sure use
    ``world.render_depth()``, which draws the frame again."""
    return world.obs_fb.get_depth_map(_Z_NEAR, _Z_FAR)


def policy_observation(obs: dict, task: str, depth: np.ndarray | None = None) -> dict:
    """The policy's input from an env observation (``rgb``, ``goal``) and, for rgbd, depth in m."""
    rgb = np.asarray(obs["rgb"], np.uint8)
    image = rgb if depth is None else np.concatenate([rgb, depth_to_uint8(depth)], -1)
    if task == "pointnav":
        goal = np.asarray(obs["goal"], np.float32).reshape(2)
    else:
        goal = np.zeros(goal_space(task).shape, np.float32)
        goal[int(obs["goal"])] = 1.0
    return {"image": np.ascontiguousarray(image), "goal": goal}


# -- wrappers ------------------------------------------------------------------------------------

class GeodesicReward(gym.Wrapper):
    """Reward = decrease in geodesic distance to the goal − ``time_penalty`` + ``success_bonus``
    on the step that ends the episode in success.

    A step where either distance is not finite (the agent off the grid's reachable cells) earns
    no progress term, so one bad lookup cannot hand out an infinite reward."""

    def __init__(self, env: gym.Env, success_bonus: float = SUCCESS_BONUS, time_penalty: float = TIME_PENALTY):
        super().__init__(env)
        self.success_bonus, self.time_penalty = float(success_bonus), float(time_penalty)
        self._prev = math.inf

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._prev = float(info["geodesic_distance"])
        return obs, info

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        d = float(info["geodesic_distance"])
        progress = self._prev - d if math.isfinite(self._prev) and math.isfinite(d) else 0.0
        self._prev = d
        reward = progress - self.time_penalty + (self.success_bonus if info["success"] else 0.0)
        return obs, float(reward), terminated, truncated, info


class PolicyObservation(gym.ObservationWrapper):
    """``{"image", "goal"}`` as in :func:`policy_observation` (depth read from the env's world)."""

    def __init__(self, env: gym.Env, obs_kind: str = "rgb"):
        from entl.errors import check_choice

        check_choice("--obs", obs_kind, OBS_KINDS)
        super().__init__(env)
        base = env.unwrapped
        self.obs_kind, self.task = obs_kind, base.task
        self.observation_space = spaces.Dict({"image": image_space(base.resolution, obs_kind),
                                              "goal": goal_space(base.task)})

    def observation(self, obs):
        # called straight after the env's reset/step rendered this frame, so its depth is current
        depth = last_depth(self.env.unwrapped.world) if self.obs_kind == "rgbd" else None
        return policy_observation(obs, self.task, depth)


def make_ppo_env(task: str, obs_kind: str, seed: int, *, split: str = "train", resolution: int = 64,
                 noise: str = "none", success_bonus: float = SUCCESS_BONUS, time_penalty: float = TIME_PENALTY,
                 house_episodes: int = 1, randomize_appearance: bool = False, monitor: bool = True) -> gym.Env:
    """One training env: task env → shaped reward → policy observation (→ SB3 Monitor, which
    puts the episode's return, length and ``success`` in the last step's ``info["episode"]``)."""
    from entl.envs.tasks import make_env  # MiniWorld through entl.envs.render: headless in every worker

    env = make_env(task, split=split, seed=seed, resolution=resolution, noise=noise, house_episodes=house_episodes,
                   randomize_appearance=randomize_appearance)
    env = PolicyObservation(GeodesicReward(env, success_bonus, time_penalty), obs_kind)
    if monitor:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env, info_keywords=("success",))
    return env


def make_vec_env(task: str, obs_kind: str, seed: int, envs: int, *, start_frame: int = 0, **kwargs):
    """``envs`` train-split workers in ``forkserver`` subprocesses, worker i seeded with
    ``env_seed(seed, i, start_frame)`` at its first reset (later resets continue its own stream)."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    fns = [partial(make_ppo_env, task, obs_kind, env_seed(seed, i, start_frame), **kwargs) for i in range(envs)]
    return SubprocVecEnv(fns, start_method="forkserver")
