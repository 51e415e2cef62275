"""Tiny inputs for the study: a 64x64 random-walk dataset with an untrained FSQ tokenizer's view
(the files `entl train` and `entl baseline train` read), and a fake `run_eval` that answers in
microseconds with numbers derived from the run's seeds, so the grid can be checked end to end."""

import json
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_inputs(tmp_path_factory, make_tokenized):
    return make_tokenized(tmp_path_factory.mktemp("study-in"), length=40, seed=5)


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


@pytest.fixture
def calls(monkeypatch):
    """The `entl` subcommands the study runs, by name (train / baseline / tokenizer ...)."""
    import entl.cli

    seen, real = [], entl.cli.main

    def spy(argv):
        seen.append(argv)
        return real(argv)

    monkeypatch.setattr(entl.cli, "main", spy)
    return seen
