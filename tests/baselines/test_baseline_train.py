"""Baseline training: the loss falls, the run directory is complete, seeds fix the run, resume."""

import json

import pytest
import torch

from entl.baselines.train import BaselineTrainConfig, train
from entl.errors import EntlError


def cfg(data, out, kind, **kw):
    base = dict(kind=kind, data=str(data["data"]), out=str(out), steps=30, batch_size=4, window=8, lr=3e-3,
                warmup=2, model={"d_model": 32}, log_every=1, save_every=10, quiet=True)
    return BaselineTrainConfig(**{**base, **kw})


def lines(run):
    return [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("kind", ["il-lstm", "decision-transformer"])
def test_few_steps_lower_the_loss_and_write_the_run(token_data, tmp_path, kind):
    run = tmp_path / kind
    # validating on the training data: the same fixed windows at step 0 and at the end
    train(cfg(token_data, run, kind, val_data=str(token_data["data"]), val_every=1000, val_windows=16),
          tokens=token_data["tokens"], val_tokens=token_data["tokens"])
    val = [m for m in lines(run) if m["split"] == "val"]
    assert [m["step"] for m in val] == [0, 30]
    assert val[-1]["action"] < val[0]["action"] - 0.2
    if kind == "decision-transformer":
        assert val[-1]["next_frame"] < val[0]["next_frame"]
    config = json.loads((run / "config.json").read_text())
    assert config["kind"] == kind and config["model"]["kind"] == kind and config["model"]["window"] == 8
    assert config["train"]["data"] == str(token_data["data"]) and config["params"] > 0
    # a baseline sees no pose: il-lstm's PointNav goals are relative to the window's first frame, the first
    # its memory holds; the decision transformer's context slides past the goal's origin, so a random earlier one
    assert config["train"]["random_origin"] is (kind == "decision-transformer")
    state = torch.load(run / "last.pt", weights_only=True)
    assert state["kind"] == kind and state["step"] == 30 and state["data_position"] == 120
    assert not list(run.glob("*.tmp"))
    train_lines = [m for m in lines(run) if m["split"] == "train"]
    assert len(train_lines) == 30 and {"loss", "action", "action_acc", "lr", "grad_norm"} <= set(train_lines[0])


def test_seeds_fix_the_run_and_resume_is_exact(token_data, tmp_path):
    short = dict(steps=6, save_every=3)
    train(cfg(token_data, tmp_path / "a", "il-lstm", **short), tokens=token_data["tokens"])
    train(cfg(token_data, tmp_path / "b", "il-lstm", **short), tokens=token_data["tokens"])
    train(cfg(token_data, tmp_path / "c", "il-lstm", **short, data_seed=1), tokens=token_data["tokens"])
    loss = {r: [m["loss"] for m in lines(tmp_path / r)] for r in "abc"}
    assert loss["a"] == loss["b"] and loss["a"] != loss["c"]
    # interrupted at step 3 (the schedule still spans 6), then resumed: the uninterrupted run
    train(cfg(token_data, tmp_path / "r", "il-lstm", **short, stop_at=3), tokens=token_data["tokens"])
    train(cfg(token_data, tmp_path / "r", "il-lstm", **short), resume=True, tokens=token_data["tokens"])
    assert [m["loss"] for m in lines(tmp_path / "r")] == loss["a"]
    wa, wr = (torch.load(tmp_path / r / "last.pt", weights_only=True)["model"] for r in "ar")
    assert all(torch.equal(wa[k], wr[k]) for k in wa)
    with pytest.raises(FileExistsError, match="--resume"):
        train(cfg(token_data, tmp_path / "a", "il-lstm", **short), tokens=token_data["tokens"])
    with pytest.raises(EntlError, match="without --resume"):
        train(cfg(token_data, tmp_path / "d", "il-lstm", **short), resume=True, tokens=token_data["tokens"])


def test_cli_resume_without_steps_ends_where_the_uninterrupted_run_ends(token_data, tmp_path):
    """A resumed `entl baseline train` keeps the checkpoint's --steps where the command leaves it out."""
    import numpy as np

    from entl.cli import main

    np.save(tmp_path / "tokens.npy", token_data["tokens"])
    args = ["baseline", "train", "--kind", "il-lstm", "--data", str(token_data["data"]), "--tokens",
            str(tmp_path / "tokens.npy"), "--batch-size", "4", "--window", "8", "--lr", "3e-3", "--warmup", "2",
            "--d-model", "32", "--log-every", "1", "--precision", "fp32", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "a"), "--steps", "6"]) == 0
    assert main([*args, "--out", str(tmp_path / "r"), "--steps", "6", "--stop-at", "3", "--save-every", "3"]) == 0
    assert main([*args, "--out", str(tmp_path / "r"), "--resume"]) == 0
    assert [m["lr"] for m in lines(tmp_path / "r")] == [m["lr"] for m in lines(tmp_path / "a")]
    wa, wr = (torch.load(tmp_path / r / "last.pt", weights_only=True)["model"] for r in "ar")
    assert all(torch.equal(wa[k], wr[k]) for k in wa)
