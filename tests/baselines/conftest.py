"""Tiny data for the baselines: random-walk episodes with a few visible-object states, random
image tokens, and (for the end-to-end test) 64x64 frames with an untrained FSQ tokenizer's view."""

import json

import numpy as np
import pytest
import torch

from entl.data import EpisodeBuffer, publish_shard

CATEGORIES = ["ball", "box", "key"]
S, VOCAB = 4, 16


def make_dataset(root, *, episodes=3, length=30, res=4, seed=0):
    """An ENTL dataset of ``episodes`` random walks (rgb noise at ``res``) and random (N, 2, 2) tokens."""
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
        episode = {"rgb": rng.integers(0, 256, (n, res, res, 3), dtype=np.uint8), "action": action, "pose": pose,
                   "visible": rng.random((n, len(CATEGORIES))) < 0.05, "target": np.zeros(n, np.int16)}
        buf.add_episode(episode, scene_seed=e, episode_seed=e, target_order=[0])
    entry = publish_shard(root, 0, buf, {"split": "train"})
    (root / "manifest.json").write_text(json.dumps({"shards": [entry], "frames": entry["frames"],
                                                    "episodes": entry["episodes"]}))
    (root / "collection.json").write_text(json.dumps({"categories": CATEGORIES, "resolution": res}))
    tokens = rng.integers(0, VOCAB, (entry["frames"], 2, 2)).astype(np.int16)
    return root, tokens


@pytest.fixture(scope="session")
def token_data(tmp_path_factory):
    """A dataset with its image tokens given directly (no tokenizer)."""
    root, tokens = make_dataset(tmp_path_factory.mktemp("bl-data") / "train")
    return {"data": root, "tokens": tokens}


@pytest.fixture(scope="session")
def tokenized(tmp_path_factory):
    """A 64x64 dataset, an untrained (random-weight) FSQ tokenizer file and its tokenized view:
    the files `entl baseline train` and `entl eval` read, in about a second."""
    from entl.tokenizer import Tokenizer
    from entl.tokenizer.config import TokenizerConfig
    from entl.tokenizer.model import VQModel
    from entl.tokenizer.view import write_view

    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("bl-tok")
    root, _ = make_dataset(base / "train", episodes=2, length=24, res=64, seed=3)
    cfg = TokenizerConfig(resolution=64, grid=4, patch=4, channels=(8, 8, 8), latent_dim=8, quantizer="fsq",
                          fsq_levels=(4, 4))
    torch.manual_seed(0)
    tok = Tokenizer(VQModel(cfg))
    tok.save(base / "tok.pt")
    write_view(root, Tokenizer.load(base / "tok.pt"))
    return {"data": root, "tokenizer": base / "tok.pt"}
