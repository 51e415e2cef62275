"""Tiny datasets built on the fly: random walks with a few visible-object states and random tokens."""

import json

import numpy as np
import pytest

from entl.data import EpisodeBuffer, publish_shard

CATEGORIES = ["ball", "box", "key"]
S, VOCAB = 4, 16


def make_dataset(root, *, episodes=3, length=30, seed=0):
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    buf = EpisodeBuffer()
    for e in range(episodes):
        n = length + e
        action = rng.integers(0, 4, n).astype(np.int8)
        action[-1] = 6
        pose = np.zeros((n, 4), np.float32)
        pose[:, 0] = np.cumsum(rng.normal(0.2, 0.05, n)) + rng.uniform(-5, 5)
        pose[:, 1] = np.cumsum(rng.normal(0.0, 0.05, n))
        pose[:, 2] = np.cumsum(rng.choice([0, 30, -30], n)) % 360
        visible = rng.random((n, len(CATEGORIES))) < 0.05
        episode = {"rgb": np.zeros((n, 4, 4, 3), np.uint8), "action": action, "pose": pose,
                   "visible": visible, "target": np.zeros(n, np.int16)}
        buf.add_episode(episode, scene_seed=e, episode_seed=e, target_order=[0])
    entry = publish_shard(root, 0, buf, {"split": "train"})
    (root / "manifest.json").write_text(json.dumps({"shards": [entry], "frames": entry["frames"],
                                                    "episodes": entry["episodes"]}))
    (root / "collection.json").write_text(json.dumps({"categories": CATEGORIES, "resolution": 4}))
    tokens = rng.integers(0, VOCAB, (entry["frames"], 2, 2)).astype(np.int16)
    return root, tokens


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    train_dir, train_tokens = make_dataset(root / "train", seed=0)
    val_dir, val_tokens = make_dataset(root / "val", episodes=2, seed=1)
    np.save(root / "train_tokens.npy", train_tokens)
    np.save(root / "val_tokens.npy", val_tokens)
    return {"data": train_dir, "tokens": train_tokens, "val_data": val_dir, "val_tokens": val_tokens,
            "tokens_npy": root / "train_tokens.npy", "val_tokens_npy": root / "val_tokens.npy"}
