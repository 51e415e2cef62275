"""Tiny inputs for the study: a 64x64 random-walk dataset with an untrained FSQ tokenizer's view
(the files `entl train` and `entl baseline train` read), and a fake `run_eval` that answers in
microseconds with numbers derived from the run's seeds, so the grid can be checked end to end."""

import json
from pathlib import Path

import pytest
import torch


@pytest.fixture(scope="session")
def tiny_inputs(tmp_path_factory, make_dataset):
    from entl.tokenizer import Tokenizer
    from entl.tokenizer.config import TokenizerConfig
    from entl.tokenizer.model import VQModel
    from entl.tokenizer.view import write_view

    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("study-in")
    root, _ = make_dataset(base / "train", episodes=2, length=40, res=64, seed=5)
    cfg = TokenizerConfig(resolution=64, grid=4, patch=4, channels=(8, 8, 8), latent_dim=8, quantizer="fsq",
                          fsq_levels=(4, 4))
    torch.manual_seed(0)
    Tokenizer(VQModel(cfg)).save(base / "tok.pt")
    write_view(root, Tokenizer.load(base / "tok.pt"))
    return {"data": root, "tokenizer": base / "tok.pt"}


@pytest.fixture
def fake_eval(monkeypatch):
    """Replace run_eval; returns the list of (run, task, split, episodes, temperature) it was asked for."""
    import entl.eval.cli

    calls = []

    def run_eval(agent, task, *, split="val", episodes=30, seed=0, progress=True, threads=1, **kw):
        calls.append((agent, task, split, episodes, kw.get("temperature", 0.0)))
        cell = json.loads((Path(agent) / "config.json").read_text())["train"]
        x = 0.1 * cell["seed"] + 0.01 * cell.get("data_seed", 0)
        if task in ("pointnav", "objectnav"):
            return {"task": task, "split": split, "episodes": episodes, "success": x, "spl": x / 2,
                    "success_ci95": 0.0, "spl_ci95": 0.0}
        if task == "localization":
            return {"task": task, "split": split, "episodes": episodes, "error_mean": 1 + x,
                    "dead_reckoning_error_mean": 0.5}
        return {"task": task, "split": split, "episodes": episodes, "ssim_1step": 0.5 + x, "examples": [object()]}

    monkeypatch.setattr(entl.eval.cli, "run_eval", run_eval)
    return calls
