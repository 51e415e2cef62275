"""``entl bench sim``: raw MiniWorld, our env, and collection throughput, measured in one run.

* ``raw_fps``: MiniWorld's own ``step`` with random moves/turns (render included), in the same
  houses the collection measurement tours — the ceiling for anything built on it. Rendering
  cost grows with a house's rooms and objects, so both run over the same houses, after one
  warm-up collection of them (textures and meshes load once per process).
* ``env_fps``: PointNav env steps/s with random non-Stop actions (pose, visibility, geodesic),
  the house builds of its episode resets (one every 500 steps, at the step limit) included.
* ``collect_fps``: one worker's collection frames/s: expert planning, visibility, recording and
  zstd storage of whole shards.
* ``collect_ratio``: ``collect_fps`` / ``raw_fps`` (what expert, recording and storage leave of
  MiniWorld's own rate).
* ``collect_fps_2workers``: two spawned workers collecting the same shards concurrently, frames
  over the span from the first shard's start to the last shard's end (process start-up
  excluded, first texture loads included; each shard's end taken before its zstd write, so
  the span leaves out the last shard's storage, a percent or two).
* ``first_env_s``: a fresh Python process's first env, ready after its first reset: imports,
  the GL context and the first house's textures and meshes, paid by every ``entl eval`` and
  every collection worker.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time

import numpy as np

from entl.errors import positive_int


def add_arguments(parser) -> None:
    parser.add_argument("--steps", type=positive_int, default=1500, help="steps for the raw and env measurements")
    parser.add_argument("--shards", type=positive_int, default=4,
                        help="shards for the collection measurements (one worker, then two)")
    parser.add_argument("--resolution", type=positive_int, default=64)


def run(args) -> dict:
    from entl.data.collect import collect, collection_settings, make_shard
    from entl.envs.tasks import make_env
    from entl.envs.world import HouseWorld, MiniWorldEnv

    res = args.resolution
    settings = collection_settings("train", res, "none", seed=123)
    world = HouseWorld(res)
    houses = []
    with tempfile.TemporaryDirectory() as tmp:
        # warm-up: the shards once (first loads of textures and meshes), noting the houses they toured;
        # a house with nothing to tour is skipped by the collection, so its houses are read, not derived
        for k in range(args.shards):
            make_shard(tmp, settings, k, world=world, on_episode=lambda n: houses.append(world.spec))
    rng = np.random.default_rng(0)
    moves = [MiniWorldEnv.Actions.turn_left, MiniWorldEnv.Actions.turn_right,
             MiniWorldEnv.Actions.move_forward, MiniWorldEnv.Actions.move_back]
    per_house = max(1, args.steps // len(houses))
    elapsed = 0.0
    for h in houses:
        world.load(h)
        t = time.perf_counter()
        for _ in range(per_house):
            MiniWorldEnv.step(world, moves[int(rng.integers(4))])
        elapsed += time.perf_counter() - t
    raw_fps = per_house * len(houses) / elapsed

    env = make_env("pointnav", "train", seed=0, resolution=res)
    env.reset()
    t = time.perf_counter()
    for _ in range(args.steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(6)))
        if term or trunc:
            env.reset()
    env_fps = args.steps / (time.perf_counter() - t)

    with tempfile.TemporaryDirectory() as tmp:
        frames, t = 0, time.perf_counter()
        for k in range(args.shards):
            frames += make_shard(tmp, settings, k, world=world)["frames"]
        collect_fps = frames / (time.perf_counter() - t)
    with tempfile.TemporaryDirectory() as tmp:
        # the same shards (same houses) again, on two workers; their first loads are included
        m = collect(tmp, frames=10**9, workers=2, seed=123, progress=False, max_shards=args.shards, resolution=res)
        span = max(s["started"] + s["seconds"] for s in m["shards"]) - min(s["started"] for s in m["shards"])
        collect_fps_2 = m["frames"] / span
    return {
        "resolution": res,
        "first_env_s": round(first_env_seconds(res), 2),
        "raw_fps": round(raw_fps, 1),
        "env_fps": round(env_fps, 1),
        "collect_fps": round(collect_fps, 1),
        "collect_ratio": round(collect_fps / raw_fps, 3),
        "collect_fps_2workers": round(collect_fps_2, 1),
        "scaling_2workers": round(collect_fps_2 / collect_fps, 3),
    }


_FIRST_ENV = """
import sys, time
t = time.perf_counter()
from entl.envs.tasks import make_env
make_env("pointnav", "val", seed=0, resolution=int(sys.argv[1])).reset()
print(time.perf_counter() - t)
"""


def first_env_seconds(resolution: int = 64) -> float:
    """Seconds from a fresh interpreter to its first env's first observation."""
    out = subprocess.run([sys.executable, "-c", _FIRST_ENV, str(resolution)], check=True, capture_output=True,
                         text=True).stdout
    return float(out.strip().splitlines()[-1])
