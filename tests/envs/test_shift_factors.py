"""Shift factor families: one of ``shift``'s changes at a time, on the houses and episodes of a base family."""

import numpy as np
import pytest

from entl.envs import make_env
from entl.envs.house import SHIFT_FACTORS, TEXTURES, generate_house, split_seed
from entl.envs.tasks import episode_seed
from entl.eval.trajectories import trajectory_seed

ROOMS = ("min_x", "max_x", "min_z", "max_z")


def textures(house):
    return {(r.wall_tex, r.floor_tex, r.ceil_tex) for r in house.rooms}


def pool(split):
    t = TEXTURES[split]
    return {(w, f, c) for w in t["wall"] for f in t["floor"] for c in t["ceil"]}


@pytest.mark.parametrize("factor", sorted(SHIFT_FACTORS))
def test_a_factor_keeps_its_base_houses(factor):
    base_name, changed = SHIFT_FACTORS[factor]
    for i in range(30):
        base, house = generate_house(base_name, i), generate_house(factor, i)
        assert [[getattr(r, k) for k in ROOMS] for r in house.rooms] == [[getattr(r, k) for k in ROOMS] for r in base.rooms]
        assert house.doors == base.doors and house.objects == base.objects
        assert house.split == factor and house == generate_house(factor, i)  # deterministic
        if changed == "textures":    # val's houses and light, shift's textures
            assert textures(house) <= pool("shift") and house.light == base.light
        elif changed == "light":     # val's houses and textures, shift's kind of light
            assert textures(house) == textures(base) and house.light != base.light
            assert all(0.5 <= v <= 0.9 for v in house.light["light_color"])
            assert all(0.25 <= v <= 0.4 for v in house.light["light_ambient"])
        else:                        # shift's houses, train's textures and light
            assert textures(house) <= pool("train") and textures(base) <= pool("shift")
            assert house.light == generate_house("train", i).light != base.light


def test_factor_families_have_seed_streams_of_their_own():
    seeds = {s: {split_seed(s, i) for i in range(500)} for s in ("train", "val", "shift", "dev", *SHIFT_FACTORS)}
    names = sorted(seeds)
    assert all(not (seeds[a] & seeds[b]) for a in names for b in names if a < b)


def test_factor_families_draw_their_base_family_episodes():
    for factor, (base, _) in SHIFT_FACTORS.items():
        assert episode_seed(factor, 0, 5) == episode_seed(base, 0, 5) != episode_seed(base, 1, 5)
        assert trajectory_seed("frames", factor, 0, 5) == trajectory_seed("frames", base, 0, 5)
    assert episode_seed("val", 0, 5) != episode_seed("shift", 0, 5)


def test_an_episode_is_its_base_episode_with_other_pixels():
    val, tex = make_env("pointnav", split="val"), make_env("pointnav", split="shift-textures")
    try:
        s = episode_seed("val", 0, 2)
        obs_v, info_v = val.reset(seed=s)
        obs_t, info_t = tex.reset(seed=episode_seed("shift-textures", 0, 2))
        assert val.unwrapped.house == tex.unwrapped.house
        np.testing.assert_array_equal(obs_v["goal"], obs_t["goal"])
        np.testing.assert_array_equal(info_v["pose"], info_t["pose"])
        assert info_v["geodesic_distance"] == info_t["geodesic_distance"]
        assert np.abs(obs_v["rgb"].astype(int) - obs_t["rgb"].astype(int)).mean() > 10  # other walls and floors
    finally:
        val.close()
        tex.close()


def test_an_unknown_family_lists_the_factors():
    with pytest.raises(ValueError, match="shift-layout"):
        make_env("pointnav", split="shift-colour")
