"""House generator: determinism, disjoint families, texture pools, sizes, categories."""

import numpy as np

from entl.envs.house import CATEGORY_NAMES, TEXTURES, generate_house, split_seed


def test_same_seed_same_house_and_splits_differ():
    a, b = generate_house("train", 3), generate_house("train", 3)
    assert a == b
    assert generate_house("val", 3).seed != a.seed
    seeds = {s: {split_seed(s, i) for i in range(1000)} for s in ("train", "val", "shift", "dev")}
    for a, b in (("train", "val"), ("train", "shift"), ("train", "dev"), ("val", "dev"), ("shift", "dev")):
        assert not (seeds[a] & seeds[b]), (a, b)


def test_dev_houses_are_val_houses_of_their_own():
    """``dev`` draws from ``val``'s family (its sizes and textures), never ``val``'s houses."""
    dev, val = generate_house("dev", 7), generate_house("val", 7)
    assert dev != val
    tex = set().union(*TEXTURES["train"].values())
    rooms = [r for i in range(50) for r in generate_house("dev", i).rooms]
    assert {r.wall_tex for r in rooms} <= tex and {r.floor_tex for r in rooms} <= tex
    assert all(3.0 <= r.max_x - r.min_x <= 5.0 for r in rooms)  # val's room widths, not shift's


def test_room_counts_and_doors_connect_every_room():
    for i in range(40):
        h = generate_house("train", i)
        assert 2 <= len(h.rooms) <= 8
        # doors form a connected graph over rooms
        adj = {k: set() for k in range(len(h.rooms))}
        for d in h.doors:
            adj[d.a].add(d.b)
            adj[d.b].add(d.a)
        seen, stack = {0}, [0]
        while stack:
            for n in adj[stack.pop()] - seen:
                seen.add(n)
                stack.append(n)
        assert len(seen) == len(h.rooms)


def test_shift_textures_never_in_train():
    train = set().union(*TEXTURES["train"].values())
    shift_used = {t for i in range(30) for r in generate_house("shift", i).rooms
                  for t in (r.wall_tex, r.floor_tex, r.ceil_tex)}
    assert shift_used and not (shift_used & train)


def test_enough_categories_with_several_instances():
    assert len(CATEGORY_NAMES) >= 8
    counts = np.zeros(len(CATEGORY_NAMES), int)
    for i in range(30):
        for o in generate_house("train", i).objects:
            counts[o.category] += 1
    assert (counts >= 3).all()
