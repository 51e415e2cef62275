"""Appearance randomization: recoloured textures and a drawn white light, on the same houses."""

import numpy as np
import pytest

import entl.envs.world  # noqa: F401  (imports MiniWorld headless and installs the texture loader)
from entl.envs.house import APPEARANCE_EXTRA, APPEARANCE_LIGHT, TEXTURES, generate_house, randomize_appearance
from entl.envs.textures import RECOLOURS, recolour, recolour_params, split_name


def test_recolouring_rotates_hue_and_scales_saturation_and_brightness():
    # a pure red pixel and a grey one, recoloured by each k: hand-checkable in HSV

    px = np.array([[[255, 0, 0, 255], [128, 128, 128, 7]]], np.uint8)
    for k in range(1, RECOLOURS + 1):
        hue, sat, val, tint = recolour_params(k)
        out = recolour(px, k)
        red = np.array([1.0, 0.0, 0.0])  # red, hue-shifted and scaled, then tinted channel by channel
        from skimage.color import hsv2rgb

        want = np.clip(hsv2rgb(np.array([[[hue % 1.0, min(1.0, sat), min(1.0, val)]]]))[0, 0] * tint, 0, 1)
        assert np.abs(out[0, 0, :3] / 255 - want).max() < 0.01, (k, red)
        grey = np.clip(128 / 255 * val * np.asarray(tint), 0, 1)  # grey: brightness, then the tint alone
        assert np.abs(out[0, 1, :3] / 255 - grey).max() < 0.01 and out[0, 1, 3] == 7  # alpha kept
    assert len({recolour_params(k) for k in range(1, RECOLOURS + 1)}) == RECOLOURS
    with pytest.raises(ValueError, match="outside"):
        recolour_params(0)
    assert split_name("brick_wall~3") == ("brick_wall", 3) and split_name("wood") == ("wood", 0)


def test_a_randomized_house_is_the_same_house_in_other_colours():
    for i in range(20):
        house = generate_house("train", i)
        r = randomize_appearance(house)
        assert r == randomize_appearance(generate_house("train", i))  # deterministic
        assert r.doors == house.doors and r.objects == house.objects and r.seed == house.seed
        for a, b in zip(house.rooms, r.rooms):
            assert (a.min_x, a.max_x, a.min_z, a.max_z) == (b.min_x, b.max_x, b.min_z, b.max_z)
            for t0, t1 in ((a.wall_tex, b.wall_tex), (a.floor_tex, b.floor_tex), (a.ceil_tex, b.ceil_tex)):
                base, k = split_name(t1)
                extras = set().union(*APPEARANCE_EXTRA.values())
                assert base in (t0, *extras) and 0 <= k <= RECOLOURS  # train's or an extra one, recoloured
        for key, (lo, hi) in APPEARANCE_LIGHT.items():
            assert lo <= r.light[key][0] <= hi and len(set(r.light[key])) == 1  # white light
    shift = set().union(*TEXTURES["shift"].values())
    names = {split_name(t)[0] for i in range(50) for room in randomize_appearance(generate_house("train", i)).rooms
             for t in (room.wall_tex, room.floor_tex, room.ceil_tex)}
    assert not names & shift


def test_recoloured_textures_render():
    from entl.envs.world import HouseWorld

    world, house = HouseWorld(64), generate_house("train", 4)
    world.load(house)
    plain = world.render_rgb()
    world.load(randomize_appearance(house))
    varied = world.render_rgb()
    assert plain.shape == varied.shape == (64, 64, 3)
    assert np.abs(plain.astype(int) - varied.astype(int)).mean() > 5
    world.load(house)  # and back: the plain textures are still MiniWorld's own
    again = world.render_rgb()
    assert np.array_equal(plain, again)


def test_an_env_with_randomized_appearance_runs_the_same_episode_in_other_colours():
    """PPO's train houses as a study's tours show them: the same episode, the randomized house."""
    from entl.baselines.ppo_env import make_ppo_env
    from entl.envs.tasks import make_env

    plain, varied = (make_env("pointnav", split="train", seed=7, randomize_appearance=r) for r in (False, True))
    try:
        obs0, _ = plain.reset()
        obs1, _ = varied.reset()
        assert plain.house == varied.house and np.array_equal(plain.start_pose, varied.start_pose)
        assert np.array_equal(obs0["goal"], obs1["goal"]) and plain.shortest_path_length == varied.shortest_path_length
        assert plain.world.spec == generate_house("train", plain.house)
        assert varied.world.spec == randomize_appearance(generate_house("train", plain.house))
        assert np.abs(obs0["rgb"].astype(int) - obs1["rgb"].astype(int)).mean() > 5
    finally:
        plain.close()
        varied.close()
    ppo = make_ppo_env("pointnav", "rgb", seed=7, randomize_appearance=True, monitor=False)
    try:
        assert ppo.unwrapped.randomize_appearance
    finally:
        ppo.close()
