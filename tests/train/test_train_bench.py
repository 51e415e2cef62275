"""``entl bench train`` reports every key at toy sizes (figures come from the CLI, not asserted)."""

import json

import pytest

from entl.cli import main
from entl.train.bench import attention_child


def test_bench_train_keys(capsys):
    assert main(["bench", "train", "--preset", "entl-tiny", "--batch-size", "1", "--window", "3", "--steps", "1",
                 "--no-joint", "--threads", "1", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    for k in ("frames_per_s", "tokens_per_s", "peak_bf16_tflops", "mfu", "bf16_speedup"):
        assert isinstance(r[k], float) and r[k] > 0, k
    assert r["tokens_per_s"] == pytest.approx(r["frames_per_s"] * r["tokens_per_frame"])
    # the peak is the best of the bursts before and after the steps, and the MFU is against it
    assert len(r["peak_bf16_tflops_samples"]) == 2 and r["peak_bf16_tflops"] == max(r["peak_bf16_tflops_samples"])
    assert r["mfu"] == pytest.approx(r["achieved_tflops"] / r["peak_bf16_tflops"])


@pytest.mark.parametrize("joint", [False, True])
def test_divided_and_joint_steps_run(joint):
    r = attention_child("entl-tiny", 3, 1, joint, 1, 1)
    assert r["seconds"] > 0 and r["peak_bytes"] >= 0
