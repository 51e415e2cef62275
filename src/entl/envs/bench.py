"""``entl bench sim``: raw MiniWorld, our env, and collection throughput, measured in one run.

* ``raw_fps``: MiniWorld's own ``step`` with random moves/turns in one of our houses (render
  included) — the ceiling for anything built on it.
* ``env_fps``: PointNav env steps/s with random non-Stop actions (pose, visibility, geodesic).
* ``collect_fps``: one worker's collection frames/s: expert planning, visibility, recording and
  zstd storage of whole shards.
* ``collect_fps_2workers``: two spawned workers collecting concurrently, frames over the span
  from the first shard's start to the last shard's end (worker start-up excluded).
"""

from __future__ import annotations

import tempfile
import time

import numpy as np


def add_arguments(parser) -> None:
    parser.add_argument("--steps", type=int, default=1500, help="steps for the raw and env measurements")
    parser.add_argument("--shards", type=int, default=2, help="shards per worker for the collection measurements")
    parser.add_argument("--resolution", type=int, default=64)


def run(args) -> dict:
    from entl.data.collect import collect, collection_settings, make_shard
    from entl.envs.house import generate_house
    from entl.envs.tasks import make_env
    from entl.envs.world import HouseWorld, MiniWorldEnv

    res = args.resolution
    world = HouseWorld(res)
    world.load(generate_house("train", 7))
    rng = np.random.default_rng(0)
    moves = [MiniWorldEnv.Actions.turn_left, MiniWorldEnv.Actions.turn_right,
             MiniWorldEnv.Actions.move_forward, MiniWorldEnv.Actions.move_back]
    MiniWorldEnv.step(world, moves[0])  # warm-up
    t = time.perf_counter()
    for _ in range(args.steps):
        MiniWorldEnv.step(world, moves[int(rng.integers(4))])
    raw_fps = args.steps / (time.perf_counter() - t)

    env = make_env("pointnav", "train", seed=0, resolution=res)
    env.reset()
    t = time.perf_counter()
    for _ in range(args.steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(6)))
        if term or trunc:
            env.reset()
    env_fps = args.steps / (time.perf_counter() - t)

    with tempfile.TemporaryDirectory() as tmp:
        settings = collection_settings("train", res, "none", seed=123)
        frames, t = 0, time.perf_counter()
        for k in range(args.shards):
            frames += make_shard(tmp, settings, k, world=world)["frames"]
        collect_fps = frames / (time.perf_counter() - t)
    with tempfile.TemporaryDirectory() as tmp:
        m = collect(tmp, frames=10**9, workers=2, seed=456, progress=False, max_shards=2 * args.shards)
        span = max(s["started"] + s["seconds"] for s in m["shards"]) - min(s["started"] for s in m["shards"])
        collect_fps_2 = m["frames"] / span
    return {
        "resolution": res,
        "raw_fps": round(raw_fps, 1),
        "env_fps": round(env_fps, 1),
        "collect_fps": round(collect_fps, 1),
        "collect_ratio": round(collect_fps / raw_fps, 3),
        "collect_fps_2workers": round(collect_fps_2, 1),
        "scaling_2workers": round(collect_fps_2 / collect_fps, 3),
    }
