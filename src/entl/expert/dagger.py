"""Policy-driven PointNav episodes labelled by the expert (DAgger, Ross et al. 2011).

A policy trained on expert tours only ever saw the states the expert (and its perturbations)
led to. Driving on its own it reaches others — pressed against a wall, circling behind one —
where it has never been shown what to do, and its errors compound. Here a trained agent
drives a PointNav episode, with its own pose estimate as in evaluation, and at every state
the planner's action towards the goal is recorded as the label. ``action`` records what was
taken (the model's input), ``expert_action`` the label, ``point_goal`` the goal.

The policy's own Stop is not taken unless the expert would stop too: the episode would end
where the interesting states begin. The labels come from the omniscient planner, or from the
exploring expert over what the agent has seen so far (``expert="explore"``). With
``expert_prob`` > 0, each step the expert's action is taken instead with that probability
(DAgger's β). The episode ends when the agent is
within the expert's stop radius of the goal (the last frame's action is Stop) or after
``max_steps`` frames.
"""

from __future__ import annotations

import numpy as np

from entl.envs.tasks import goal_offset_in
from entl.envs.world import STOP
from entl.expert.explore import POINT_EXPERTS, point_episode_arrays, start_point_episode


def run_dagger_episode(world, rng: np.random.Generator, agent, noise: str = "none", max_steps: int = 300,
                       expert_prob: float = 0.0, expert: str = "planner") -> dict | None:
    """One PointNav episode in the loaded house, driven by ``agent`` (an ``entl.agent.Agent``).

    :param expert: who labels: ``planner`` (the whole map) or ``explore`` (what the agent has
        seen so far, :mod:`entl.expert.explore`).
    Returns per-frame ``rgb, action, expert_action, pose, visible, target, point_goal``, or
    None when the house has no goal in PointNav's distance range from the drawn start.
    """
    goal_xz = start_point_episode(world, rng)
    if goal_xz is None:
        return None
    label = POINT_EXPERTS[expert](world, goal_xz)
    noise_rng = np.random.default_rng(int(rng.integers(2**63)))
    mix_rng = np.random.default_rng(int(rng.integers(2**63)))
    agent.reset(goal_offset_in(world.pose(), goal_xz), "pointnav")
    frames = {k: [] for k in ("rgb", "action", "expert_action", "pose", "visible")}
    for _ in range(max_steps):
        rgb = world.render_rgb()
        expert_act = label(world)
        if expert_act == STOP:
            action = STOP
        else:
            state = agent.policy.snapshot()
            action = agent.act(rgb)
            if action == STOP or (expert_prob > 0 and mix_rng.random() < expert_prob):
                agent.policy.restore(state)  # the agent's history must hold the action taken
                action = agent.act(rgb, action=expert_act)
        frames["rgb"].append(rgb)
        frames["action"].append(action)
        frames["expert_action"].append(expert_act)
        frames["pose"].append(world.pose())
        frames["visible"].append(world.visible())
        if action == STOP:
            break
        world.apply(action, noise, noise_rng)
    return point_episode_arrays(frames, goal_xz)
