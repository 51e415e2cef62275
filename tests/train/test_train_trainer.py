"""Training runs on a tiny model: exact resume, determinism, atomic/damaged checkpoints, logs."""

import json

import pytest
import torch

from entl.cli import main
from entl.errors import EntlError
from entl.train.checkpoint import load_checkpoint
from entl.train.trainer import TrainConfig, lr_factor, train

TINY_MODEL = {"d_model": 32, "n_heads": 2, "n_spatial": 1, "n_temporal": 1, "n_head_layers": 1, "vocab_size": 16}


def cfg(tiny_data, out, **kw):
    base = dict(data=str(tiny_data["data"]), out=str(out), preset="entl-tiny", model=dict(TINY_MODEL),
                steps=20, batch_size=4, window=6, warmup=3, lr=3e-3, log_every=1, save_every=5,
                keep_every=10, quiet=True, precision="fp32")
    return TrainConfig(**{**base, **kw})


def losses(run):
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return [(m["step"], m["loss"], m["pose"], m["action"], m["frame"]) for m in lines if m["split"] == "train"]


def weights(run):
    return torch.load(run / "last.pt", weights_only=True)["model"]


@pytest.fixture(scope="module")
def straight(tiny_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "straight"
    train(cfg(tiny_data, out, val_data=str(tiny_data["val_data"]), val_every=10),
          tokens=tiny_data["tokens"], val_tokens=tiny_data["val_tokens"])
    return out


def test_lr_schedule():
    assert lr_factor(0, 10, 100, 0.1) == pytest.approx(0.1)
    assert lr_factor(9, 10, 100, 0.1) == pytest.approx(1.0)
    assert lr_factor(10, 10, 100, 0.1) == pytest.approx(1.0)
    assert lr_factor(55, 10, 100, 0.1) == pytest.approx(0.55)
    assert lr_factor(100, 10, 100, 0.1) == pytest.approx(0.1)


def test_run_writes_config_metrics_tensorboard_checkpoints(straight):
    resolved = json.loads((straight / "config.json").read_text())
    assert resolved["model"]["d_model"] == 32 and resolved["train"]["seed"] == 0
    assert resolved["machine"]["cores"] >= 1 and resolved["machine"]["torch"] == torch.__version__
    assert [s for s, *_ in losses(straight)] == list(range(1, 21))
    val = [json.loads(x) for x in (straight / "metrics.jsonl").read_text().splitlines() if '"val"' in x]
    assert [v["step"] for v in val] == [0, 10, 20] and {"pose", "action", "frame"} <= set(val[0])
    assert list((straight / "tb").glob("events.out.tfevents.*"))
    ck = load_checkpoint(straight / "last.pt")
    assert ck["step"] == 20 and ck["data_position"] == 80 and ck["config"]["d_model"] == 32
    assert (straight / "ckpt-0000010.pt").exists() and (straight / "ckpt-0000020.pt").exists()
    first, last = losses(straight)[0], losses(straight)[-1]
    assert last[1] < first[1]  # it learns


def test_resume_is_exact(tiny_data, straight, tmp_path):
    out = tmp_path / "resumed"
    c = cfg(tiny_data, out, val_data=str(tiny_data["val_data"]), val_every=10)
    train(TrainConfig(**{**c.__dict__, "stop_at": 10}), tokens=tiny_data["tokens"], val_tokens=tiny_data["val_tokens"])
    assert load_checkpoint(out / "last.pt")["step"] == 10
    (out / "last.pt.tmp").write_bytes(b"torn write of a killed run")  # must be ignored
    train(c, resume=True, tokens=tiny_data["tokens"], val_tokens=tiny_data["val_tokens"])
    a, b = weights(straight), weights(out)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert losses(out) == losses(straight)


def test_a_checkpoint_older_than_a_config_field_resumes_and_a_real_change_is_refused(tiny_data, tmp_path):
    out = tmp_path / "old"
    train(cfg(tiny_data, out, steps=2), tokens=tiny_data["tokens"])
    ckpt = torch.load(out / "last.pt", weights_only=False)
    del ckpt["config"]["motion_encoder"]  # written before the field existed
    torch.save(ckpt, out / "last.pt")
    train(cfg(tiny_data, out, steps=3), resume=True, tokens=tiny_data["tokens"])
    assert load_checkpoint(out / "last.pt")["step"] == 3
    ckpt = torch.load(out / "last.pt", weights_only=False)
    ckpt["config"]["d_model"] = 48  # a checkpoint of another model
    torch.save(ckpt, out / "last.pt")
    with pytest.raises(EntlError, match="'d_model': \\(48, 32\\)"):
        train(cfg(tiny_data, out, steps=4), resume=True, tokens=tiny_data["tokens"])


def test_frames_per_s_counts_the_steps_alone(tiny_data, tmp_path, monkeypatch):
    """Validation and checkpoints between log lines are not training time (a step here takes
    milliseconds; each validation is made to take a second)."""
    import time

    from entl.train import trainer

    real = trainer.Trainer.validate
    monkeypatch.setattr(trainer.Trainer, "validate", lambda self: (time.sleep(1.0), real(self))[1])
    out = tmp_path / "timed"
    train(cfg(tiny_data, out, steps=6, log_every=2, val_every=2, val_data=str(tiny_data["val_data"])),
          tokens=tiny_data["tokens"], val_tokens=tiny_data["val_tokens"])
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    seconds = [2 * 4 * 6 / m["frames_per_s"] for m in lines if m["split"] == "train"]  # 2 steps of 4 × 6 frames
    assert len(seconds) == 3 and max(seconds) < 0.9, seconds


def test_resuming_on_other_data_is_refused(tiny_data, tmp_path):
    out = tmp_path / "run"
    train(cfg(tiny_data, out, steps=2), tokens=tiny_data["tokens"])
    assert load_checkpoint(out / "last.pt")["data_windows"] > 0
    other = cfg(tiny_data, out, steps=4, data=str(tiny_data["val_data"]))  # another collection, other windows
    with pytest.raises(EntlError, match="windows, but --data now gives"):
        train(other, resume=True, tokens=tiny_data["val_tokens"])
    assert load_checkpoint(out / "last.pt")["step"] == 2  # untouched


def test_same_seeds_same_curve_other_data_seed_other_order(tiny_data, straight, tmp_path):
    train(cfg(tiny_data, tmp_path / "again", steps=5), tokens=tiny_data["tokens"])
    train(cfg(tiny_data, tmp_path / "other", steps=5, data_seed=1), tokens=tiny_data["tokens"])
    again, other = losses(tmp_path / "again"), losses(tmp_path / "other")
    assert again[0] == losses(straight)[0]  # same seeds: same first step (the schedule differs later)
    assert other[0][1] != again[0][1]


def test_existing_run_and_damaged_checkpoint(tiny_data, tmp_path):
    out = tmp_path / "run"
    train(cfg(tiny_data, out, steps=2), tokens=tiny_data["tokens"])
    with pytest.raises(FileExistsError, match="--resume"):
        train(cfg(tiny_data, out, steps=2), tokens=tiny_data["tokens"])
    (out / "last.pt").write_bytes(b"\x00garbage")
    with pytest.raises(EntlError, match="damaged"):
        train(cfg(tiny_data, out, steps=4), resume=True, tokens=tiny_data["tokens"])
    assert (out / "last.pt").read_bytes() == b"\x00garbage"  # never overwritten
    with pytest.raises(EntlError, match="does not exist"):
        train(cfg(tiny_data, tmp_path / "new", steps=2), resume=True, tokens=tiny_data["tokens"])
    with pytest.raises(ValueError, match="--extra-data needs --tokenizer"):  # its view of each directory
        train(cfg(tiny_data, tmp_path / "extra", steps=2, extra_data=[str(tiny_data["val_data"])]),
              tokens=tiny_data["tokens"])


def test_cli_bf16_loss_weights_no_hst(tiny_data, tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["train", "--data", str(tiny_data["data"]), "--tokens", str(tiny_data["tokens_npy"]), "--out", str(out),
            "--steps", "3", "--batch-size", "2", "--window", "5", "--precision", "bf16", "--no-hst",
            "--frame-loss-weight", "0", "--quiet", "--log-every", "1"]
    for k, v in TINY_MODEL.items():
        args += ["--set", f"{k}={v}"]
    assert main(args) == 0
    resolved = json.loads((out / "config.json").read_text())
    assert resolved["model"]["frame_loss_weight"] == 0 and resolved["train"]["hst"] is False
    m = json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])
    assert m["loss"] == pytest.approx(m["pose"] + m["action"], rel=1e-5)
    assert main(args) == 2  # existing run without --resume: one-line error
    assert "--resume" in capsys.readouterr().err


def test_cli_data_frames_trains_on_the_first_episodes(tiny_data, tmp_path):
    from entl.data import Dataset

    first = int(Dataset(tiny_data["data"]).episode_lengths()[0])
    args = ["train", "--data", str(tiny_data["data"]), "--tokens", str(tiny_data["tokens_npy"]), "--steps", "1",
            "--batch-size", "2", "--window", "5", "--precision", "fp32", "--quiet"]
    for k, v in TINY_MODEL.items():
        args += ["--set", f"{k}={v}"]
    assert main([*args, "--out", str(tmp_path / "all")]) == 0
    assert main([*args, "--out", str(tmp_path / "first"), "--data-frames", str(first)]) == 0
    full, part = (json.loads((tmp_path / r / "config.json").read_text()) for r in ("all", "first"))
    assert part["data_frames_used"] == first == part["train"]["data_frames"] and part["windows"] == first - 5 + 1
    assert full["data_frames_used"] > first and full["windows"] > part["windows"]


def test_resume_is_exact_in_bf16(tiny_data, tmp_path):
    c = cfg(tiny_data, tmp_path / "a", steps=8, precision="bf16")
    train(c, tokens=tiny_data["tokens"])
    r = cfg(tiny_data, tmp_path / "b", steps=8, precision="bf16")
    train(TrainConfig(**{**r.__dict__, "stop_at": 4}), tokens=tiny_data["tokens"])
    train(r, resume=True, tokens=tiny_data["tokens"])
    a, b = weights(tmp_path / "a"), weights(tmp_path / "b")
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("encoder", ["motion_encoder", "pixel_encoder"])
def test_a_pixel_reading_encoder_trains_on_the_datasets_frames(make_dataset, tmp_path, encoder):
    """`--set motion_encoder=C` (or `pixel_encoder=C`) reads the RGB frames of train and val data;
    the run resumes exactly."""
    data, tokens = make_dataset(tmp_path / "train", res=16, seed=0)
    val, val_tokens = make_dataset(tmp_path / "val", episodes=2, res=16, seed=1)
    model = {**TINY_MODEL, encoder: 4}
    c = TrainConfig(**{**cfg({"data": data}, tmp_path / "a", steps=6, model=model).__dict__,
                       "val_data": str(val), "val_every": 3, "keep_every": 5})
    train(c, tokens=tokens, val_tokens=val_tokens)
    r = cfg({"data": data}, tmp_path / "b", steps=6, model=model)
    train(TrainConfig(**{**r.__dict__, "stop_at": 3}), tokens=tokens)
    train(r, resume=True, tokens=tokens)
    a, b = weights(tmp_path / "a"), weights(tmp_path / "b")
    first = torch.load(tmp_path / "a" / "ckpt-0000005.pt", weights_only=True)["model"]
    assert not torch.equal(first[f"{encoder}.net.0.weight"], a[f"{encoder}.net.0.weight"])  # it learns
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(json.loads(x)["split"] == "val" for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines())


def cli_args(tiny_data, out, *extra):
    args = ["train", "--data", str(tiny_data["data"]), "--tokens", str(tiny_data["tokens_npy"]), "--out", str(out),
            "--batch-size", "4", "--window", "6", "--warmup", "3", "--lr", "3e-3", "--precision", "fp32", "--quiet",
            "--log-every", "1", *extra]
    for k, v in TINY_MODEL.items():
        args += ["--set", f"{k}={v}"]
    return args


def lrs(run):
    return [m["lr"] for m in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if m["split"] == "train"]


def test_cli_resume_without_steps_keeps_the_runs_own_schedule(tiny_data, tmp_path):
    """Options left out of a resumed command keep the checkpoint's values, not the parser's defaults
    (--steps 1000 would re-plan the cosine and end elsewhere)."""
    assert main(cli_args(tiny_data, tmp_path / "a", "--steps", "8")) == 0
    assert main(cli_args(tiny_data, tmp_path / "b", "--steps", "8", "--stop-at", "4", "--save-every", "2")) == 0
    assert main([*cli_args(tiny_data, tmp_path / "b"), "--resume"]) == 0
    a, b = weights(tmp_path / "a"), weights(tmp_path / "b")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert lrs(tmp_path / "b") == lrs(tmp_path / "a") and len(lrs(tmp_path / "a")) == 8
    resolved = json.loads((tmp_path / "b" / "config.json").read_text())["train"]
    assert resolved["steps"] == 8 and resolved["save_every"] == 2


def test_resume_with_more_steps_replans_the_schedule_from_the_first_resumed_step(tiny_data, tmp_path, capsys):
    c = cfg(tiny_data, tmp_path / "r", steps=8, warmup=2, save_every=4)
    train(TrainConfig(**{**c.__dict__, "stop_at": 4}), tokens=tiny_data["tokens"])
    train(TrainConfig(**{**c.__dict__, "steps": 12}), resume=True, tokens=tiny_data["tokens"])
    assert "re-planned" in capsys.readouterr().err
    got = lrs(tmp_path / "r")
    assert got[4:] == pytest.approx([3e-3 * lr_factor(s, 2, 12, 0.1) for s in range(4, 12)])  # step 5 uses the new plan
    assert got[:4] == pytest.approx([3e-3 * lr_factor(s, 2, 8, 0.1) for s in range(4)])


def test_kept_checkpoints_need_not_fall_on_saves(tiny_data, tmp_path):
    train(cfg(tiny_data, tmp_path / "r", steps=7, save_every=2, keep_every=3), tokens=tiny_data["tokens"])
    kept = sorted(p.name for p in (tmp_path / "r").glob("ckpt-*.pt"))
    assert kept == ["ckpt-0000003.pt", "ckpt-0000006.pt", "ckpt-0000007.pt"]
    assert load_checkpoint(tmp_path / "r" / "ckpt-0000003.pt")["step"] == 3


def test_resume_keeps_the_checkpoint_steps_tensorboard_points_and_mends_a_torn_log(tiny_data, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    c = cfg(tiny_data, tmp_path / "r", steps=6, save_every=4)
    train(TrainConfig(**{**c.__dict__, "stop_at": 5}), tokens=tiny_data["tokens"])  # steps 1-5 logged, saved at 4
    with open(tmp_path / "r" / "metrics.jsonl", "a") as f:
        f.write('{"step": 6, "split": "tra')  # a kill mid-line
    train(c, resume=True, tokens=tiny_data["tokens"])
    assert [s for s, *_ in losses(tmp_path / "r")] == [1, 2, 3, 4, 5, 6]
    ev = EventAccumulator(str(tmp_path / "r" / "tb"))
    ev.Reload()
    assert [e.step for e in ev.Scalars("train/loss")] == [1, 2, 3, 4, 5, 6]


def test_resuming_on_other_tokens_of_the_same_length_is_refused(tiny_data, tmp_path):
    out = tmp_path / "run"
    train(cfg(tiny_data, out, steps=2), tokens=tiny_data["tokens"])
    other = (tiny_data["tokens"] + 1) % TINY_MODEL["vocab_size"]  # another tokenizer's view: as many windows
    with pytest.raises(EntlError, match="other image tokens"):
        train(cfg(tiny_data, out, steps=4), resume=True, tokens=other)
    assert load_checkpoint(out / "last.pt")["step"] == 2


def test_bad_stop_at_and_missing_val_tokens_are_clear_errors(tiny_data, tmp_path):
    with pytest.raises(ValueError, match="--stop-at 0"):
        cfg(tiny_data, tmp_path / "r", stop_at=0)
    with pytest.raises(ValueError, match="needs val_tokens"):
        train(cfg(tiny_data, tmp_path / "r", steps=2, val_data=str(tiny_data["val_data"])), tokens=tiny_data["tokens"])


def test_a_fresh_run_hides_a_dead_runs_tensorboard_events_and_tokens_resume_in_any_dtype(tiny_data, tmp_path):
    import numpy as np
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from torch.utils.tensorboard import SummaryWriter

    out = tmp_path / "r"
    w = SummaryWriter(str(out / "tb"))  # a run killed before its first checkpoint
    for s in (1, 2, 3):
        w.add_scalar("train/loss", 9.0, s)
    w.close()
    c = cfg(tiny_data, out, steps=4, save_every=2)
    train(TrainConfig(**{**c.__dict__, "stop_at": 2}), tokens=tiny_data["tokens"].astype(np.int16))
    train(c, resume=True, tokens=tiny_data["tokens"].astype(np.int64))  # the same values from a .npy
    ev = EventAccumulator(str(out / "tb"))
    ev.Reload()
    assert [(e.step, e.value != 9.0) for e in ev.Scalars("train/loss")] == [(s, True) for s in (1, 2, 3, 4)]


def test_a_resumed_command_refuses_settings_it_would_ignore(tiny_data, tmp_path, capsys):
    """A resumed run keeps its seeds, schedule, model and data: another value given on the command
    line was silently dropped (config.json still said the old one); the same value is fine."""
    out = tmp_path / "r"
    assert main(cli_args(tiny_data, out, "--steps", "4", "--stop-at", "2", "--save-every", "2")) == 0
    capsys.readouterr()
    for extra, said in ((["--lr", "1e-3"], "lr = 0.003"), (["--lr", "1e-4"], "lr = 0.003"),  # 1e-4: the default
                        (["--seed", "7"], "seed = 0"), (["--no-hst"], "--no-hst"),
                        (["--window", "5"], "window = 6"), (["--grad-clip", "9"], "grad_clip = 1.0"),
                        (["--set", "d_model=64"], "--set")):
        assert main([*cli_args(tiny_data, out), "--resume", *extra]) == 2
        err = capsys.readouterr().err
        assert said in err and "leave the option out" in err and "Traceback" not in err
    assert load_checkpoint(out / "last.pt")["step"] == 2  # nothing trained
    assert main([*cli_args(tiny_data, out), "--resume", "--seed", "0"]) == 0  # the run's own value
    assert json.loads((out / "config.json").read_text())["train"]["lr"] == 3e-3


@pytest.mark.parametrize("field, value, flag", [("lr", -1.0, "--lr"), ("lr", 0.0, "--lr"), ("grad_clip", 0.0, "--grad-clip"),
                                                ("grad_clip", -1.0, "--grad-clip"), ("min_lr_ratio", -1.0, "--min-lr-ratio"),
                                                ("min_lr_ratio", 2.0, "--min-lr-ratio"), ("warmup", -1, "--warmup"),
                                                ("weight_decay", -0.1, "--weight-decay"),
                                                ("pose_loss_weight", -1.0, "--pose-loss-weight")])
def test_settings_that_train_wrongly_without_an_error_are_refused(tiny_data, tmp_path, field, value, flag):
    # a negative clip norm flips the gradient; a negative ratio ends the cosine at a negative rate
    with pytest.raises(ValueError, match=f"{flag} {value}"):
        cfg(tiny_data, tmp_path / "r", **{field: value})
    assert not (tmp_path / "r").exists()


def test_a_setting_is_compared_as_it_takes_effect(tiny_data, tmp_path):
    """``--set d_model=X`` with the preset's own X, or a window of None against the preset's, differs
    in nothing; another value does."""
    from entl.model import ENTLConfig
    from entl.train.trainer import _effective, check_resume_settings

    base = ENTLConfig.preset("entl-tiny")
    saved = cfg(tiny_data, tmp_path, model={}, window=None)
    same = cfg(tiny_data, tmp_path, model={"d_model": base.d_model}, window=base.window)
    check_resume_settings(saved, same, {"model", "window"}, _effective)
    with pytest.raises(EntlError, match="--set"):
        check_resume_settings(saved, cfg(tiny_data, tmp_path, model={"d_model": base.d_model * 2}), {"model"}, _effective)
    with pytest.raises(EntlError, match="window"):
        check_resume_settings(saved, cfg(tiny_data, tmp_path, window=base.window + 1), {"window"}, _effective)
    # --set without --preset is over the run's own preset, not the parser's default one
    big = cfg(tiny_data, tmp_path, preset="entl-50m", model={"dropout": 0.1})
    check_resume_settings(big, cfg(tiny_data, tmp_path, model={"dropout": 0.1}), {"model"}, _effective)
    with pytest.raises(EntlError, match=r"model = \{'dropout': 0.1\}.*\(\{'dropout': 0.2\}\)"):  # the field that differs
        check_resume_settings(big, cfg(tiny_data, tmp_path, model={"dropout": 0.2}), {"model"}, _effective)


def test_a_run_resumed_on_its_tokens_keeps_its_tokenizer_hash():
    """Resumed with --tokens (the same values), a run trained with --tokenizer still records which
    tokenizer made them, so its agents keep checking it."""
    from entl.train.trainer import check_same_data

    state = {"data_windows": 3, "data_tokens": "d", "tokenizer_hash": "h"}
    assert check_same_data(state, {"data_windows": 3, "data_tokens": "d"})["tokenizer_hash"] == "h"
    assert check_same_data(state, {"data_windows": 3, "data_tokens": "d", "tokenizer_hash": "h2"})["tokenizer_hash"] == "h2"
    with pytest.raises(EntlError, match="other image tokens"):
        check_same_data(state, {"data_windows": 3, "data_tokens": "e"})
