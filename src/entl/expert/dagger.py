"""Policy-driven PointNav episodes labelled by the expert (DAgger, Ross et al. 2011).

A policy trained on expert tours only ever saw the states the expert (and its perturbations)
led to. Driving on its own it reaches others — pressed against a wall, circling behind one —
where it has never been shown what to do, and its errors compound. Here a trained agent
drives a PointNav episode, with its own pose estimate as in evaluation, and at every state
the planner's action towards the goal is recorded as the label. ``action`` records what was
taken (the model's input), ``expert_action`` the label, ``point_goal`` the goal.

The policy's own Stop is not taken unless the expert would stop too: the episode would end
where the interesting states begin. With ``expert_prob`` > 0, each step the expert's action
is taken instead with that probability (DAgger's β). The episode ends when the agent is
within the expert's stop radius of the goal (the last frame's action is Stop) or after
``max_steps`` frames.
"""

from __future__ import annotations

import math

import numpy as np

from entl.envs.tasks import goal_offset_in, sample_point_goal
from entl.envs.world import STOP
from entl.expert.planner import PointGoal, expert_action
from entl.expert.tour import episode_arrays

NO_TARGET = -1  # ``target`` of frames that head for a point, not an object


def run_dagger_episode(world, rng: np.random.Generator, agent, noise: str = "none", max_steps: int = 300,
                       expert_prob: float = 0.0) -> dict | None:
    """One PointNav episode in the loaded house, driven by ``agent`` (an ``entl.agent.Agent``).

    Returns per-frame ``rgb, action, expert_action, pose, visible, target, point_goal``, or
    None when the house has no goal in PointNav's distance range from the drawn start.
    """
    free = world.occupancy.free_points()
    start = free[int(rng.integers(len(free)))]
    world.set_agent(start[0], start[1], float(rng.uniform(-math.pi, math.pi)))
    goal_xz = sample_point_goal(world, rng)
    if goal_xz is None:
        return None
    goal = PointGoal(world, goal_xz)
    noise_rng = np.random.default_rng(int(rng.integers(2**63)))
    mix_rng = np.random.default_rng(int(rng.integers(2**63)))
    agent.reset(goal_offset_in(world.pose(), goal_xz), "pointnav")
    frames = {k: [] for k in ("rgb", "action", "expert_action", "pose", "visible")}
    for _ in range(max_steps):
        rgb = world.render_rgb()
        expert = expert_action(world, goal)
        if expert == STOP:
            action = STOP
        else:
            state = agent.policy.snapshot()
            action = agent.act(rgb)
            if action == STOP or (expert_prob > 0 and mix_rng.random() < expert_prob):
                agent.policy.restore(state)  # the agent's history must hold the action taken
                action = agent.act(rgb, action=expert)
        frames["rgb"].append(rgb)
        frames["action"].append(action)
        frames["expert_action"].append(expert)
        frames["pose"].append(world.pose())
        frames["visible"].append(world.visible())
        if action == STOP:
            break
        world.apply(action, noise, noise_rng)
    n = len(frames["action"])
    goal_xy = np.array([goal_xz[0], -goal_xz[1]], np.float32)  # world (x, y), as poses are
    return episode_arrays(frames | {"target": [NO_TARGET] * n}) | {"point_goal": np.tile(goal_xy, (n, 1)),
                                                                   "target_order": []}
