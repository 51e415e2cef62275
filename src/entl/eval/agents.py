"""Agents the harness can run: ``expert`` (privileged planner), ``random``, or a trained RUN.

An agent has ``reset(env, obs, info)`` and ``act(obs, info) -> action``. Only the expert and
diagnostic options may read privileged state (``env`` internals, ``info["pose"]``); a learned
agent sees ``obs`` only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

BUILTIN = ("expert", "random")


class ExpertAgent:
    """The closed-loop shortest-path planner with the true map and pose (an upper bound)."""

    name = "expert"

    def reset(self, env, obs, info) -> None:
        self.env = env.unwrapped

    def act(self, obs, info) -> int:
        from entl.expert.planner import expert_action

        return expert_action(self.env.world, self.env.expert_goal)


class RandomAgent:
    """Uniform over the 7 actions, Stop included (the chance baseline)."""

    name = "random"

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def seed_episode(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, env, obs, info) -> None:
        pass

    def act(self, obs, info) -> int:
        return int(self.rng.integers(7))


def make_agent(spec: str, task: str, seed: int = 0, **options):
    """``expert``, ``random``, or the path of a training run directory (ENTL or a baseline)."""
    if spec == "expert":
        return ExpertAgent()
    if spec == "random":
        return RandomAgent(seed)
    if Path(spec).exists():
        from entl.baselines.agent import load_baseline
        from entl.rundir import run_kind

        if run_kind(spec) is not None:  # a baseline run (`entl baseline train`); ENTL runs have no "kind"
            if {options.pop("head_weight", None), options.pop("heading_weight", None)} != {None}:
                raise ValueError(f"{spec} is a baseline run: it has no pose head to weigh (--pose-head-weight is for ENTL runs)")
            if options.pop("stop_gate", None) is not None:
                raise ValueError(f"{spec} is a baseline run: it has no object head to gate its Stop (--stop-gate is "
                                 "for ENTL runs trained with the object head)")
            return load_baseline(spec, task, seed=seed, **options)
        from entl.agent import Agent

        return Agent.from_checkpoint(spec, seed=seed, **options).as_eval_agent(task)
    raise ValueError(f"unknown agent {spec!r}; valid: {', '.join(BUILTIN)}, or the directory of a training run")
