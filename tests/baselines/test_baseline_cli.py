"""`entl baseline train` → RUN/config.json + last.pt → `make_agent` / `entl eval` run it in a real env."""

import json

import pytest
import torch

from entl.baselines import cli as baseline_cli
from entl.baselines.agent import BaselineAgent, load_baseline
from entl.baselines.models import KINDS
from entl.cli import main
from entl.errors import EntlError
from entl.eval.agents import make_agent


def test_cli_kinds_match_models():
    assert baseline_cli.KIND_NAMES == KINDS


@pytest.fixture(scope="module")
def runs(tokenized, tmp_path_factory):
    out = {}
    for kind in KINDS:
        run = tmp_path_factory.mktemp("bl-run") / kind
        rc = main(["baseline", "train", "--kind", kind, "--data", str(tokenized["data"]), "--tokenizer",
                   str(tokenized["tokenizer"]), "--out", str(run), "--steps", "3", "--batch-size", "2",
                   "--window", "8", "--d-model", "32", "--threads", "1", "--quiet"])
        assert rc == 0
        torch.set_num_threads(1)  # --threads set it for the process; keep the suite single-threaded
        out[kind] = run
    return out


@pytest.fixture(scope="module")
def env():
    from entl.envs.tasks import make_env

    envs = {task: make_env(task, split="val", seed=0) for task in ("pointnav", "objectnav")}
    yield envs
    for e in envs.values():
        e.close()


def test_train_writes_config_and_checkpoint(runs, tokenized):
    for kind, run in runs.items():
        config = json.loads((run / "config.json").read_text())
        assert config["kind"] == kind
        assert config["train"]["tokenizer"] == str(tokenized["tokenizer"].resolve())
        assert config["model"]["vocab_size"] == 16 and config["model"]["image_tokens"] == 16
        assert (run / "last.pt").is_file() and (run / "metrics.jsonl").is_file()


@pytest.mark.parametrize("kind,task", [("il-lstm", "pointnav"), ("decision-transformer", "objectnav")])
def test_make_agent_runs_a_real_episode_on_obs_only(runs, env, kind, task):
    agent = make_agent(str(runs[kind]), task, seed=0, pose_sensor="none", temperature=0.0, tokenizer=None)
    assert isinstance(agent, BaselineAgent) and agent.name == f"{kind}:{kind}"
    e = env[task]
    obs, info = e.reset(seed=1)
    agent.reset(None, obs, None)  # no env, no info: a learned baseline reads obs only
    for _ in range(3):
        a = agent.act(obs, None)
        assert 0 <= a < 7
        obs, _, terminated, _, _ = e.step(a)
        if terminated:
            break
    steps = len(agent.policy.history) if kind == "il-lstm" else len(agent.policy.steps)
    assert 1 <= steps <= 3
    if task == "objectnav":  # the goal obs became ENTL's goal tokens
        assert agent.policy.goal.view(-1).tolist() == [2, e.unwrapped.goal_category, 0]


def test_missing_or_wrong_runs_are_clear_errors(runs, tmp_path, capsys):
    with pytest.raises(EntlError, match="entl baseline train"):
        load_baseline(tmp_path / "nope", "pointnav")
    half = tmp_path / "half"  # config.json of a baseline but no checkpoint
    half.mkdir()
    (half / "config.json").write_text(json.dumps({"kind": "il-lstm"}))
    with pytest.raises(EntlError, match="no trained baseline"):
        make_agent(str(half), "pointnav")
    assert main(["eval", "--agent", str(half), "--task", "pointnav", "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "entl baseline train" in err[0]
    entl_run = tmp_path / "entl"  # an ENTL run (no "kind") still goes to the ENTL agent
    entl_run.mkdir()
    (entl_run / "config.json").write_text(json.dumps({"train": {}, "model": {}}))
    with pytest.raises(EntlError, match="entl train"):
        make_agent(str(entl_run), "pointnav")
    with pytest.raises(ValueError, match="no pose input"):
        make_agent(str(runs["il-lstm"]), "pointnav", pose_sensor="gt")
    with pytest.raises(EntlError, match="tokenizer"):
        load_baseline(runs["il-lstm"], "pointnav", tokenizer=str(tmp_path / "missing.pt"))
    for task in ("localization", "frames"):  # tasks that read ENTL's pose/frame heads
        assert main(["eval", "--agent", str(runs["il-lstm"]), "--task", task, "--episodes", "1", "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "needs a trained ENTL run" in err[0]


def test_existing_run_and_missing_tokens_are_one_line_errors(runs, tokenized, capsys):
    args = ["baseline", "train", "--kind", "il-lstm", "--data", str(tokenized["data"]), "--quiet"]
    assert main(args + ["--tokenizer", str(tokenized["tokenizer"]), "--out", str(runs["il-lstm"])]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(args + ["--out", str(runs["il-lstm"]) + "-new"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tokenizer" in err[0]


def test_a_resumed_baseline_refuses_settings_it_would_ignore(runs, tokenized, tmp_path, capsys):
    import shutil

    run = tmp_path / "il"
    shutil.copytree(runs["il-lstm"], run)
    args = ["baseline", "train", "--kind", "il-lstm", "--data", str(tokenized["data"]), "--tokenizer",
            str(tokenized["tokenizer"]), "--out", str(run), "--window", "8", "--batch-size", "2", "--quiet", "--resume"]
    for extra, said in ((["--lr", "1e-3"], "lr = 0.0001"), (["--d-model", "64"], "'d_model': 32"),
                        (["--layers", "3"], "'n_layers': 2"), (["--data-seed", "1"], "data_seed = 0"),
                        (["--batch-size", "8"], "batch_size = 2"),  # 8: the default, not the run's
                        (["--random-origin"], "random_origin = False, and this command gives --random-origin")):
        assert main([*args, "--steps", "4", *extra]) == 2
        err = capsys.readouterr().err
        assert said in err and "leave the option out" in err
    assert torch.load(run / "last.pt", weights_only=False)["step"] == 3  # nothing trained
    assert main([*args, "--steps", "4", "--d-model", "32", "--layers", "2"]) == 0  # the run's own values
    assert torch.load(run / "last.pt", weights_only=False)["step"] == 4


def test_a_baseline_refuses_a_tokenizer_other_than_its_runs(runs, tokenized, tmp_path):
    from entl.tokenizer import Tokenizer

    other = Tokenizer.load(tokenized["tokenizer"])
    with torch.no_grad():
        next(other.model.parameters()).add_(0.01)  # same grid and codebook size, other weights
    other._hash = None
    other.save(tmp_path / "other.pt")
    assert torch.load(runs["il-lstm"] / "last.pt", weights_only=False)["tokenizer_hash"] == \
        Tokenizer.load(tokenized["tokenizer"]).hash
    with pytest.raises(EntlError, match="is not the one"):
        load_baseline(runs["il-lstm"], "pointnav", tokenizer=str(tmp_path / "other.pt"))
