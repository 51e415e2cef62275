"""Slow: the ``quick`` preset learns to reconstruct generated scenes (pytest -m expensive)."""

import pytest

from entl.tokenizer.config import preset
from entl.tokenizer.evaluation import evaluate
from entl.tokenizer.tokenizer import Tokenizer
from entl.tokenizer.trainer import train


@pytest.mark.expensive
def test_quick_preset_reconstructs_held_out_frames(tmp_path, make_ds):
    data = make_ds(tmp_path / "ds", episodes=12, length=40, res=64, per_shard=4)
    train(data, tmp_path / "tok.pt", preset("quick").with_overrides(steps=300), progress=False)
    result = evaluate(Tokenizer.load(tmp_path / "tok.pt"), data)  # the held-out last episode
    assert result["ssim"] > 0.6 and result["codebook_usage"] > 0.05
