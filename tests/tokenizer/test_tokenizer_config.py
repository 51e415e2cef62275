"""Presets and config validation."""

import pytest
import torch

from entl.tokenizer import cli
from entl.tokenizer.config import PRESETS, TokenizerConfig, preset
from entl.tokenizer.model import VQModel


def test_presets_have_the_promised_shapes():
    assert (PRESETS["quick"].resolution, PRESETS["quick"].grid, PRESETS["quick"].vocab_size) == (64, 4, 1024)
    assert (PRESETS["paper"].resolution, PRESETS["paper"].grid, PRESETS["paper"].vocab_size) == (256, 16, 16384)
    assert PRESETS["base"].resolution == 64
    assert set(cli.PRESET_NAMES) == set(PRESETS)


@pytest.mark.parametrize("kw, msg", [
    ({"grid": 3}, "multiple"),
    ({"grid": 8, "resolution": 48}, "power of two"),
    ({"channels": (16, 32)}, "channels needs 3"),
    ({"patch": 32}, "patch 32 must be a power of two dividing"),
    ({"quantizer": "rvq"}, "valid: vq, fsq"),
])
def test_bad_config_says_what_to_change(kw, msg):
    with pytest.raises(ValueError, match=msg):
        TokenizerConfig(**kw)


def test_unknown_preset_lists_valid_ones():
    with pytest.raises(ValueError, match="quick, mid, base, paper"):
        preset("huge")


def test_fsq_vocab_is_product_of_levels():
    assert TokenizerConfig(quantizer="fsq", fsq_levels=(8, 5, 5, 5)).vocab_size == 1000


def test_config_round_trips_through_dict():
    cfg = PRESETS["paper"]
    assert TokenizerConfig.from_dict(cfg.to_dict()) == cfg


def test_paper_preset_runs_a_forward_pass_on_cpu():
    torch.manual_seed(0)
    model = VQModel(PRESETS["paper"]).eval()
    with torch.no_grad():
        x = torch.rand(1, 3, 256, 256) * 2 - 1
        z = model.encoder(x)
        assert z.shape == (1, PRESETS["paper"].latent_dim, 16, 16)
        assert model.decoder(z).shape == (1, 3, 256, 256)
