"""Tiny datasets built on the fly: random walks with a few visible-object states and random tokens."""

import numpy as np
import pytest


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory, make_dataset):
    root = tmp_path_factory.mktemp("data")
    train_dir, train_tokens = make_dataset(root / "train", seed=0)
    val_dir, val_tokens = make_dataset(root / "val", episodes=2, seed=1)
    np.save(root / "train_tokens.npy", train_tokens)
    np.save(root / "val_tokens.npy", val_tokens)
    return {"data": train_dir, "tokens": train_tokens, "val_data": val_dir, "val_tokens": val_tokens,
            "tokens_npy": root / "train_tokens.npy", "val_tokens_npy": root / "val_tokens.npy"}
