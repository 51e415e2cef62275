"""PointNav and ObjectNav envs: both checkers, seeding, registration, clear errors."""

import gymnasium as gym
import numpy as np
import pytest

import entl.envs  # noqa: F401  (registers the env ids)
from entl.envs import make_env
from entl.envs.world import ACTIONS

TASKS = ["pointnav", "objectnav"]


@pytest.fixture(scope="module", params=TASKS)
def env(request):
    e = make_env(request.param, split="val", seed=0)
    yield e
    e.close()


def test_paper_action_order():
    assert ACTIONS == ("MoveAhead", "MoveBack", "RotateLeft", "RotateRight", "LookUp", "LookDown", "Stop")


def test_gymnasium_checker(env):
    from gymnasium.utils.env_checker import check_env

    check_env(env, skip_render_check=True)


def test_sb3_checker(env):
    from stable_baselines3.common.env_checker import check_env

    check_env(env, warn=False)


def test_same_seed_same_first_frame_and_pose(env):
    obs1, info1 = env.reset(seed=123)
    obs2, info2 = env.reset(seed=123)
    np.testing.assert_array_equal(obs1["rgb"], obs2["rgb"])
    np.testing.assert_array_equal(info1["pose"], info2["pose"])
    obs3, info3 = env.reset(seed=124)
    assert not np.array_equal(info1["pose"], info3["pose"])


def test_info_fields_and_truncation(env):
    obs, info = env.reset(seed=5)
    assert obs["rgb"].shape == (64, 64, 3) and obs["rgb"].dtype == np.uint8
    assert set(info) >= {"pose", "visible", "geodesic_distance", "success"}
    assert info["pose"].shape == (4,) and info["visible"].dtype == bool
    assert info["geodesic_distance"] > 0
    # at most 500 steps: turning on the spot, the 500th truncates the episode, none before it
    for t in range(1, 501):
        _, _, terminated, truncated, info = env.step(2)
        assert not terminated and truncated == (t == 500) and not info["success"]


def test_pointnav_succeeds_on_stop_within_0_2_m_of_the_goal():
    from entl.envs.world import STOP

    env = make_env("pointnav", split="val", seed=0)
    for offset, success in ((0.19, True), (0.21, False), (0.0, True)):
        env.reset(seed=5)
        env.unwrapped.goal_xz = env.unwrapped.world.agent_xz() + np.array([offset * 0.6, offset * 0.8])
        _, _, terminated, _, info = env.step(STOP)
        assert terminated and info["success"] is success
    env.reset(seed=5)
    env.unwrapped.goal_xz = env.unwrapped.world.agent_xz()
    assert not env.step(2)[4]["success"]  # only a Stop succeeds, on the goal or not
    env.close()


def test_house_episodes_keeps_the_house_for_unseeded_resets_only():
    houses = lambda e, n: [e.reset()[1]["house"][1] for _ in range(n)]  # noqa: E731
    once = make_env("pointnav", split="train", seed=7)
    kept = make_env("pointnav", split="train", seed=7, house_episodes=3)
    try:
        h = houses(kept, 7)
        assert h[0] == h[1] == h[2] and h[3] == h[4] == h[5] and len({h[0], h[3], h[6]}) == 3
        starts = [kept.reset()[1]["pose"] for _ in range(2)]  # same house, new start each episode
        assert not np.array_equal(starts[0], starts[1])
        assert houses(once, 3)[0] == h[0] and len(set(houses(once, 3))) == 3  # default: a new house each
        # a seeded reset is a fixed episode, whatever came before it
        _, a = kept.reset(seed=42)
        _, b = once.reset(seed=42)
        assert a["house"] == b["house"] and np.array_equal(a["pose"], b["pose"])
    finally:
        kept.close()
        once.close()
    with pytest.raises(ValueError, match="house_episodes"):
        make_env("pointnav", house_episodes=0)


def test_stochastic_moves_differ_from_nominal(capfd):
    e = make_env("pointnav", split="val", seed=0, noise="stochastic")
    assert "Falling back" not in capfd.readouterr().out  # MiniWorld's multisampling notice stays out of logs
    e.reset(seed=9)
    start = e.unwrapped.world.pose().copy()
    e.step(2)  # RotateLeft
    turned = (e.unwrapped.world.pose()[2] - start[2]) % 360
    assert 20 < turned < 40 and abs(turned - 30) > 1e-6
    e.close()


def test_registered_ids():
    e = gym.make("entl/PointNav-v0", split="val")
    obs, info = e.reset(seed=0)
    assert obs["goal"].shape == (2,)
    e.close()


@pytest.mark.parametrize("kwargs,word", [({"task": "flynav"}, "pointnav"), ({"task": "pointnav", "split": "test"}, "shift"),
                                         ({"task": "pointnav", "noise": "wild"}, "stochastic")])
def test_unknown_values_list_the_valid_ones(kwargs, word):
    with pytest.raises(ValueError, match=word):
        make_env(**kwargs)


def test_missing_gl_names_debian_packages(monkeypatch):
    import importlib

    from entl.envs import render
    from entl.errors import EntlError

    def fail(name):
        raise OSError("libEGL.so.1: cannot open shared object file")

    monkeypatch.setattr(importlib, "import_module", fail)
    with pytest.raises(EntlError, match="libegl1 libgl1-mesa-dri"):
        render.import_miniworld()


def test_a_key_blocks_where_its_body_is_not_round_it():
    from entl.envs.house import CATEGORY_NAMES, generate_house
    from entl.envs.world import AGENT_RADIUS, HouseWorld

    world = HouseWorld(64)
    key = CATEGORY_NAMES.index("key")
    for house in range(50):
        world.load(generate_house("val", house))
        keys = [o for o in world.objects if o.category == key]
        if keys:
            break
    k = keys[0]
    (_, _), (hx, hz) = k.footprint
    assert hx < 0.1 < 0.4 < hz < k.radius  # a bar: 0.14 m × 0.85 m, inside a 0.43 m circle
    c, s = np.cos(k.dir), np.sin(k.dir)
    across, along = np.array([c, -s]), np.array([s, c])  # the key's short and long axes (x, z)

    def blocked(offset):
        xz = np.array([k.pos[0], k.pos[2]]) + offset
        return world.intersect(world.agent, np.array([xz[0], 0.0, xz[1]]), AGENT_RADIUS) is k

    # beside its long side the agent's body (0.2 m) meets the key at hx + 0.2 from the centre,
    # well inside the circle (0.63 m) that MiniWorld would test
    assert blocked(across * (hx + AGENT_RADIUS - 0.02)) and not blocked(across * (hx + AGENT_RADIUS + 0.02))
    assert blocked(along * (hz + AGENT_RADIUS - 0.02)) and not blocked(along * (hz + AGENT_RADIUS + 0.02))
    # the grid agrees, with its margin: free beside the long side, at a distance the circle covered
    beside = np.array([k.pos[0], k.pos[2]]) + across * (hx + AGENT_RADIUS + 0.2)
    assert world.occupancy.is_free(beside) and np.linalg.norm(beside - [k.pos[0], k.pos[2]]) < k.radius + AGENT_RADIUS
    world.close()


def test_a_seeded_first_reset_replaces_the_constructors_seed():
    """make_env(seed=0), reset(seed=5), reset(): the second episode continues seed 5's stream, not
    a restart at seed 0 (what an SB3 VecEnv.seed would otherwise get: a repeated episode)."""
    fresh = make_env("pointnav", split="val", seed=0)
    _, first = fresh.reset()
    e = make_env("pointnav", split="val", seed=0)
    e.reset(seed=5)
    _, second = e.reset()
    assert not np.array_equal(second["pose"], first["pose"])
    fresh.close()
    e.close()


def test_close_closes_the_hidden_render_window_and_others_still_render():
    ref = make_env("pointnav", split="val", seed=0)
    ref.reset(seed=5)
    expected = ref.step(2)[0]["rgb"]
    ref.close()
    a, b = make_env("pointnav", split="val", seed=0), make_env("pointnav", split="val", seed=0)
    b.reset(seed=5)
    first, _ = a.reset(seed=4)  # a's walls are now the ones in the shared display list
    window = a.world.shadow_window
    a.close()
    a.close()  # twice is harmless
    assert a.world.shadow_window is None and window.context is None
    with pytest.raises(RuntimeError, match="closed.*make a new one"):
        a.world.render_obs()
    # the other env renders its own house, with its own GL context, after its owner closed
    assert np.array_equal(b.step(2)[0]["rgb"], expected)
    again, _ = b.reset(seed=4)
    assert np.array_equal(first["rgb"], again["rgb"])
    b.close()


def test_envs_side_by_side_render_their_own_houses():
    """MiniWorld draws every world's walls from one GL display list per process: two envs stepped
    in turn (a gymnasium SyncVectorEnv does this) each render their own house, as they do alone."""
    def frames(env, seed):
        obs, _ = env.reset(seed=seed)
        out = [obs["rgb"]]
        for a in (2, 0, 2):
            out.append(env.step(a)[0]["rgb"])
        return out

    alone = []
    for seed in (1, 2):
        env = make_env("pointnav", split="val")
        alone.append(frames(env, seed))
        env.close()
    vec = gym.vector.SyncVectorEnv([lambda: make_env("pointnav", split="val")] * 2)
    obs, _ = vec.reset(seed=[1, 2])
    together = [obs["rgb"]]
    for a in (2, 0, 2):
        together.append(vec.step(np.array([a, a]))[0]["rgb"])
    assert not np.array_equal(alone[0][0], alone[1][0])  # two houses
    for k in range(2):
        assert all(np.array_equal(t[k], f) for t, f in zip(together, alone[k]))
    vec.close()
