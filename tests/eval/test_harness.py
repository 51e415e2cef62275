"""The evaluation harness: fixed episode sets, the expert succeeds, the random agent does not."""

import numpy as np
import pytest

from entl.eval.agents import ExpertAgent, RandomAgent
from entl.eval.harness import evaluate


def test_expert_succeeds_and_episode_set_is_fixed():
    r1 = evaluate(ExpertAgent(), "pointnav", "val", episodes=3, seed=7, progress=False)
    r2 = evaluate(ExpertAgent(), "pointnav", "val", episodes=3, seed=7, progress=False)
    assert r1["success"] == 1.0 and r1["spl"] > 0.9
    assert r1["success_ci95"] == 0.0 and 0 < r1["success_wilson95"][0] < 1 == r1["success_wilson95"][1]
    assert [e["house"] for e in r1["per_episode"]] == [e["house"] for e in r2["per_episode"]]
    assert r1["spl"] == r2["spl"]


def test_dev_split_is_evaluated_and_train_refused(tmp_path, capsys):
    import json

    from entl.cli import main

    out = tmp_path / "dev.json"
    assert main(["eval", "--agent", "expert", "--task", "pointnav", "--split", "dev", "--episodes", "2",
                 "--quiet", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["split"] == "dev" and r["success"] == 1.0
    assert main(["eval", "--agent", "expert", "--task", "pointnav", "--split", "train", "--quiet"]) == 2
    assert "dev" in capsys.readouterr().err  # the refusal lists the valid splits


def test_expert_objectnav_and_random_pointnav():
    assert evaluate(ExpertAgent(), "objectnav", "shift", episodes=2, progress=False)["success"] == 1.0
    assert evaluate(RandomAgent(0), "pointnav", "val", episodes=5, progress=False)["success"] <= 0.2


def test_a_position_without_a_path_on_the_grid_is_counted_not_averaged(monkeypatch):
    import numpy as np

    import entl.envs.tasks as tasks

    class Turner:  # turns in place until the step limit
        name, episode = "turner", -1

        def reset(self, env, obs, info):
            self.episode += 1

        def act(self, obs, info):
            return 2

    agent, geodesic = Turner(), tasks.PointNavEnv._geodesic
    # in the first episode the agent stands where the inflated grid has no path to the goal
    monkeypatch.setattr(tasks.PointNavEnv, "_geodesic",
                        lambda env: np.inf if env.steps > 0 and agent.episode == 0 else geodesic(env))
    r = evaluate(agent, "pointnav", "val", episodes=3, seed=3, progress=False, max_steps=3)
    assert r["per_episode"][0]["distance_to_goal"] is None and r["no_path_at_end"] == 1
    rest = [e["distance_to_goal"] for e in r["per_episode"][1:]]
    assert None not in rest and r["distance_to_goal_end"] == pytest.approx(sum(rest) / 2)
    # every episode timed out: none has a distance at its stop
    assert np.isnan(r["distance_to_goal"]) and r["no_path_at_stop"] == 0
    from entl.eval.harness import format_table

    assert format_table(r).splitlines()[1].endswith("–")  # no distance at a stop to show


def test_the_distance_at_stop_leaves_out_the_episodes_that_never_stopped():
    class StopsOnOdd:  # stops at once in episodes 1 and 3, turns until the step limit in the others
        name, episode = "stops-on-odd", -1

        def reset(self, env, obs, info):
            self.episode += 1

        def act(self, obs, info):
            return 6 if self.episode % 2 else 2

    r = evaluate(StopsOnOdd(), "pointnav", "val", episodes=4, seed=3, progress=False, max_steps=3)
    d = [e["distance_to_goal"] for e in r["per_episode"]]
    assert [e["outcome"] for e in r["per_episode"]] == ["timeout", "stopped", "timeout", "stopped"]
    assert r["distance_to_goal"] == pytest.approx((d[1] + d[3]) / 2)
    assert r["distance_to_goal_end"] == pytest.approx(sum(d) / 4) != r["distance_to_goal"]


class _Fixed:
    """Takes one action, always."""

    def __init__(self, action):
        self.action, self.name = action, f"fixed-{action}"

    def reset(self, env, obs, info):
        pass

    def act(self, obs, info):
        return self.action


def test_outcomes_and_blocked_moves():
    from entl.envs.world import STEP
    from entl.eval.harness import format_table

    ahead = evaluate(_Fixed(0), "pointnav", "val", episodes=2, seed=3, progress=False, max_steps=120)
    for e in ahead["per_episode"]:
        # no motion noise: a move goes the full step or, blocked, nowhere; no room is 30 m long
        assert e["outcome"] == "timeout" and e["moves"] == 120
        assert e["blocked_moves"] == 120 - round(e["path_length"] / STEP) > 0
    assert ahead["outcomes"] == {"success": 0, "stopped": 0, "timeout": 2}
    assert ahead["max_steps"] == 120 and ahead["resolution"] == 64  # the episode set's settings, recorded
    assert ahead["blocked_move_fraction"] == sum(e["blocked_moves"] for e in ahead["per_episode"]) / 240
    assert "0 stopped away from the goal, 2 ran out of steps" in format_table(ahead)
    # MoveAhead for ever: pinned where at least 3 in 4 of the moves were blocked
    assert ahead["pinned_timeouts"] == sum(e["blocked_moves"] >= 90 for e in ahead["per_episode"])
    assert f"({ahead['pinned_timeouts']} pinned: 75% or more of their moves blocked)" in format_table(ahead)

    stop = evaluate(_Fixed(6), "pointnav", "val", episodes=2, seed=3, progress=False)
    assert stop["max_steps"] == 500
    assert stop["outcomes"] == {"success": 0, "stopped": 2, "timeout": 0} and stop["blocked_move_fraction"] == 0
    assert stop["pinned_timeouts"] == 0 and "pinned" not in format_table(stop)
    expert = evaluate(ExpertAgent(), "pointnav", "val", episodes=2, seed=3, progress=False)
    assert expert["outcomes"]["success"] == 2
    assert "success 2 of 2: 95% Wilson interval [0.342, 1.000]" in format_table(expert)  # 2 / (2 + 1.96²)


def test_maps_draw_each_episode_with_its_outcome(tmp_path):
    from PIL import Image

    evaluate(_Fixed(0), "pointnav", "val", episodes=2, seed=3, progress=False, max_steps=20, maps=tmp_path)
    evaluate(ExpertAgent(), "objectnav", "val", episodes=1, seed=3, progress=False, maps=tmp_path)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["objectnav-val-000-success.png", "pointnav-val-000-timeout.png", "pointnav-val-001-timeout.png"]
    for p in tmp_path.iterdir():
        img = np.asarray(Image.open(p).convert("RGB"))
        assert img.shape[0] > 300 and img.std() > 10  # a drawn map, not a blank canvas


def test_api_refuses_what_the_cli_refuses_and_flags_a_task_does_not_read(tmp_path):
    from entl.eval.cli import run_eval

    with pytest.raises(ValueError, match="split"):
        run_eval("expert", "pointnav", split="train", episodes=1, progress=False)  # a training house
    with pytest.raises(ValueError, match="--episodes must be positive"):
        run_eval("expert", "pointnav", episodes=0, progress=False)
    with pytest.raises(ValueError, match="does not read --temperature"):
        run_eval(str(tmp_path), "frames", temperature=0.5, progress=False)
    with pytest.raises(ValueError, match="does not read --noise, --pose-head-weight"):
        run_eval(str(tmp_path), "frames", noise="stochastic", head_weight=1.0, progress=False)


def test_a_sampling_agents_draws_are_seeded_by_the_episode(monkeypatch):
    """Episode i's sampled actions are a function of episode i alone, not of the draws before it."""
    from entl.envs.tasks import episode_seed

    class Spy(RandomAgent):
        seeds = []

        def seed_episode(self, seed):
            self.seeds.append(seed)
            super().seed_episode(seed)

    a = evaluate(Spy(), "pointnav", episodes=2, seed=4, progress=False)
    assert Spy.seeds == [episode_seed("val", 4, i) for i in range(2)]
    b = evaluate(RandomAgent(seed=123), "pointnav", episodes=2, seed=4, progress=False)  # another agent seed
    assert a["per_episode"] == b["per_episode"]  # the episode seeds its draws


def test_entl_runs_get_the_evaluation_seed(monkeypatch, tmp_path):
    from entl.agent import Agent
    from entl.eval.agents import make_agent

    got = {}
    monkeypatch.setattr(Agent, "from_checkpoint", classmethod(lambda cls, run, **kw: got.update(kw) or
                                                              type("A", (), {"as_eval_agent": lambda s, t: s})()))
    make_agent(str(tmp_path), "pointnav", seed=5, temperature=0.5)
    assert got["seed"] == 5 and got["temperature"] == 0.5
