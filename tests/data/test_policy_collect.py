"""Policy-driven collection (DAgger): the policy's actions taken, the expert's recorded as labels;
and PointNav episodes of the exploring expert."""

import numpy as np
import pytest
import torch

from entl.data import Dataset
from entl.data.collect import collect, explore_settings, policy_settings
from entl.envs.house import generate_house
from entl.envs.world import MOVE_AHEAD, ROTATE_LEFT, STOP
from entl.errors import EntlError
from entl.expert.dagger import run_dagger_episode
from entl.expert.explore import NO_TARGET, run_explore_episode, run_explore_objectnav_episode


class ScriptedAgent:
    """Stands in for ``entl.agent.Agent``: proposes ``proposal`` every step, logs what it committed."""

    def __init__(self, proposal):
        self.proposal = proposal
        self.policy = self
        self.rng = torch.Generator()
        self.committed: list[int] = []

    def reset(self, goal, task):
        assert task == "pointnav" and np.shape(goal) == (2,)
        self.goal, self.committed = np.asarray(goal), []

    def snapshot(self):
        return len(self.committed)

    def restore(self, n):
        del self.committed[n:]

    def act(self, rgb, action=None):
        a = self.proposal if action is None else int(action)
        self.committed.append(a)
        return a


def episode(world, agent, seed=0, **kw):
    rng = np.random.default_rng(seed)
    world.load(generate_house("train", int(rng.integers(1000))))
    return run_dagger_episode(world, rng, agent, **kw)


def test_a_policy_that_only_stops_follows_the_expert_to_the_goal(world):
    agent = ScriptedAgent(STOP)
    ep = episode(world, agent, max_steps=400)
    # its premature Stops are replaced by the expert's action, so it walks the expert's path
    assert np.array_equal(ep["action"], ep["expert_action"]) and ep["action"][-1] == STOP
    assert agent.committed == ep["action"][:-1].tolist()  # the agent's history holds what was taken
    goal = ep["point_goal"]
    assert (goal == goal[0]).all() and (ep["target"] == NO_TARGET).all()
    assert np.hypot(*(ep["pose"][-1, :2] - goal[0])) < 0.2  # the goal is in the poses' (x, y) frame
    assert len(ep["action"]) > 6  # PointNav goals lie 1.5 m or more away


def test_the_policy_drives_and_the_expert_labels(world):
    ep = episode(world, ScriptedAgent(ROTATE_LEFT), seed=1, max_steps=30)
    assert len(ep["action"]) == 30 and (ep["action"] == ROTATE_LEFT).all()
    assert (ep["pose"][:, :2] == ep["pose"][0, :2]).all()  # spinning on the spot
    assert (ep["expert_action"] == MOVE_AHEAD).any()        # facing the path, the expert would go


def test_expert_prob_mixes_in_the_expert(world):
    ep = episode(world, ScriptedAgent(ROTATE_LEFT), seed=1, max_steps=60, expert_prob=0.5)
    took_expert = (ep["action"] == ep["expert_action"]) & (ep["expert_action"] != ROTATE_LEFT)
    assert took_expert.any() and (ep["action"] == ROTATE_LEFT).any()


def test_collect_with_a_policy(tmp_path, monkeypatch):
    import entl.data.collect as C

    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(b"weights")
    monkeypatch.setattr(C, "_policy_agent", lambda settings: ScriptedAgent(STOP))
    out = tmp_path / "dagger"
    m = collect(out, frames=30, split="train", seed=0, episodes_per_shard=1, progress=False,
                policy=policy_settings(run, expert_prob=0.0))
    ds = Dataset(out)
    assert ds.frames == m["frames"] >= 30 and ds.optional_array("point_goal").shape == (ds.frames, 2)
    assert np.array_equal(ds.array("action"), ds.array("expert_action"))
    with pytest.raises(EntlError, match="expert_prob"):
        collect(out, frames=30, split="train", seed=0, episodes_per_shard=1, progress=False,
                policy=policy_settings(run, expert_prob=0.5))
    with pytest.raises(EntlError, match="policy"):  # expert tours into a policy-driven collection
        collect(out, frames=30, split="train", seed=0, episodes_per_shard=1, progress=False)
    with pytest.raises(EntlError, match="no trained ENTL run"):
        policy_settings(tmp_path / "nothing")


def test_exploring_expert_episodes_end_at_their_goal(world):
    rng = np.random.default_rng(3)
    world.load(generate_house("train", int(rng.integers(1000))))
    ep = run_explore_episode(world, rng, max_steps=400)
    assert ep["action"][-1] == STOP and np.array_equal(ep["action"], ep["expert_action"])
    assert np.hypot(*(ep["pose"][-1, :2] - ep["point_goal"][0])) < 0.2
    rng = np.random.default_rng(3)
    world.load(generate_house("train", int(rng.integers(1000))))
    perturbed = run_explore_episode(world, rng, max_steps=400, perturb=0.3)
    assert (perturbed["action"] != perturbed["expert_action"]).any() and perturbed["action"][-1] == STOP
    assert np.array_equal(perturbed["point_goal"][0], ep["point_goal"][0])  # the same episode, perturbed


def test_dagger_with_the_exploring_expert_as_labeller(world):
    agent = ScriptedAgent(STOP)
    ep = episode(world, agent, seed=3, max_steps=400, expert="explore")
    assert np.array_equal(ep["action"], ep["expert_action"]) and ep["action"][-1] == STOP
    assert np.hypot(*(ep["pose"][-1, :2] - ep["point_goal"][0])) < 0.2


def test_collect_exploring_expert_episodes(tmp_path):
    out = tmp_path / "explore"
    m = collect(out, frames=30, split="train", seed=0, episodes_per_shard=1, progress=False, perturb=0.2,
                explore=explore_settings(max_steps=200))
    ds = Dataset(out)
    assert ds.frames == m["frames"] >= 30 and np.isfinite(ds.optional_array("point_goal")).all()
    assert ds.settings["expert"] == "explore" and ds.settings["perturb"] == 0.2
    with pytest.raises(EntlError, match="expert"):  # expert tours into an exploring collection
        collect(out, frames=30, split="train", seed=0, episodes_per_shard=1, progress=False, perturb=0.2)
    with pytest.raises(ValueError, match="max-steps"):
        explore_settings(max_steps=1)


def test_exploring_objectnav_episodes_end_seeing_their_category(world):
    for seed in range(3):
        rng = np.random.default_rng(seed)
        world.load(generate_house("train", int(rng.integers(1000))))
        ep = run_explore_objectnav_episode(world, rng, max_steps=400)
        if ep is None:
            continue
        c = int(ep["object_goal"][0])
        assert ep["action"][-1] == STOP and ep["visible"][-1, c] and (ep["object_goal"] == c).all()
        assert (ep["target"] == c).all() and len(ep["action"]) > 1
        return
    pytest.fail("no ObjectNav episode in 3 houses")


def test_collect_exploring_objectnav_episodes(tmp_path):
    out = tmp_path / "explore-on"
    collect(out, frames=20, split="train", seed=0, episodes_per_shard=1, progress=False,
            explore=explore_settings("objectnav", max_steps=300))
    ds = Dataset(out)
    assert ds.settings["task"] == "objectnav" and (ds.optional_array("object_goal") >= 0).all()
    assert ds.optional_array("point_goal") is None
    with pytest.raises(ValueError, match="PointNav episodes only"):
        collect(tmp_path / "x", frames=20, split="train", policy={"policy": "p"}, explore=explore_settings("objectnav"))
    with pytest.raises(ValueError, match="task"):
        explore_settings("roomnav")
