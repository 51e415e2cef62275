"""Training: the loss falls, resuming equals an uninterrupted run, mismatches are refused."""

import json
from dataclasses import replace

import numpy as np
import pytest

from entl.errors import EntlError
from entl.tokenizer.tokenizer import Tokenizer
from entl.tokenizer.trainer import ckpt_path, log_dir, lr_at, train


def test_loss_falls(trained, tiny):
    logs = [json.loads(line) for line in (log_dir(trained) / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in logs] == list(range(1, tiny.steps + 1))
    first, last = np.mean([r["rec"] for r in logs[:5]]), np.mean([r["rec"] for r in logs[-5:]])
    assert last < 0.7 * first
    assert any(p.name.startswith("events.out.tfevents") for p in log_dir(trained).iterdir())


def test_resume_ends_where_an_uninterrupted_run_ends(dataset, tmp_path, tiny):
    # the first run's 4 steps lie inside the warm-up, where the schedule does not depend on --steps
    assert tiny.warmup >= 4
    cfg = replace(tiny, steps=8)
    straight = train(dataset, tmp_path / "a.pt", cfg, progress=False)
    train(dataset, tmp_path / "b.pt", replace(cfg, steps=4), progress=False)
    resumed = train(dataset, tmp_path / "b.pt", cfg, progress=False)  # continues from step 4
    assert resumed["steps"] == 8 and resumed["hash"] == straight["hash"]
    again = train(dataset, tmp_path / "b.pt", cfg, progress=False)  # nothing left to do
    assert again["hash"] == straight["hash"]


def test_resume_refuses_another_config_or_seed(trained, dataset, tiny):
    with pytest.raises(EntlError, match="differs in codebook_size"):
        train(dataset, trained, replace(tiny, codebook_size=32), progress=False)
    with pytest.raises(EntlError, match="--seed 0, not 1"):
        train(dataset, trained, tiny, seed=1, progress=False)


def test_truncated_training_checkpoint(dataset, trained, tmp_path, tiny):
    out = tmp_path / "t.pt"
    ckpt_path(out).write_bytes(ckpt_path(trained).read_bytes()[:1000])
    with pytest.raises(EntlError, match="truncated"):
        train(dataset, out, tiny, progress=False)


@pytest.mark.parametrize("kw", [{"quantizer": "fsq", "fsq_levels": (4, 4, 4)}, {"adv_weight": 0.1, "adv_start": 2},
                                {"rec_loss": "l1+l2"}])
def test_variants_train_and_round_trip(dataset, tmp_path, kw, tiny):
    cfg = replace(tiny, steps=4, **kw)
    train(dataset, tmp_path / "v.pt", cfg, progress=False)
    tok = Tokenizer.load(tmp_path / "v.pt")
    tokens = tok.encode(tok_frames(dataset))
    assert tokens.shape == (3, 4, 4) and int(tokens.max()) < tok.vocab_size
    assert tok.decode(tokens).shape == (3, 32, 32, 3)


def tok_frames(dataset):
    from entl.data import Dataset

    return Dataset(dataset).rgb(0, 3)


def test_lr_schedule_warms_up_then_decays(tiny):
    cfg = replace(tiny, lr=1.0, warmup=10, steps=110, lr_min_ratio=0.1)
    assert lr_at(cfg, 0) == pytest.approx(0.1)
    assert lr_at(cfg, 10) == pytest.approx(1.0)
    assert lr_at(cfg, 60) == pytest.approx(0.55)
    assert lr_at(cfg, 110) == pytest.approx(0.1)


def test_ctrl_c_saves_a_whole_step_and_resumes_exactly(dataset, tmp_path, tiny, monkeypatch):
    import os
    import signal

    from entl.tokenizer.trainer import Trainer

    cfg = replace(tiny, steps=6)
    straight = train(dataset, tmp_path / "a.pt", cfg, progress=False)
    real_step = Trainer.train_step

    def step_then_interrupt(self, x):
        if self.step == 2:
            os.kill(os.getpid(), signal.SIGINT)  # arrives mid-step; must wait for the step's end
        return real_step(self, x)

    monkeypatch.setattr(Trainer, "train_step", step_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        train(dataset, tmp_path / "b.pt", cfg, progress=False)
    monkeypatch.setattr(Trainer, "train_step", real_step)
    assert Trainer(dataset, tmp_path / "b.pt", cfg, progress=False).step == 3
    assert train(dataset, tmp_path / "b.pt", cfg, progress=False)["hash"] == straight["hash"]


def test_resume_refuses_another_precision_and_records_its_own(trained, dataset, tiny, tmp_path):
    """--precision auto is bf16 on one CPU and fp32 on another: continuing in the other would make
    another tokenizer under the same command. A finished run has nothing to continue."""
    import shutil

    import torch

    out = tmp_path / "t.pt"
    shutil.copy(trained, out)
    shutil.copy(ckpt_path(trained), ckpt_path(out))
    st = torch.load(ckpt_path(out), weights_only=False)
    assert st["precision"] in ("fp32", "bf16")
    other = "fp32" if st["precision"] == "bf16" else "bf16"
    with pytest.raises(EntlError, match=f"trained in {st['precision']} .* --precision {st['precision']}"):
        train(dataset, out, replace(tiny, steps=tiny.steps + 2), precision=other, progress=False)
    train(dataset, out, tiny, precision=other, progress=False)  # finished: saved again as it was
    assert torch.load(out, weights_only=False)["meta"]["precision"] == st["precision"]


def test_a_resumed_run_logs_each_step_once(dataset, tmp_path, tiny):
    cfg = replace(tiny, steps=8)
    out = tmp_path / "b.pt"
    train(dataset, out, replace(cfg, steps=4), progress=False, log_every=1)
    with open(log_dir(out) / "metrics.jsonl", "a") as f:  # logged by a run killed after its checkpoint
        f.write('{"step": 5, "rec": 1.0}\n{"step": 6, "re')
    train(dataset, out, cfg, progress=False, log_every=1)
    logs = [json.loads(line) for line in (log_dir(out) / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in logs] == list(range(1, 9)) and logs[4]["rec"] != 1.0
