"""Damaged or foreign files give one clear ``EntlError``, never a torch traceback."""

import pytest
import torch

from entl.errors import EntlError
from entl.tokenizer.tokenizer import Tokenizer


def test_truncated_file(trained, tmp_path):
    data = trained.read_bytes()
    bad = tmp_path / "cut.pt"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(EntlError, match="truncated or not a torch file"):
        Tokenizer.load(bad)


def test_foreign_torch_checkpoint(tmp_path):
    bad = tmp_path / "resnet.pt"
    torch.save({"state_dict": {"w": torch.zeros(3)}}, bad)
    with pytest.raises(EntlError, match="not an ENTL entl-tokenizer file"):
        Tokenizer.load(bad)


def test_text_file_and_missing_file(tmp_path):
    bad = tmp_path / "notes.txt"
    bad.write_text("hello")
    with pytest.raises(EntlError, match="entl tokenizer train"):
        Tokenizer.load(bad)
    with pytest.raises(EntlError, match="no such file"):
        Tokenizer.load(tmp_path / "absent.pt")


def test_weights_that_do_not_fit_the_config(trained, tmp_path):
    obj = torch.load(trained, weights_only=True)
    obj["config"]["latent_dim"] = 24
    torch.save(obj, tmp_path / "mismatch.pt")
    with pytest.raises(EntlError, match="do not match its config"):
        Tokenizer.load(tmp_path / "mismatch.pt")


def test_training_checkpoint_is_not_a_tokenizer(trained):
    with pytest.raises(EntlError, match="found 'entl-tokenizer-train'"):
        Tokenizer.load(trained.with_name(trained.name + ".ckpt"))
