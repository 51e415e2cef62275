"""`entl study` end to end on tiny data: real (few-step) trainings through the CLI, a fake
`run_eval`, then study.md/json; a second invocation trains and evaluates nothing, a longer one
resumes the runs; --aggregate-only and --publish; one real smoke study marked expensive."""

import dataclasses
import json

import pytest

import entl.cli
from entl.cli import main
from entl.errors import EntlError
from entl.study.presets import get_preset
from entl.study.runner import PUBLISH_BEGIN, PUBLISH_END, StudyConfig, eval_plan, plan_cells, run_study
from entl.study.status import study_status

ROWS = ("entl", "il-lstm")


def test_plan_cells_grid_and_sensitivity():
    cells = plan_cells(ROWS, 3)
    assert [c for c in cells if c[0] == "il-lstm"] == [("il-lstm", k, k) for k in range(3)]
    assert sorted(c[1:] for c in cells if c[0] == "entl") == sorted(
        [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 0), (2, 0)])
    assert plan_cells(("entl",), 2, sensitivity=("data",)) == [("entl", 0, 0), ("entl", 1, 1), ("entl", 0, 1)]
    assert ("localization", "val") in eval_plan("entl") and ("frames", "val") in eval_plan("entl")
    assert eval_plan("ppo") == [("pointnav", "val"), ("pointnav", "shift")]
    assert len(eval_plan("il-lstm")) == 4
    # a sensitivity cell is read on val only
    assert eval_plan("entl", grid=False) == [("pointnav", "val"), ("objectnav", "val"), ("localization", "val"),
                                             ("localization-head", "val"), ("frames", "val")]


def test_the_pose_head_is_evaluated_alone_beside_each_rows_own_estimate():
    """The default agent navigates on the commanded motion (the pose head telling blocked moves): its
    localization reads as dead reckoning, so the pose head's own estimate is evaluated as well."""
    from entl.study.presets import eval_options, eval_task
    from entl.study.runner import eval_settings

    p = get_preset("cpu")
    for row in ("entl", "entl-no-pose-loss", "entl-motion"):
        s = eval_settings(p, row, "localization-head", "val", p.steps)
        assert s["options"] == {"head_weight": 1.0, "heading_weight": 1.0} and s["episodes"] == p.aux_episodes
    assert "options" not in eval_settings(p, "entl", "localization", "val", p.steps)  # the agent's default
    assert eval_options("entl-motion", "localization") == {"head_weight": 0.0, "heading_weight": 1.0}
    assert eval_task("localization-head") == "localization" and eval_task("frames") == "frames"


def _config(tiny_inputs, out, steps=2, **kw):
    preset = dataclasses.replace(get_preset("smoke"), steps=steps, batch_size=2, warmup=1)
    return StudyConfig(preset=preset, out=str(out), seeds=2, rows=ROWS, data=str(tiny_inputs["data"]),
                       val_data=str(tiny_inputs["data"]), tokenizer=str(tiny_inputs["tokenizer"]), quiet=True, **kw)


def _trainings(calls):
    return [a for a in calls if a[0] in ("train", "baseline")]


def test_study_grid_resumes_and_aggregates(tiny_inputs, tmp_path, fake_eval, calls, capsys):
    out = tmp_path / "study"
    docs = tmp_path / "results.md"
    docs.write_text(f"# Results\n\n## Latest study\n\n{PUBLISH_BEGIN}\nno study yet\n{PUBLISH_END}\n\nfooter\n")
    md = run_study(_config(tiny_inputs, out, publish=str(docs)))

    # 2 grid cells per row + the entl sensitivity cells (model 0 × data 1, model 1 × data 0)
    assert len(_trainings(calls)) == 6
    train = next(a for a in calls if a[0] == "train" and "--data-seed" in a and a[a.index("--out") + 1].endswith("seed-1"))
    assert train[train.index("--seed") + 1] == "1" and train[train.index("--data-seed") + 1] == "1"
    il = next(a for a in calls if a[:2] == ["baseline", "train"])
    assert il[il.index("--window") + 1] == "16"  # entl-tiny's windows
    for row, tasks in (("entl", 7), ("il-lstm", 4)):
        for cell in ("seed-0", "seed-1"):
            run = out / "runs" / row / cell
            assert (run / "last.pt").exists()
            names = sorted(p.name for p in (run / "eval").glob("*.json"))
            assert len(names) == tasks and "pointnav-shift.json" in names
    for cell in ("model-0-data-1", "model-1-data-0"):  # the sensitivity cells: val only
        names = sorted(p.name for p in (out / "runs" / "entl" / cell / "eval").glob("*.json"))
        assert names == ["frames-val.json", "localization-head-val.json", "localization-val.json", "objectnav-val.json",
                         "pointnav-val.json"]
    frames = json.loads((out / "runs" / "entl" / "seed-0" / "eval" / "frames-val.json").read_text())
    assert "examples" not in frames and frames["study"]["episodes"] == 2 and frames["study"]["seed"] == 0
    assert len(fake_eval) == 2 * 7 + 2 * 5 + 2 * 4  # entl grid, sensitivity, il-lstm
    assert {e[3] for e in fake_eval if e[1] == "pointnav"} == {2}

    assert json.loads((out / "study_config.json").read_text())["invocation_rows"] == list(ROWS)
    log = capsys.readouterr().out  # each finished cell says how long the rest will take
    assert "== entl seed-0 done (1/6); about " in log and "== il-lstm seed-1 done (6/6); about 0.0 h left ==" in log
    status = study_status(out)  # --status reads the finished study as done, nothing left
    assert status["done"] == len(status["cells"]) == 6 and status["cell_seconds_left"] == 0
    study = json.loads((out / "study.json").read_text())
    e = study["results"]["entl"]
    assert e["n_seeds"] == 2 and e["frames"] == 2 * 2 * 16
    assert e["step_seconds"]["n"] == 2 and e["step_seconds"]["mean"] > 0  # from the runs' step logs
    # the fake success is 0.1·model seed + 0.01·data seed: grid seeds 0×0 and 1×1 -> 0 and 0.11
    assert e["metrics"]["pointnav_val_success"]["values"] == pytest.approx([0.0, 0.11])
    sens = study["sensitivity"]
    assert sens["data_orders"]["metrics"]["pointnav_val_success"]["values"] == pytest.approx([0.0, 0.01])
    assert sens["model_seeds"]["metrics"]["pointnav_val_success"]["values"] == pytest.approx([0.0, 0.1])
    assert study["results"]["il-lstm"]["metrics"]["localization_error"] is None
    text = md.read_text()
    assert "Table 1: PointNav" in text and "0.055 ±" in text and (out / "success_vs_frames.png").exists()
    published = docs.read_text()
    assert "footer" in published and "no study yet" not in published and "### Table 1: PointNav" in published
    assert (tmp_path / "success_vs_frames.png").exists() and (tmp_path / "success_by_seed.png").exists()
    session = json.loads((out / "timings.json").read_text())["sessions"][0]
    assert session["trained"] == 6 and session["machine"]["cores"] >= 1
    assert "Machine: " in text and "(invocation 1: " in text  # the wall time says where it was taken

    # a second invocation: everything is on disk, nothing is trained or evaluated
    calls.clear(), fake_eval.clear()
    run_study(_config(tiny_inputs, out))
    assert _trainings(calls) == [] and fake_eval == []
    sessions = json.loads((out / "timings.json").read_text())["sessions"]
    assert len(sessions) == 2 and sessions[1]["trained"] == 0 and sessions[1]["evaluated"] == 0

    # a longer study continues every run from its checkpoint and re-evaluates it
    run_study(_config(tiny_inputs, out, steps=3))
    assert len(_trainings(calls)) == 6 and all("--resume" in a for a in _trainings(calls))
    assert len(fake_eval) == 2 * 7 + 2 * 5 + 2 * 4  # entl grid, sensitivity, il-lstm
    assert json.loads((out / "study.json").read_text())["results"]["entl"]["frames"] == 3 * 2 * 16

    # --aggregate-only rewrites the tables from disk
    (out / "study.md").unlink()
    calls.clear()
    assert main(["study", "--out", str(out), "--aggregate-only"]) == 0
    assert (out / "study.md").exists() and _trainings(calls) == []
    # a row an earlier invocation planned and the latest dropped before any cell ran is not in the tables
    cfg = json.loads((out / "study_config.json").read_text())
    (out / "study_config.json").write_text(json.dumps({**cfg, "rows": [*cfg["rows"], "entl-10m"]}))
    assert main(["study", "--out", str(out), "--aggregate-only"]) == 0
    assert json.loads((out / "study.json").read_text())["rows"] == list(ROWS)
    assert "entl-10m" not in (out / "study.md").read_text()


def test_navigation_temperature_reaches_the_evaluations_and_is_part_of_their_settings(tiny_inputs, tmp_path, fake_eval):
    out = tmp_path / "study"
    cfg = _config(tiny_inputs, out, steps=1)
    sampled = dataclasses.replace(cfg, preset=dataclasses.replace(cfg.preset, temperature=0.5), seeds=1, rows=("entl",))
    run_study(sampled)
    assert {(e[1], e[4]) for e in fake_eval} == {("pointnav", 0.5), ("objectnav", 0.5), ("localization", 0.0),
                                                 ("frames", 0.0)}
    assert "actions sampled at temperature 0.5" in (out / "study.md").read_text()
    fake_eval.clear()
    run_study(dataclasses.replace(sampled, preset=dataclasses.replace(cfg.preset, temperature=0.0)))
    assert sorted({(e[1], e[4]) for e in fake_eval}) == [("objectnav", 0.0), ("pointnav", 0.0)]  # only these redone


def test_a_rows_evaluation_options_reach_its_task_only_and_are_part_of_its_settings(tiny_inputs, tmp_path,
                                                                                      fake_eval, monkeypatch):
    import entl.eval.cli

    seen, fake = [], entl.eval.cli.run_eval

    def spy(agent, task, **kw):
        seen.append((task, {k: kw[k] for k in ("head_weight", "heading_weight") if k in kw}))
        return fake(agent, task, **kw)

    monkeypatch.setattr(entl.eval.cli, "run_eval", spy)
    out = tmp_path / "study"
    cfg = dataclasses.replace(_config(tiny_inputs, out, steps=1), seeds=1, rows=("entl-motion",))
    run_study(cfg)
    assert sorted(seen, key=str) == sorted([("pointnav", {}), ("pointnav", {}), ("objectnav", {}), ("objectnav", {}),
                                            ("frames", {}), ("localization", {"head_weight": 0.0, "heading_weight": 1.0}),
                                            ("localization", {"head_weight": 1.0, "heading_weight": 1.0})], key=str)
    run = out / "runs" / "entl-motion" / "seed-0"
    assert json.loads((run / "config.json").read_text())["model"]["motion_encoder"] == 8
    loc = json.loads((run / "eval" / "localization-val.json").read_text())
    assert loc["study"]["options"] == {"head_weight": 0.0, "heading_weight": 1.0}
    assert "options" not in json.loads((run / "eval" / "pointnav-val.json").read_text())["study"]
    text = (out / "study.md").read_text()
    assert "ENTL + motion encoder" in text and "agent / dead reckoning" in text and "pose head alone" in text
    seen.clear()
    run_study(cfg)
    assert seen == []  # the settings match: nothing is evaluated again


def test_jobs_run_cells_in_spawned_processes_that_report_their_counts(tiny_inputs, tmp_path, fake_eval):
    """--jobs 2: each cell in a real spawned process. A study done with the fake evaluation loses
    one evaluation per cell; the processes redo exactly those (really: per-episode rows), report
    them, and the timings of this invocation count them."""
    out = tmp_path / "study"
    cfg = dataclasses.replace(_config(tiny_inputs, out, steps=1), rows=("il-lstm",))
    run_study(cfg)
    for cell in ("seed-0", "seed-1"):
        (out / "runs" / "il-lstm" / cell / "eval" / "objectnav-shift.json").unlink()
    fake_eval.clear()
    run_study(dataclasses.replace(cfg, jobs=2))
    assert fake_eval == []  # nothing ran in this process
    for cell in ("seed-0", "seed-1"):
        result = json.loads((out / "runs" / "il-lstm" / cell / "eval" / "objectnav-shift.json").read_text())
        assert len(result["per_episode"]) == 2 and result["study"]["episodes"] == 2
    sessions = json.loads((out / "timings.json").read_text())["sessions"]
    assert [(s["trained"], s["evaluated"], s["jobs"]) for s in sessions] == [(2, 8, 1), (0, 2, 2)]
    assert "over 2 invocation(s), up to 2 cells at a time (`--jobs`)" in (out / "study.md").read_text()


def test_a_failed_cell_is_named_in_the_error(tiny_inputs, tmp_path, fake_eval):
    out = tmp_path / "study"
    cfg = dataclasses.replace(_config(tiny_inputs, out, steps=1), rows=("il-lstm",))
    run_study(cfg)
    broken = out / "runs" / "il-lstm" / "seed-1"
    (broken / "eval" / "pointnav-val.json").unlink()
    (broken / "last.pt").write_bytes(b"not a checkpoint")  # its evaluation cannot load the model
    with pytest.raises(EntlError, match=r"1 cell\(s\) failed: il-lstm seed-1 \(exit code 2\)"):
        run_study(dataclasses.replace(cfg, jobs=2))
    assert not (broken / "eval" / "pointnav-val.json").exists()
    session = json.loads((out / "timings.json").read_text())["sessions"][1]
    assert (session["trained"], session["evaluated"]) == (0, 0) and session["seconds"] > 0


def test_an_interrupted_training_still_counts_its_seconds(tiny_inputs, tmp_path, fake_eval, monkeypatch):
    import time

    real = entl.cli.main

    def interrupted(argv):  # the training is interrupted; the tokenizer's encode (a no-op) is real
        if argv[0] not in ("train", "baseline"):
            return real(argv)
        time.sleep(0.2)
        raise KeyboardInterrupt

    monkeypatch.setattr(entl.cli, "main", interrupted)
    out = tmp_path / "study"
    with pytest.raises(KeyboardInterrupt):
        run_study(dataclasses.replace(_config(tiny_inputs, out), rows=("il-lstm",)))
    assert json.loads((out / "runs" / "il-lstm" / "seed-0" / "cell.json").read_text())["train_seconds"] >= 0.2
    assert json.loads((out / "timings.json").read_text())["sessions"][0]["seconds"] >= 0.2


def test_an_invocation_interrupted_while_preparing_its_data_counts_its_seconds(tiny_inputs, tmp_path, monkeypatch):
    import time

    def interrupted(argv):  # the tokenizer's encode, the first stage run here, is interrupted
        time.sleep(0.2)
        raise KeyboardInterrupt

    monkeypatch.setattr(entl.cli, "main", interrupted)
    out = tmp_path / "study"
    with pytest.raises(KeyboardInterrupt):
        run_study(_config(tiny_inputs, out))
    assert json.loads((out / "timings.json").read_text())["sessions"][0]["seconds"] >= 0.2


def test_a_killed_parallel_study_records_its_cells_training_time(tiny_inputs, tmp_path):
    """SIGTERM to a --jobs 2 study: it stops its cells, each of which records its training
    seconds on the way out, and the invocation's timings are written."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "study"
    script = f"""
import dataclasses
from entl.study.presets import get_preset
from entl.study.runner import StudyConfig, run_study
preset = dataclasses.replace(get_preset("smoke"), steps=10**6, batch_size=2, warmup=1)
run_study(StudyConfig(preset=preset, out={str(out)!r}, seeds=2, rows=("il-lstm",), data={str(tiny_inputs["data"])!r},
                      val_data={str(tiny_inputs["data"])!r}, tokenizer={str(tiny_inputs["tokenizer"])!r}, quiet=True,
                      jobs=2))
"""
    # a session of its own, so that whatever happens no cell outlives the test
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        logs = [out / "runs" / "il-lstm" / cell / "metrics.jsonl" for cell in ("seed-0", "seed-1")]
        deadline = time.time() + 120
        while not all(p.exists() for p in logs) and time.time() < deadline and proc.poll() is None:
            time.sleep(0.5)
        assert all(p.exists() for p in logs), proc.stderr.read().decode()[-2000:] if proc.poll() is not None else ""
        proc.terminate()
        assert proc.wait(90) == 143
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass  # all gone, as they should be
    for cell in ("seed-0", "seed-1"):
        assert json.loads((out / "runs" / "il-lstm" / cell / "cell.json").read_text())["train_seconds"] > 0
    assert json.loads((out / "timings.json").read_text())["sessions"][0]["seconds"] > 0


def test_jobs_must_be_positive(tmp_path):
    with pytest.raises(ValueError, match="--jobs"):
        StudyConfig(preset=get_preset("smoke"), out=str(tmp_path), jobs=0)


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["study", "--out", str(tmp_path / "none"), "--aggregate-only"]) == 2
    assert main(["study", "--out", str(tmp_path / "x")]) == 2
    assert main(["study", "--preset", "smoke", "--rows", "entl,bogus", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3
    assert "no study_config.json" in err[0] and "--preset is required" in err[1] and "bogus" in err[2]


def test_study_of_another_preset_is_refused(tmp_path, capsys):
    out = tmp_path / "s"
    out.mkdir()
    (out / "study_config.json").write_text(json.dumps({"preset": {"name": "cpu"}, "rows": [], "seeds": 1}))
    assert main(["study", "--preset", "smoke", "--rows", "ppo", "--out", str(out)]) == 2
    assert "--preset cpu" in capsys.readouterr().err


@pytest.mark.expensive
def test_real_smoke_study(tmp_path):
    """The real thing at smoke size: collection, tokenizer, training and real evaluations (minutes)."""
    out = tmp_path / "smoke"
    assert main(["study", "--preset", "smoke", "--seeds", "2", "--rows", "entl,il-lstm", "--out", str(out),
                 "--quiet"]) == 0
    study = json.loads((out / "study.json").read_text())
    assert study["results"]["entl"]["n_seeds"] == 2 and study["results"]["il-lstm"]["n_seeds"] == 2
    assert study["results"]["entl"]["metrics"]["ssim_1step"]["n"] == 2
    assert study["sensitivity"]["data_orders"]["metrics"]["pointnav_val_success"]["n"] == 2


@pytest.mark.parametrize("preset", ["smoke", "cpu", "gpu"])
def test_every_row_trains_with_a_valid_command(preset, tmp_path):
    """Each row's training command parses (flags exist, values valid) without running it."""
    from entl.cli import build_parser
    from entl.study.presets import ROWS as ALL_ROWS
    from entl.study.runner import Study, ppo_frames

    p = get_preset(preset)
    study = Study(StudyConfig(preset=p, out=str(tmp_path), rows=tuple(ALL_ROWS)))
    study.train_dir, study.val_dir, study.tok = tmp_path / "train", tmp_path / "val", tmp_path / "tok.pt"
    parser = build_parser()
    for row, spec in ALL_ROWS.items():
        args = parser.parse_args(study.train_argv(row, 1, 2, tmp_path / row, resume=True))
        assert args.seed == 1 and args.resume
        if spec.kind == "ppo":
            assert args.kind == "ppo" and args.frames == ppo_frames(p) and args.task == "pointnav"
            assert args.obs == ("rgbd" if row == "ppo-rgbd" else None)  # None: the PPO default, rgb
            assert args.policy == ("lstm" if row == "ppo-lstm" else None)  # None: the PPO default, cnn
            continue
        assert args.data_seed == 2 and args.steps == p.steps and args.batch_size == p.batch_size
        if spec.kind == "entl":
            assert args.preset == (spec.model or p.model)
    no_hst = parser.parse_args(study.train_argv("entl-no-hst", 0, 0, tmp_path / "x", resume=False))
    assert no_hst.hst is False and no_hst.frame_loss_weight is None  # left out: the config's 1.0
    assert parser.parse_args(study.train_argv("entl-no-frame-loss", 0, 0, tmp_path / "x", False)).frame_loss_weight == 0
    assert parser.parse_args(study.train_argv("entl-latents", 0, 0, tmp_path / "x", False)).frame_input == "latents"
    pixels = parser.parse_args(study.train_argv("entl-pixels", 0, 0, tmp_path / "x", False))
    assert dict(pixels.set) == {"pixel_encoder": 16, "object_loss_weight": 1} and pixels.frame_input is None
    assert parser.parse_args(study.train_argv("entl", 0, 0, tmp_path / "x", False)).frame_input is None  # tokens


@pytest.mark.parametrize("preset", ["smoke", "cpu", "gpu"])
def test_randomized_appearance_is_for_the_train_tours_and_ppo_houses_not_the_val_tours(preset, tmp_path):
    """`entl study --randomize-appearance`: the train data (and PPO's train houses) with randomized
    textures and light; the val tours, which only the validation loss reads, keep val's own.
    Without it (the presets' default, and a study recorded before the setting existed) neither."""
    from entl.cli import build_parser
    from entl.study.presets import preset_from_dict
    from entl.study.runner import Study

    parser = build_parser()
    base = get_preset(preset)
    for p, want in ((dataclasses.replace(base, randomize_appearance=True), True), (base, False),
                    (preset_from_dict({k: v for k, v in dataclasses.asdict(base).items()
                                       if k != "randomize_appearance"}), False)):
        study = Study(StudyConfig(preset=p, out=str(tmp_path), rows=("entl", "ppo")))
        train = parser.parse_args(study.collect_argv("train", tmp_path / "train", p.train_frames))
        val = parser.parse_args(study.collect_argv("val", tmp_path / "val", p.val_frames))
        assert (train.split, train.frames, train.seed, train.keep_clear) == ("train", p.train_frames, 0, 0.3)
        assert train.randomize_appearance is want and val.randomize_appearance is False
        assert (val.split, val.frames, val.keep_clear, val.noise) == ("val", p.val_frames, 0.3, train.noise)
        ppo = parser.parse_args(study.train_argv("ppo", 0, 0, tmp_path / "ppo", resume=False))
        assert ppo.randomize_appearance is (True if want else None)  # None: PPO's default, the houses' own


def test_a_study_started_without_randomized_appearance_continues_without_it(tmp_path, capsys):
    """A study collects its data again (on another machine) as its first invocation did: one
    recorded without the setting (or before it existed) is not given randomized appearance by a
    later `--randomize-appearance`."""
    from entl.study.runner import Study

    p = get_preset("smoke")
    recorded = {k: v for k, v in dataclasses.asdict(p).items() if k != "randomize_appearance"}
    (tmp_path / "study_config.json").write_text(json.dumps({"preset": recorded, "rows": ["entl"], "seeds": 1}))
    study = Study(StudyConfig(preset=dataclasses.replace(p, randomize_appearance=True), out=str(tmp_path),
                              rows=("entl",)))
    study.train_dir, study.val_dir, study.tok = tmp_path / "train", tmp_path / "val", tmp_path / "tok.pt"
    study._record_config()
    assert "continues so" in capsys.readouterr().out
    assert not study.p.randomize_appearance and not study.cfg.preset.randomize_appearance
    assert "--randomize-appearance" not in study.collect_argv("train", study.train_dir, 10)
    assert json.loads((tmp_path / "study_config.json").read_text())["preset"]["randomize_appearance"] is False


def test_gpu_preset_gives_ppo_twenty_times_entls_frames():
    """The design's comparison: ENTL against PPO (RGB, RGB-D, recurrent) on at least 20x its frames of
    experience (the training set's frames, as the paper counts them)."""
    from entl.study.runner import ppo_frames

    p = get_preset("gpu")
    assert {"ppo", "ppo-rgbd", "ppo-lstm"} <= set(p.rows)
    assert ppo_frames(p) >= 20 * p.train_frames


def test_every_rows_evaluation_options_are_run_eval_keywords():
    """entl-pixels gates its ObjectNav Stop; each row's options are part of its settings and name
    keywords that run_eval takes (a misspelt one would fail only when the row is evaluated)."""
    import inspect

    from entl.eval.cli import run_eval
    from entl.study.presets import ROWS as ALL_ROWS
    from entl.study.runner import eval_settings

    params = set(inspect.signature(run_eval).parameters)
    for spec in ALL_ROWS.values():
        for _task, options in spec.eval_args:
            assert {k for k, _ in options} <= params, spec.name
    p = get_preset("cpu")
    assert eval_settings(p, "entl-pixels", "objectnav", "shift", p.steps)["options"] == {"stop_gate": 0.5}
    assert "options" not in eval_settings(p, "entl-pixels", "pointnav", "val", p.steps)


def test_a_run_counts_trained_by_its_checkpoint_not_by_its_log(tmp_path):
    """The trainers log the last step before its validation and save: a kill between them leaves
    the log ahead of the checkpoint, and the cell must then be resumed, not evaluated."""
    import torch

    from entl.study.runner import trained

    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text("".join(json.dumps({"step": s, "split": "train"}) + "\n" for s in (1500, 1600)))
    assert not trained(run, "entl", 1600)  # no checkpoint
    torch.save({"step": 1500}, run / "last.pt")
    assert not trained(run, "entl", 1600) and trained(run, "entl", 1500)
    torch.save({"step": 1600}, run / "last.pt")
    assert trained(run, "il-lstm", 1600)
    (run / "last.pt").write_bytes(b"torn")
    assert not trained(run, "entl", 1600)  # unreadable: resuming it says what is wrong


def test_a_ppo_run_counts_trained_by_the_frames_its_saved_model_has(tmp_path):
    import zipfile

    from entl.study.runner import trained

    run = tmp_path / "ppo"
    run.mkdir()
    (run / "metrics.jsonl").write_text(json.dumps({"frames": 4096}) + "\n")
    with zipfile.ZipFile(run / "last.zip", "w") as z:  # SB3's layout: the attributes as JSON under "data"
        z.writestr("data", json.dumps({"num_timesteps": 3840}))
    assert not trained(run, "ppo", 4096) and trained(run, "ppo", 3840)
    (run / "last.zip").write_bytes(b"not a zip")
    assert not trained(run, "ppo", 10)


def test_a_study_continued_with_another_tokenizer_is_refused(tiny_inputs, tmp_path, fake_eval):
    import torch

    from entl.tokenizer import Tokenizer

    out = tmp_path / "study"
    config = dataclasses.replace(_config(tiny_inputs, out, steps=1), rows=("il-lstm",))
    run_study(config)
    recorded = json.loads((out / "study_config.json").read_text())["tokenizer_hash"]
    assert recorded == Tokenizer.load(tiny_inputs["tokenizer"]).hash
    other = Tokenizer.load(tiny_inputs["tokenizer"])
    with torch.no_grad():
        next(other.model.parameters()).mul_(1.01)
    other._hash = None
    other.save(tmp_path / "other.pt")
    with pytest.raises(EntlError, match="not the tokenizer this study's cells were trained on"):
        run_study(dataclasses.replace(config, tokenizer=str(tmp_path / "other.pt")))
    assert json.loads((out / "study_config.json").read_text())["tokenizer_hash"] == recorded


def test_a_parallel_study_says_how_far_its_running_cells_are(tmp_path):
    """With --jobs > 1 the cells print nothing: the study's line names each one's step, PPO's frames,
    or its evaluations."""
    from entl.study.runner import Study

    p = dataclasses.replace(get_preset("smoke"), steps=40)
    study = Study(StudyConfig(preset=p, out=str(tmp_path), rows=("entl", "ppo")))
    run = tmp_path / "runs" / "entl" / "seed-0"
    run.mkdir(parents=True)
    assert study.cell_progress("entl", 0, 0) == "entl seed-0 step 0/40"
    (run / "metrics.jsonl").write_text('{"step": 10, "split": "train"}\n{"step": 20, "split": "val"}\n{"step": 3')
    assert study.cell_progress("entl", 0, 0) == "entl seed-0 step 20/40"
    (run / "metrics.jsonl").write_text('{"step": 40, "split": "train"}\n')
    (run / "eval").mkdir()
    (run / "eval" / "pointnav-val.json").write_text("{}")
    assert study.cell_progress("entl", 0, 0) == f"entl seed-0 evaluating (1/{len(eval_plan('entl'))} done)"
    ppo = tmp_path / "runs" / "ppo" / "seed-1"
    ppo.mkdir(parents=True)
    (ppo / "metrics.jsonl").write_text('{"frames": 64}\n')
    from entl.study.runner import ppo_frames

    assert study.cell_progress("ppo", 1, 1) == f"ppo seed-1 frames 64/{ppo_frames(p)}"


def test_study_cli_randomize_appearance_sets_the_preset(monkeypatch, tmp_path):
    import entl.study.runner

    seen = []
    monkeypatch.setattr(entl.study.runner, "run_study", seen.append)
    for flags, want in (([], False), (["--randomize-appearance"], True)):
        assert main(["study", "--preset", "smoke", "--out", str(tmp_path), *flags]) == 0
        assert seen[-1].preset.randomize_appearance is want
