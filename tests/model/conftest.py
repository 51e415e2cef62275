import pytest
import torch

from entl.model import ENTL, ENTLConfig


def small_config(**kw) -> ENTLConfig:
    base = dict(n_spatial=2, n_temporal=2, n_head_layers=1, d_model=32, n_heads=4,
                image_tokens=4, vocab_size=32, num_categories=5, window=8)
    return ENTLConfig(**{**base, **kw})


def random_model(cfg: ENTLConfig, seed: int = 0) -> ENTL:
    """A model with every weight random (no zero-init), so any leak would show in the logits."""
    torch.manual_seed(seed)
    model = ENTL(cfg).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.normal_(0, 0.3)
    return model


@pytest.fixture
def make_model():
    return lambda **kw: random_model(small_config(**kw))
