"""Tiny data for the baselines: random-walk episodes with a few visible-object states, random
image tokens, and (for the end-to-end test) 64x64 frames with an untrained FSQ tokenizer's view."""

import pytest
import torch

@pytest.fixture(scope="session")
def token_data(tmp_path_factory, make_dataset):
    """A dataset with its image tokens given directly (no tokenizer)."""
    root, tokens = make_dataset(tmp_path_factory.mktemp("bl-data") / "train")
    return {"data": root, "tokens": tokens}


@pytest.fixture(scope="session")
def tokenized(tmp_path_factory, make_dataset):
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
