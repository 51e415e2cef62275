"""``entl bench train`` reports every key at toy sizes (figures come from the CLI, not asserted)."""

import json

import pytest

from entl.cli import main
from entl.precision import native_bf16
from entl.train.bench import attention_child


def bench(capsys, *extra):
    assert main(["bench", "train", "--preset", "entl-tiny", "--batch-size", "1", "--window", "3", "--steps", "1",
                 "--no-joint", "--threads", "1", "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("precision", ["bf16", "fp32"])
def test_bench_train_keys(capsys, precision):
    r = bench(capsys, "--precision", precision)
    assert r["precision"] == precision and r["bf16_native"] == native_bf16("cpu")
    peak = f"peak_{precision}_tflops"
    for k in ("frames_per_s", "tokens_per_s", peak, "mfu", "bf16_matmul_speedup"):
        assert isinstance(r[k], float) and r[k] > 0, k
    assert r["tokens_per_s"] == pytest.approx(r["frames_per_s"] * r["tokens_per_frame"])
    # the peak is the best sustained window, one before the steps and one after each round of them;
    # a window's fastest single matmul is at least as fast as its average
    assert len(r[f"{peak}_samples"]) == 2 and r[peak] == max(r[f"{peak}_samples"])
    assert r[f"{peak}_burst"] >= r[peak]
    assert r["mfu"] == pytest.approx(r["achieved_tflops"] / r[peak])
    assert r["mfu_burst"] == pytest.approx(r["achieved_tflops"] / r[f"{peak}_burst"]) and r["mfu_burst"] <= r["mfu"]
    # both precisions are timed unless that means bf16 steps where bf16 is emulated
    compared = r["bf16_native"] or precision == "bf16"
    assert ("bf16_speedup" in r) == compared and ("step_s_bf16" in r) == compared
    if compared:
        assert r["bf16_speedup"] == pytest.approx(r["step_s_fp32"] / r["step_s_bf16"])
        assert r["bf16_matmul_speedup_sustained"] == pytest.approx(r["peak_bf16_tflops"] / r["peak_fp32_tflops"])


def test_bench_auto_times_the_precision_training_uses(capsys):
    r = bench(capsys, "--no-compare")
    assert r["precision"] == ("bf16" if r["bf16_native"] else "fp32")
    assert "bf16_speedup" not in r


@pytest.mark.parametrize("joint", [False, True])
def test_divided_and_joint_steps_run(joint):
    r = attention_child("entl-tiny", 3, 1, joint, 1, 1)
    assert r["seconds"] > 0 and r["peak_bytes"] >= 0


def test_interleaved_steps_take_turns():
    from entl.train.bench import time_interleaved

    order = []
    steps = {name: (lambda name=name: order.append(name)) for name in ("bf16", "fp32")}
    times = time_interleaved(steps, 2, lambda: order.append("peak"))
    # one warm-up each, a peak window, then rounds of one step each, a window after every round
    assert order == ["bf16", "fp32", "peak", "bf16", "fp32", "peak", "bf16", "fp32", "peak"]
    assert set(times) == {"bf16", "fp32"} and all(t >= 0 for t in times.values())


@pytest.mark.parametrize("goal_history", [False, True])
def test_joint_attention_lets_through_what_divided_attention_does(goal_history):
    """The comparison's joint model has the divided model's information flow: the pose head never
    sees a goal, whichever frame it was given at; the action head an earlier frame's goal only
    with ``goal_history``."""
    import torch

    from entl.model import ENTL, ENTLConfig
    from entl.train.bench import joint_encode

    torch.manual_seed(0)
    model = ENTL(ENTLConfig.preset("entl-micro", goal_history=goal_history)).eval()
    for p in model.parameters():  # temporal outputs start at zero: give every layer weight
        torch.nn.init.normal_(p, std=0.2)
    batch = ENTL.example_batch(model.config, 1, 4)
    other = {**batch, "goal": batch["goal"].clone()}
    other["goal"][:, 0] = (other["goal"][:, 0] + 1) % 2  # another goal at t = 0
    with torch.no_grad():
        a, b = (model.heads(joint_encode(model, model.embed(x))) for x in (batch, other))
    assert torch.equal(a["pose"], b["pose"])  # the pose head reads no goal, at any step
    assert not torch.equal(a["action"][:, 0], b["action"][:, 0])
    assert torch.equal(a["action"][:, 1:], b["action"][:, 1:]) != goal_history


def test_a_failed_attention_child_says_why(monkeypatch):
    import subprocess

    from entl.errors import EntlError
    from entl.train import bench as train_bench

    failed = subprocess.CompletedProcess([], -9, stdout="", stderr="Traceback ...\nMemoryError: joint step")
    monkeypatch.setattr(train_bench.subprocess, "run", lambda *a, **k: failed)
    with pytest.raises(EntlError, match=r"joint attention step at T = 50.*exit -9: .*MemoryError: joint step"):
        train_bench._child("entl-tiny", 50, 1, True, 2, 1, "fp32")


def test_compiled_figures_are_the_compiled_steps(capsys, monkeypatch):
    import torch

    monkeypatch.setattr(torch, "compile", lambda f, **kw: f)  # the compiled step is then the eager one
    r = bench(capsys, "--precision", "fp32", "--compile")
    peak = r["peak_fp32_tflops"]
    assert r["mfu"] == pytest.approx(r["achieved_tflops"] / peak)
    assert r["mfu_burst"] == pytest.approx(r["achieved_tflops"] / r["peak_fp32_tflops_burst"])
    assert "mfu_burst_eager" in r and "mfu_eager" in r
