"""Shared fixtures: tiny synthetic datasets (no simulator) and a tiny trained tokenizer."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from entl.data import EpisodeBuffer, publish_shard
from entl.data.collect import FORMAT
from entl.tokenizer.config import TokenizerConfig

CATEGORIES = ["box", "ball", "key"]


def synthetic_episode(rng: np.random.Generator, length: int, res: int) -> np.ndarray:
    """A coloured rectangle sliding over a gradient background: consecutive frames are alike."""
    yy, xx = np.mgrid[0:res, 0:res] / res
    base = rng.uniform(0, 1, 3)
    bg = np.stack([base[0] * yy, base[1] * xx, base[2] * (1 - yy)], -1)
    colour = rng.uniform(0.3, 1, 3)
    size = rng.integers(res // 4, res // 2)
    y0, x0 = rng.integers(0, res - size, 2)
    vx = rng.choice([-2, -1, 1, 2])
    frames = []
    for t in range(length):
        f = bg.copy()
        x = int(x0 + vx * t) % (res - size)
        f[y0:y0 + size, x:x + size] = colour
        frames.append((f * 255).astype(np.uint8))
    return np.stack(frames)


def make_dataset(root: Path, *, episodes: int = 4, length: int = 20, res: int = 32, seed: int = 0,
                 split: str = "train", per_shard: int = 2) -> Path:
    """Write an ENTL dataset of synthetic episodes, shards via ``publish_shard``."""
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    entries, buf = [], EpisodeBuffer()
    for e in range(episodes):
        rgb = synthetic_episode(rng, length, res)
        buf.add_episode({"rgb": rgb, "action": np.zeros(length, np.int8), "expert_action": np.zeros(length, np.int8),
                         "pose": np.zeros((length, 4), np.float32),
                         "visible": np.zeros((length, len(CATEGORIES)), bool), "target": np.zeros(length, np.int16)},
                        scene_seed=seed * 1000 + e, episode_seed=e, target_order=[0])
        if len(buf.episode_ends) == per_shard or e == episodes - 1:
            entries.append(publish_shard(root, len(entries), buf, {"split": split}))
            buf = EpisodeBuffer()
    (root / "manifest.json").write_text(json.dumps({"shards": entries, "frames": episodes * length,
                                                    "episodes": episodes}))
    (root / "collection.json").write_text(json.dumps({"format": FORMAT, "split": split, "resolution": res,
                                                      "categories": CATEGORIES}))
    return root


# 32x32 -> 4x4 tokens, 64 codes: a few steps take well under a second.
TINY = TokenizerConfig(resolution=32, grid=4, patch=2, channels=(16, 16, 32), res_blocks=1, latent_dim=16,
                       codebook_size=64, codebook_dim=8, batch_size=8, steps=30, lr=3e-3, warmup=5)


@pytest.fixture
def tiny() -> TokenizerConfig:
    return TINY


@pytest.fixture
def make_ds():
    """``make_dataset`` as a fixture: test modules cannot import conftest under importlib mode."""
    return make_dataset


@pytest.fixture(autouse=True)
def _one_thread():
    # The suite shares two cores with other work; one thread keeps timings steady.
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("data") / "ds")


@pytest.fixture(scope="session")
def trained(tmp_path_factory, dataset) -> Path:
    """A tiny tokenizer trained 30 steps on ``dataset``; returns its file."""
    from entl.tokenizer.trainer import train

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("tok") / "tok.pt"
    train(dataset, out, TINY, seed=0, progress=False, log_every=1)
    return out


@pytest.fixture
def ds_copy(dataset, tmp_path):
    """A copy of ``dataset`` a test may write views into."""
    return shutil.copytree(dataset, tmp_path / "ds")


@pytest.fixture(scope="module")
def tok(trained):
    from entl.tokenizer.tokenizer import Tokenizer

    return Tokenizer.load(trained)
