"""The PPO baseline: shaped reward, policy observation, `entl baseline train --kind ppo` → RUN/
config.json + last.zip → `make_agent` / `entl eval` in a real env, and its one-line errors."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from entl.baselines.ppo_env import DEPTH_MAX, GeodesicReward, PolicyObservation, depth_to_uint8, policy_observation
from entl.cli import main
from entl.errors import EntlError
from entl.eval.agents import make_agent


class ScriptedEnv(gym.Env):
    """Geodesic distances and success flags given in advance: one per reset/step."""

    observation_space = spaces.Discrete(1)
    action_space = spaces.Discrete(7)

    def __init__(self, distances, successes):
        self.distances, self.successes = list(distances), list(successes)

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return 0, {"geodesic_distance": self.distances[0], "success": False}

    def step(self, action):
        self.t += 1
        done = self.t == len(self.distances) - 1
        return 0, 123.0, done, False, {"geodesic_distance": self.distances[self.t], "success": self.successes[self.t]}


def test_reward_is_geodesic_progress_minus_time_plus_success_bonus():
    env = GeodesicReward(ScriptedEnv([5.0, 4.75, 4.75, math.inf, 4.5, 0.1],
                                     [False, False, False, False, False, True]))
    env.reset()
    rewards = [env.step(0)[1] for _ in range(5)]
    # 0.25 closer; no progress; off the grid (no progress term); back on it; success
    expected = [0.25 - 0.01, -0.01, -0.01, -0.01, 4.4 - 0.01 + 2.5]
    assert rewards == pytest.approx(expected)
    env = GeodesicReward(ScriptedEnv([2.0, 1.0], [False, True]), success_bonus=10.0, time_penalty=0.5)
    env.reset()
    assert env.step(0)[1] == pytest.approx(1.0 - 0.5 + 10.0)


@pytest.fixture(scope="module")
def real_env():
    from entl.envs.tasks import make_env

    envs = {}

    def get(task):
        if task not in envs:
            envs[task] = make_env(task, split="train", seed=0)
        return envs[task]

    yield get
    for e in envs.values():
        e.close()


def test_reward_on_a_real_step_and_a_real_success(real_env):
    from entl.envs.world import MOVE_AHEAD, STOP

    env = GeodesicReward(real_env("pointnav"))
    _, info = env.reset(seed=7)
    d0 = info["geodesic_distance"]
    _, reward, _, _, info = env.step(MOVE_AHEAD)
    assert reward == pytest.approx(d0 - info["geodesic_distance"] - 0.01)
    before = info["geodesic_distance"]
    base = env.unwrapped
    base.world.set_agent(base.goal_xz[0], base.goal_xz[1], 0.0)  # stand on the goal, then Stop
    _, reward, terminated, _, info = env.step(STOP)
    assert terminated and info["success"]
    assert reward == pytest.approx(before - info["geodesic_distance"] - 0.01 + 2.5)


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")  # the wrappers are the point
@pytest.mark.parametrize("task,obs_kind", [("pointnav", "rgb"), ("objectnav", "rgbd")])
def test_wrapped_env_passes_gymnasium_and_sb3_checkers(real_env, task, obs_kind):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = PolicyObservation(GeodesicReward(real_env(task)), obs_kind)
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)
    obs, _ = env.reset(seed=3)
    assert obs["image"].shape == (64, 64, 4 if obs_kind == "rgbd" else 3) and obs["image"].dtype == np.uint8
    if task == "objectnav":  # the category as a one-hot
        assert obs["goal"].sum() == 1.0 and obs["goal"][env.unwrapped.goal_category] == 1.0


def test_depth_channel_is_the_frame_just_rendered(real_env):
    env = PolicyObservation(GeodesicReward(real_env("pointnav")), "rgbd")
    env.reset(seed=5)
    for action in (2, 0, 0):
        obs, *_ = env.step(action)
    world = env.unwrapped.world
    np.testing.assert_array_equal(obs["image"][..., :3], world.render_rgb())
    depth = world.render_depth()  # a fresh render at the same pose
    np.testing.assert_array_equal(obs["image"][..., 3:], depth_to_uint8(depth))
    assert 0 < depth.min() < DEPTH_MAX  # walls within range, not an empty buffer
    assert depth_to_uint8(np.array([[0.0, DEPTH_MAX / 2, 3 * DEPTH_MAX]])).ravel().tolist() == [0, 128, 255]


def test_policy_observation_goal_vectors():
    rgb = np.zeros((64, 64, 3), np.uint8)
    o = policy_observation({"rgb": rgb, "goal": np.array([1.5, -2.0], np.float32)}, "pointnav")
    assert o["goal"].tolist() == [1.5, -2.0] and o["image"].shape == (64, 64, 3)
    o = policy_observation({"rgb": rgb, "goal": 3}, "objectnav", depth=np.ones((64, 64, 1), np.float32))
    assert o["goal"].argmax() == 3 and o["goal"].sum() == 1 and o["image"].shape == (64, 64, 4)


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("ppo") / "run"
    rc = main(["baseline", "train", "--kind", "ppo", "--task", "pointnav", "--frames", "64", "--envs", "2",
               "--n-steps", "16", "--seed", "3", "--threads", "1", "--out", str(run), "--quiet"])
    assert rc == 0
    torch.set_num_threads(1)
    return run


def test_tiny_training_writes_config_model_and_metrics(ppo_run):
    config = json.loads((ppo_run / "config.json").read_text())
    assert {k: config[k] for k in ("kind", "task", "obs", "frames", "seed")} == {
        "kind": "ppo", "task": "pointnav", "obs": "rgb", "frames": 64, "seed": 3}
    assert config["ppo"]["n_steps"] == 16 and config["ppo"]["batch_size"] == 16  # 16 × 2 envs / 2 minibatches
    assert config["observation"] == {"image": [64, 64, 3], "goal": [2]}
    assert config["train"]["house_episodes"] == 8  # the default, recorded
    assert (ppo_run / "last.zip").is_file() and not (ppo_run / "last.zip.tmp").exists()
    lines = [json.loads(ln) for ln in (ppo_run / "metrics.jsonl").read_text().splitlines()]
    assert [m["frames"] for m in lines] == [32, 64]
    assert all("frames_per_s" in m and "success_rate" in m and "value_loss" in m for m in lines)


def test_make_agent_plays_a_real_episode_deterministically(ppo_run):
    from entl.baselines.ppo import PPOAgent
    from entl.envs.tasks import episode_seed, make_env

    agent = make_agent(str(ppo_run), "pointnav", seed=0, pose_sensor="none", temperature=0.0, tokenizer=None)
    assert isinstance(agent, PPOAgent) and agent.name == "ppo:run"
    env = make_env("pointnav", split="val", seed=None)
    try:
        obs, info = env.reset(seed=episode_seed("val", 0, 0))
        agent.reset(env, obs, info)
        for _ in range(3):
            a = agent.act(obs, info)
            expected, _ = agent.policy.predict(policy_observation(obs, "pointnav"), deterministic=True)
            assert a == int(expected) and agent.act(obs, info) == a
            obs, _, terminated, _, info = env.step(a)
            if terminated:
                break
    finally:
        env.close()


def test_wrong_task_and_options_are_one_line_errors(ppo_run, tmp_path, capsys):
    with pytest.raises(EntlError, match="for pointnav, not objectnav"):
        make_agent(str(ppo_run), "objectnav")
    assert main(["eval", "--agent", str(ppo_run), "--task", "objectnav", "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--task pointnav" in err[0]
    with pytest.raises(ValueError, match="no pose input"):
        make_agent(str(ppo_run), "pointnav", pose_sensor="gt")
    train = ["baseline", "train", "--out", str(tmp_path / "x"), "--quiet"]
    for args, needle in [(["--kind", "ppo", "--data", "d"], "reads no dataset"),
                         (["--kind", "il-lstm"], "--data"),
                         (["--kind", "il-lstm", "--data", "d", "--frames", "9"], "--frames is for --kind ppo"),
                         (["--kind", "il-lstm", "--data", "d", "--house-episodes", "2"], "is for --kind ppo"),
                         (["--kind", "ppo", "--house-episodes", "0"], "--house-episodes must be ≥ 1"),
                         (["--kind", "ppo", "--envs", "3", "--n-steps", "5"], "minibatches"),
                         (["--kind", "ppo", "--out", str(ppo_run)], "--resume"),
                         (["--kind", "ppo", "--out", str(ppo_run), "--randomize-appearance", "--resume"],
                          "trained with --randomize-appearance False")]:
        assert main(train + args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], (args, err)
    assert not (tmp_path / "x").exists()


@pytest.mark.expensive
def test_rgbd_resume_and_eval(tmp_path, capsys):
    run = tmp_path / "rgbd"
    args = ["baseline", "train", "--kind", "ppo", "--task", "objectnav", "--obs", "rgbd", "--envs", "2",
            "--n-steps", "16", "--threads", "1", "--out", str(run), "--quiet", "--save-every", "32"]
    assert main(args + ["--frames", "64"]) == 0
    assert main(args + ["--frames", "128", "--resume"]) == 0
    assert [json.loads(ln)["frames"] for ln in (run / "metrics.jsonl").read_text().splitlines()] == [32, 64, 96, 128]
    # the resumed run's RNG and envs restart at frame 64: its config says so
    assert [r["start_frame"] for r in json.loads((run / "config.json").read_text())["resumes"]] == [64]
    capsys.readouterr()
    assert main(["eval", "--agent", str(run), "--task", "objectnav", "--episodes", "1", "--quiet"]) == 0
    assert "ppo:rgbd" in capsys.readouterr().out


def test_lstm_policy_trains_resumes_and_carries_its_state_between_steps(tmp_path, capsys):
    from entl.baselines.ppo import PPOAgent
    from entl.envs.tasks import episode_seed, make_env

    run = tmp_path / "lstm"
    args = ["baseline", "train", "--kind", "ppo", "--policy", "lstm", "--envs", "2", "--n-steps", "16",
            "--threads", "1", "--out", str(run), "--quiet", "--save-every", "32"]
    assert main(args + ["--frames", "32"]) == 0
    assert main(args + ["--frames", "64", "--resume"]) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["policy"] == "MultiInputLstmPolicy" and config["train"]["policy"] == "lstm" and config["sb3_contrib"]
    assert [r["start_frame"] for r in config["resumes"]] == [32]  # where its RNG and envs were reseeded
    assert [json.loads(ln)["frames"] for ln in (run / "metrics.jsonl").read_text().splitlines()] == [32, 64]
    capsys.readouterr()
    assert main(args[:4] + ["--policy", "cnn", "--out", str(run), "--frames", "96", "--resume", "--quiet"]) == 2
    assert "--policy lstm" in capsys.readouterr().err

    agent = make_agent(str(run), "pointnav", seed=0, temperature=0.0)
    assert isinstance(agent, PPOAgent) and agent.recurrent
    env = make_env("pointnav", split="val", seed=None)

    def play():
        obs, info = env.reset(seed=episode_seed("val", 0, 0))
        agent.reset(env, obs, info)
        state, start, actions = None, True, []
        for _ in range(4):
            a = agent.act(obs, info)
            expected, state = agent.policy.predict(policy_observation(obs, "pointnav"), state=state,
                                                   episode_start=np.array([start]), deterministic=True)
            start = False
            assert a == int(expected)
            for mine, theirs in zip(agent._state, state):  # the state SB3-contrib carries, step by step
                assert np.allclose(mine.numpy(), theirs, atol=1e-6)
            actions.append(a)
            obs, _, terminated, _, info = env.step(a)
            if terminated:
                break
        return actions

    try:
        assert play() == play()  # reset() starts the state afresh: the same episode plays the same
    finally:
        env.close()
