"""Tokenized views: written once, aligned with frames, refused when stale."""

import json

import numpy as np
import pytest
import torch

from entl.errors import EntlError
from entl.tokenizer.tokenizer import Tokenizer
from entl.tokenizer.view import load_view, view_dir, write_view


def test_view_is_written_aligned_and_reused(ds_copy, tok):
    from entl.data import Dataset

    path = write_view(ds_copy, tok)
    assert path == view_dir(ds_copy, tok.hash) and path.name == f"tokens-{tok.hash[:16]}"
    meta = json.loads((path / "view.json").read_text())
    assert meta["tokenizer_hash"] == tok.hash and meta["grid"] == [4, 4] and meta["vocab_size"] == 64
    tokens = load_view(ds_copy, tok.hash)
    ds = Dataset(ds_copy)
    assert tokens.dtype == np.int16 and tokens.shape == (ds.frames, 4, 4)
    assert np.array_equal(tokens[30:40], tok.encode(ds.rgb(30, 40)).numpy())
    stamp = (path / "view.json").stat().st_mtime_ns
    write_view(ds_copy, tok)  # current: nothing is rewritten
    assert (path / "view.json").stat().st_mtime_ns == stamp
    assert not list(ds_copy.glob("*.tmp"))


def test_a_view_is_never_encoded_in_bf16(ds_copy, trained):
    # views are named by the tokenizer's weights alone: their tokens must be the fp32 ones everywhere
    bf16 = Tokenizer.load(trained, precision="bf16")
    assert bf16.encode_precision == "bf16" and bf16.hash == Tokenizer.load(trained).hash
    with pytest.raises(ValueError, match="encoded in fp32"):
        write_view(ds_copy, bf16)
    assert not view_dir(ds_copy, bf16.hash).exists()


def test_view_of_another_tokenizer_is_never_read(ds_copy, tok, tmp_path):
    write_view(ds_copy, tok)
    tok.save(tmp_path / "other.pt")
    other = Tokenizer.load(tmp_path / "other.pt")
    with torch.no_grad():
        next(other.model.parameters()).mul_(1.01)
    other._hash = None
    with pytest.raises(EntlError, match="entl tokenizer encode"):
        load_view(ds_copy, other.hash)
    # a hash-prefix collision is caught by the full hash in view.json
    fake = tok.hash[:16] + "0" * 48
    with pytest.raises(EntlError, match="another tokenizer"):
        load_view(ds_copy, fake)


def test_view_is_stale_when_the_dataset_changes(ds_copy, tok):
    write_view(ds_copy, tok)
    manifest = json.loads((ds_copy / "manifest.json").read_text())
    manifest["note"] = "re-collected"
    (ds_copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(EntlError, match="stale"):
        load_view(ds_copy, tok.hash)
    write_view(ds_copy, tok)  # rebuilt in place
    assert load_view(ds_copy, tok.hash).shape[0] == 80


def test_view_needs_matching_resolution(tmp_path, tok, make_ds):
    other = make_ds(tmp_path / "big", episodes=1, length=3, res=64)
    with pytest.raises(EntlError, match="64x64 frames but the tokenizer takes 32x32"):
        write_view(other, tok)


def test_token_dtype_widens_for_large_vocabularies():
    from entl.tokenizer.view import token_dtype

    assert token_dtype(1024) == np.int16 and token_dtype(32767) == np.int16
    assert token_dtype(32768) == np.int32
