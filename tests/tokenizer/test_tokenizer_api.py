"""``Tokenizer``: encode/decode shapes and dtypes, determinism, hash, bad input."""

import numpy as np
import pytest
import torch

from entl.data import Dataset
from entl.tokenizer.tokenizer import Tokenizer


@pytest.fixture(scope="module")
def frames(dataset):
    return Dataset(dataset).rgb(0, 12)


def test_round_trip_keeps_shapes_and_dtypes(tok, frames):
    tokens = tok.encode(frames)
    assert tokens.dtype == torch.int64 and tokens.shape == (12, 4, 4)
    assert 0 <= int(tokens.min()) and int(tokens.max()) < tok.vocab_size
    recon = tok.decode(tokens)
    assert isinstance(recon, np.ndarray) and recon.dtype == np.uint8 and recon.shape == frames.shape
    assert tok.grid == (4, 4) and tok.resolution == 32 and tok.vocab_size == 64


def test_encode_is_deterministic_and_batch_independent(tok, frames):
    a = tok.encode(frames)
    assert torch.equal(a, tok.encode(frames))
    assert torch.equal(a, tok.encode(torch.from_numpy(frames), batch_size=5))


def test_channels_last_inference_gives_the_tokens_of_the_plain_layout(tok, frames):
    """The tokenizer infers in the frames' own NHWC layout (faster on CPU); tokens, single frames
    (the agent's) or a batch (a view's), are those of the plain layout, and the hash does not change."""
    conv = next(m for m in tok.model.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    fast, h = tok.encode(frames), tok.hash
    singles = torch.cat([tok.encode(frames[i:i + 1]) for i in range(len(frames))])
    tok.model.to(memory_format=torch.contiguous_format)
    tok._hash = None
    try:
        assert torch.equal(fast, tok.encode(frames)) and torch.equal(singles, fast)
        assert tok.hash == h
    finally:
        tok.model.to(memory_format=torch.channels_last)


def test_hash_is_stable_across_save_and_load(tok, tmp_path):
    tok.save(tmp_path / "copy.pt")
    again = Tokenizer.load(tmp_path / "copy.pt")
    assert again.hash == tok.hash and len(tok.hash) == 64
    assert not (tmp_path / "copy.pt.tmp").exists()
    from entl.model.config import tokenizer_overrides

    assert Tokenizer.read_config(tmp_path / "copy.pt") == tok.cfg  # without building the model
    assert tokenizer_overrides(tmp_path / "copy.pt") == {"image_tokens": tok.grid[0] * tok.grid[1],
                                                        "vocab_size": tok.vocab_size}


def test_hash_changes_with_the_weights(tok, tmp_path):
    tok.save(tmp_path / "t.pt")
    other = Tokenizer.load(tmp_path / "t.pt")
    with torch.no_grad():
        next(other.model.decoder.parameters()).add_(1e-3)
    other._hash = None  # the cache assumes frozen weights; this test unfreezes them on purpose
    assert other.hash != tok.hash


@pytest.mark.parametrize("bad", [np.zeros((2, 32, 32, 3), np.float32), np.zeros((32, 32, 3), np.uint8),
                                 np.zeros((2, 64, 64, 3), np.uint8)])
def test_encode_rejects_wrong_input(tok, bad):
    with pytest.raises(ValueError, match="uint8 frames"):
        tok.encode(bad)


def test_decode_rejects_out_of_range_tokens(tok):
    with pytest.raises(ValueError, match=r"\[0, 64\)"):
        tok.decode(np.full((1, 4, 4), 64))
    with pytest.raises(ValueError, match="integer tokens"):
        tok.decode(np.zeros((1, 4, 4), np.float32))


def test_empty_batches(tok):
    assert tok.encode(np.zeros((0, 32, 32, 3), np.uint8)).shape == (0, 4, 4)
    assert tok.decode(np.zeros((0, 4, 4), np.int64)).shape == (0, 32, 32, 3)


def test_auto_precision_encodes_in_fp32(trained, frames):
    auto = Tokenizer.load(trained, precision="auto")
    fp32 = Tokenizer.load(trained, precision="fp32")
    assert auto.encode_precision == "fp32"  # tokens never depend on the machine's bf16 support
    assert torch.equal(auto.encode(frames), fp32.encode(frames))


def test_bf16_decode_is_close_to_fp32(trained, frames):
    fp32 = Tokenizer.load(trained, precision="fp32")
    bf16 = Tokenizer.load(trained, precision="bf16")
    tokens = fp32.encode(frames)
    diff = np.abs(fp32.decode(tokens).astype(int) - bf16.decode(tokens).astype(int))
    assert diff.mean() < 3  # of 255


def test_an_untrained_vq_codebook_is_refused():
    """vector-quantize-pytorch would run k-means on the first frames encoded, even in eval mode: the
    weights would change under the tokenizer's hash."""
    from entl.tokenizer.config import preset
    from entl.tokenizer.model import VQModel

    with pytest.raises(ValueError, match="codebook is not initialised"):
        Tokenizer(VQModel(preset("quick")))
