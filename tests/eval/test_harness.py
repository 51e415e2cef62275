"""The evaluation harness: fixed episode sets, the expert succeeds, the random agent does not."""

from entl.eval.agents import ExpertAgent, RandomAgent
from entl.eval.harness import evaluate


def test_expert_succeeds_and_episode_set_is_fixed():
    r1 = evaluate(ExpertAgent(), "pointnav", "val", episodes=3, seed=7, progress=False)
    r2 = evaluate(ExpertAgent(), "pointnav", "val", episodes=3, seed=7, progress=False)
    assert r1["success"] == 1.0 and r1["spl"] > 0.9
    assert [e["house"] for e in r1["per_episode"]] == [e["house"] for e in r2["per_episode"]]
    assert r1["spl"] == r2["spl"]


def test_expert_objectnav_and_random_pointnav():
    assert evaluate(ExpertAgent(), "objectnav", "shift", episodes=2, progress=False)["success"] == 1.0
    assert evaluate(RandomAgent(0), "pointnav", "val", episodes=5, progress=False)["success"] <= 0.2
