"""torchrun with 2 gloo ranks follows the single-process run at the same global batch; kill -9 resume."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

MODEL = ["--set", "d_model=32", "--set", "n_heads=2", "--set", "n_spatial=1", "--set", "n_temporal=1",
         "--set", "n_head_layers=1", "--set", "vocab_size=16"]


def common(tiny_data, out, steps=4):
    return ["--data", str(tiny_data["data"]), "--tokens", str(tiny_data["tokens_npy"]), "--out", str(out),
            "--steps", str(steps), "--batch-size", "4", "--window", "6", "--precision", "fp32", "--quiet",
            "--log-every", "1", "--warmup", "2", "--lr", "3e-3", *MODEL]


def train_losses(out):
    return [json.loads(x)["loss"] for x in (out / "metrics.jsonl").read_text().splitlines() if '"train"' in x]


def run(argv, env):
    """Run a training command; a failure shows its output (torchrun's ranks print their errors there)."""
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"exit {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"


def test_torchrun_two_ranks_match_single_process(tiny_data, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
         "-m", "entl", "train", *common(tiny_data, tmp_path / "ddp")], env)
    run([sys.executable, "-m", "entl", "train", *common(tiny_data, tmp_path / "one")], env)
    ddp, one = train_losses(tmp_path / "ddp"), train_losses(tmp_path / "one")
    assert len(ddp) == len(one) == 4
    for a, b in zip(ddp, one):
        assert abs(a - b) <= 1e-3 * abs(b)
    assert not (tmp_path / "ddp" / "last.pt.tmp").exists()


@pytest.mark.expensive
def test_kill_9_mid_run_resumes_to_the_same_weights(tiny_data, tmp_path):
    args = common(tiny_data, tmp_path / "killed", steps=60) + ["--save-every", "1"]
    proc = subprocess.Popen([sys.executable, "-m", "entl", "train", *args])
    deadline = time.time() + 120
    while time.time() < deadline and not (tmp_path / "killed" / "ckpt-0000000.pt").exists():
        lines = (tmp_path / "killed" / "metrics.jsonl")
        if lines.exists() and len(lines.read_text().splitlines()) >= 20:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    subprocess.run([sys.executable, "-m", "entl", "train", *args, "--resume"], check=True, timeout=300)
    subprocess.run([sys.executable, "-m", "entl", "train", *common(tiny_data, tmp_path / "straight", steps=60),
                    "--save-every", "1"], check=True, timeout=300)
    a = torch.load(tmp_path / "killed" / "last.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "straight" / "last.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.expensive
def test_compiled_training_follows_eager_and_saves_plain_weights(tiny_data, tmp_path):
    from entl.cli import main
    from entl.train.checkpoint import load_checkpoint

    assert main(["train", *common(tiny_data, tmp_path / "eager")]) == 0
    assert main(["train", *common(tiny_data, tmp_path / "compiled"), "--compile"]) == 0
    eager, compiled = train_losses(tmp_path / "eager"), train_losses(tmp_path / "compiled")
    assert len(compiled) == 4
    for a, b in zip(compiled, eager):
        assert abs(a - b) <= 1e-3 * abs(b)
    state = load_checkpoint(tmp_path / "compiled" / "last.pt")["model"]
    assert not any(k.startswith("_orig_mod") for k in state)
