"""Fixed evaluation trajectories: expert tours in held-out houses, seeded, generated on demand.

Localization and frame prediction are scored on the same kind of data the model learns from
(expert tours) but in ``val``/``shift`` houses, which training never sees. Trajectory ``i`` of
the set ``(split, seed)`` is always the same.
"""

from __future__ import annotations

import hashlib

import numpy as np


def trajectory_seed(kind: str, split: str, seed: int, index: int) -> int:
    """Seed of trajectory ``index`` of the set ``(kind, split, seed)``; a shift factor family
    draws its base family's trajectories."""
    from entl.envs.house import base_split

    digest = hashlib.sha256(f"entl-trajectory/{kind}/{base_split(split)}/{seed}/{index}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def expert_trajectories(kind: str, split: str, n: int, steps: int, seed: int = 0, noise: str = "none",
                        resolution: int = 64, world=None):
    """Yield ``n`` tours of exactly ``steps + 1`` frames as dicts of arrays (``rgb``, ``action``,
    ``pose``, ``house``): ``action[t]`` was taken after frame t, so the ``steps`` actions between
    the frames are ``action[:-1]`` (the last was taken after the last frame kept)."""
    from entl.envs.house import generate_house
    from entl.envs.tasks import HOUSE_POOL
    from entl.envs.world import HouseWorld
    from entl.expert.tour import run_tour

    world = world or HouseWorld(resolution)
    made, attempt = 0, 0
    while made < n:
        rng = np.random.default_rng(trajectory_seed(kind, split, seed, attempt))
        attempt += 1
        house = int(rng.integers(HOUSE_POOL[split]))
        world.load(generate_house(split, house))
        ep = run_tour(world, rng, noise, min_steps=steps + 1, max_steps=steps + 1)
        if ep is None or len(ep["action"]) < steps + 1:
            continue
        made += 1
        yield {"rgb": ep["rgb"][: steps + 1], "action": ep["action"][: steps + 1].astype(np.int64),
               "pose": ep["pose"][: steps + 1].astype(np.float64), "house": house}
