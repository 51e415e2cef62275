"""Shared fixtures: one MiniWorld world per test session (GL start-up costs seconds),
single-threaded torch (tests use tiny tensors; spinning threads on a shared machine cost 10x),
a builder of tiny synthetic datasets (random walks, a few visible-object states) and one such
dataset at 64x64 with an untrained tokenizer's view."""

import json

import numpy as np
import pytest

from entl.envs.house import CATEGORY_NAMES

CATEGORIES = list(CATEGORY_NAMES)  # as a collection records them: every category, seen or not


def _make_dataset(root, *, episodes=3, length=30, res=4, seed=0, vocab=16, perturb=0.2):
    """An ENTL dataset of ``episodes`` random walks (rgb noise at ``res``) and random (N, 2, 2)
    tokens. A ``perturb`` fraction of frames took another action than the expert's label."""
    from entl.data import EpisodeBuffer, publish_shard
    from entl.data.collect import FORMAT

    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    buf = EpisodeBuffer()
    for e in range(episodes):
        n = length + e
        expert = rng.integers(0, 4, n).astype(np.int8)
        expert[-1] = 6
        action = np.where(rng.random(n) < perturb, (expert + 1) % 4, expert).astype(np.int8)
        action[-1] = 6
        pose = np.zeros((n, 4), np.float32)
        pose[:, 0] = np.cumsum(rng.normal(0.2, 0.05, n)) + rng.uniform(-5, 5)
        pose[:, 1] = np.cumsum(rng.normal(0.0, 0.05, n))
        pose[:, 2] = np.cumsum(rng.choice([0, 30, -30], n)) % 360
        episode = {"rgb": rng.integers(0, 256, (n, res, res, 3), dtype=np.uint8), "action": action,
                   "expert_action": expert, "pose": pose,
                   "visible": rng.random((n, len(CATEGORIES))) < 0.05, "target": np.zeros(n, np.int16)}
        buf.add_episode(episode, scene_seed=e, episode_seed=e, target_order=[0])
    entry = publish_shard(root, 0, buf, {"split": "train"})
    (root / "manifest.json").write_text(json.dumps({"shards": [entry], "frames": entry["frames"],
                                                    "episodes": entry["episodes"]}))
    (root / "collection.json").write_text(json.dumps({"format": FORMAT, "categories": CATEGORIES,
                                                      "resolution": res}))
    tokens = rng.integers(0, vocab, (entry["frames"], 2, 2)).astype(np.int16)
    return root, tokens


@pytest.fixture(scope="session")
def make_dataset():
    """``make_dataset(root, episodes=, length=, res=, seed=)`` → (root, tokens (N, 2, 2))."""
    return _make_dataset


@pytest.fixture(scope="session")
def make_tokenized(make_dataset):
    """``make_tokenized(base, length=, seed=)``: a 2-episode 64x64 dataset in ``base/train``, an
    untrained (random-weight) FSQ tokenizer ``base/tok.pt`` and its tokenized view — the files
    `entl train`, `entl baseline train` and `entl eval` read, in about a second."""
    import torch

    from entl.tokenizer import Tokenizer
    from entl.tokenizer.config import TokenizerConfig
    from entl.tokenizer.model import VQModel
    from entl.tokenizer.view import write_view

    def make(base, length=24, seed=3):
        torch.set_num_threads(1)
        root, _ = make_dataset(base / "train", episodes=2, length=length, res=64, seed=seed)
        cfg = TokenizerConfig(resolution=64, grid=4, patch=4, channels=(8, 8, 8), latent_dim=8, quantizer="fsq",
                              fsq_levels=(4, 4))
        torch.manual_seed(0)
        Tokenizer(VQModel(cfg)).save(base / "tok.pt")
        write_view(root, Tokenizer.load(base / "tok.pt"))
        return {"data": root, "tokenizer": base / "tok.pt"}

    return make


@pytest.fixture(scope="session")
def tokenized(tmp_path_factory, make_tokenized):
    """One ``make_tokenized`` dataset for the whole session."""
    return make_tokenized(tmp_path_factory.mktemp("tok-data"))


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def world():
    from entl.envs.world import HouseWorld

    return HouseWorld(64)
