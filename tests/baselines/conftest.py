"""Tiny data for the baselines: random-walk episodes with a few visible-object states and random
image tokens (the end-to-end tests use the shared ``tokenized`` fixture)."""

import pytest


@pytest.fixture(scope="session")
def token_data(tmp_path_factory, make_dataset):
    """A dataset with its image tokens given directly (no tokenizer)."""
    root, tokens = make_dataset(tmp_path_factory.mktemp("bl-data") / "train")
    return {"data": root, "tokens": tokens}
