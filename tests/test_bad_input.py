"""Bad input reads as one clear line (exit 2), said before any work: counts below 1, a device
the machine lacks, an output path that cannot become a file, damaged manifests, study settings,
results and checkpoints. In process (``entl.cli.main``), so each case costs milliseconds."""

import json

import pytest
import torch

from entl.cli import main
from entl.model.config import ENTLConfig


def fails(capsys, *argv) -> str:
    """Run ``entl argv``; it must exit 2 (argparse's exit for a bad flag, ``"-parse"`` first, or
    the CLI's for bad input) with its error on the last line of stderr, which is returned."""
    if argv[0] == "-parse":
        with pytest.raises(SystemExit) as exc:
            main(list(argv[1:]))
        code = exc.value.code
    else:
        code = main(list(argv))
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err and "Traceback" not in "".join(err)
    return err[-1]


@pytest.mark.parametrize("flag", ["--threads", "--log-every", "--save-every", "--val-every", "--keep-every"])
def test_counts_below_one_are_refused_by_name(capsys, flag):
    msg = fails(capsys, "-parse", "train", "--data", "d", "--out", "o", flag, "0")
    assert f"argument {flag}: must be at least 1, got 0" in msg
    assert "expected a whole number, got 'x'" in fails(capsys, "-parse", "eval", "--agent", "random",
                                                        "--task", "pointnav", "--threads", "x")
    assert "must be 0 or more, got -1" in fails(capsys, "-parse", "eval", "--agent", "random", "--task", "pointnav",
                                                "--temperature", "-1")
    assert "no training run at" in fails(capsys, "report", "/nonexistent/run", "--out", "/tmp/r")


def test_devices_the_machine_lacks(capsys, tmp_path):
    msg = fails(capsys, "tokenizer", "train", "--data", str(tmp_path), "--out", str(tmp_path / "t.pt"),
                "--device", "nosuch")
    assert "unknown --device 'nosuch'" in msg
    if not torch.cuda.is_available():
        msg = fails(capsys, "tokenizer", "train", "--data", str(tmp_path), "--out", str(tmp_path / "t.pt"),
                    "--device", "cuda")
        assert "no CUDA GPU" in msg and "--device cpu" in msg


def test_outputs_that_cannot_become_files_are_refused_before_the_work(capsys, tmp_path):
    # the tokenizer's --out is a directory: refused before training, not after it
    assert "is a directory" in fails(capsys, "tokenizer", "train", "--data", str(tmp_path), "--out", str(tmp_path))
    note = tmp_path / "note.txt"
    note.write_text("x")
    msg = fails(capsys, "eval", "--agent", "random", "--task", "pointnav", "--episodes", "1", "--json",
                str(note / "r.json"))
    assert f"{note} is a file, not a directory" in msg
    assert "is a directory" in fails(capsys, "eval", "--agent", "random", "--task", "pointnav", "--episodes", "1",
                                     "--json", str(tmp_path))
    for argv in (["collect", "--frames", "10"], ["study", "--preset", "smoke"], ["report", str(tmp_path)]):
        assert f"{note} is a file, not a directory" in fails(capsys, *argv, "--out", str(note))
    assert "is a file, not a directory" in fails(capsys, "eval", "--agent", "random", "--task", "pointnav",
                                                 "--maps", str(note))


def test_damaged_manifest_results_and_study_settings(capsys, tmp_path):
    ds = tmp_path / "ds"
    ds.mkdir()
    for manifest in ("{}", "[1]", '{"shards": [1]}'):
        (ds / "manifest.json").write_text(manifest)
        assert "is damaged" in fails(capsys, "data", "info", str(ds))
        assert "is damaged" in fails(capsys, "data", "verify", str(ds))
    ok = {"task": "pointnav", "split": "val", "noise": "none", "seed": 0, "episodes": 2,
          "per_episode": [{"success": True, "spl": 0.9, "house": 1}, {"success": False, "spl": 0.0, "house": 2}]}
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(ok))
    for bad in ("x", [None, None], ok["per_episode"][:1]):
        b.write_text(json.dumps({**ok, "per_episode": bad}))
        assert "per_episode list is not 2 episode records" in fails(capsys, "compare", str(a), str(b))
    study = tmp_path / "study"
    study.mkdir()
    (study / "study_config.json").write_text("{}")
    assert "is damaged" in fails(capsys, "study", "--out", str(study), "--aggregate-only")
    assert "is damaged" in fails(capsys, "study", "--out", str(study), "--status")
    msg = fails(capsys, "study", "--preset", "smoke", "--out", str(tmp_path / "new"), "--publish",
                str(tmp_path / "missing.md"))
    assert "--publish" in msg and not (tmp_path / "new").exists()  # refused before the study began


def test_a_training_checkpoint_given_as_tokenizer_and_a_damaged_collection(capsys, tmp_path, tokenized):
    import torch

    ckpt = tmp_path / "last.pt"
    torch.save({"model": {}, "optimizer": {}, "step": 1, "config": {}}, ckpt)
    msg = fails(capsys, "tokenizer", "eval", "--tokenizer", str(ckpt), "--data", str(tokenized["data"]))
    assert "it is a training checkpoint" in msg
    out = tmp_path / "ds"
    out.mkdir()
    (out / "collection.json").write_text("{not json")
    msg = fails(capsys, "collect", "--frames", "10", "--out", str(out))
    assert "collection.json is damaged" in msg and "another --out" in msg
    (out / "collection.json").unlink()
    (out / "notes.txt").write_text("mine")
    msg = fails(capsys, "collect", "--frames", "10", "--out", str(out))
    assert "is not empty (notes.txt) and holds no collection" in msg


def test_damaged_checkpoint_advice_fits_what_reads_it(capsys, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(b"not a checkpoint")
    msg = fails(capsys, "eval", "--agent", str(run), "--task", "pointnav", "--episodes", "1")
    assert "is damaged" in msg and "train it again" in msg and "--out" not in msg


def test_train_names_what_is_wrong_with_its_data_and_settings(capsys, tmp_path, tokenized):
    msg = fails(capsys, "train", "--data", str(tmp_path / "nothing"), "--tokenizer", str(tokenized["tokenizer"]),
                "--out", str(tmp_path / "r"))
    assert f"{tmp_path / 'nothing'} is not an ENTL dataset" in msg
    assert "expected KEY=VALUE, got 'd_model'" in fails(capsys, "-parse", "train", "--data", "d", "--out", "o",
                                                        "--set", "d_model")
    with pytest.raises(ValueError, match=r"d_model takes a whole number \(e.g. --set d_model=512\), got 'abc'"):
        ENTLConfig.preset("entl-tiny", d_model="abc")
    with pytest.raises(ValueError, match="takes true or false"):
        ENTLConfig.preset("entl-tiny", tie_frame_embedding=1)
    assert ENTLConfig.preset("entl-tiny", dropout=0).dropout == 0  # an int where a float goes is fine


def test_settings_that_would_be_ignored_or_misread(capsys, tmp_path):
    # learned-agent flags with the expert were silently ignored
    msg = fails(capsys, "eval", "--agent", "expert", "--task", "pointnav", "--pose-sensor", "gt", "--temperature", "1")
    assert "--pose-sensor, --temperature set a learned agent" in msg and "drop them" in msg
    assert "unknown --pose-sensor 'xx'; valid: none, gt" in fails(capsys, "eval", "--agent", "random", "--task",
                                                                 "pointnav", "--pose-sensor", "xx")
    assert "--stop-gate set a learned agent" in fails(capsys, "eval", "--agent", "random", "--task", "objectnav",
                                                      "--stop-gate", "0.5")
    assert "--task pointnav has none" in fails(capsys, "eval", "--agent", str(tmp_path), "--task", "pointnav",
                                              "--stop-gate", "0.5")
    assert "not --task frames" in fails(capsys, "eval", "--agent", str(tmp_path), "--task", "frames",
                                        "--stop-gate", "0.5")
    # --status ran alone whatever else was asked for
    assert "--status only reports" in fails(capsys, "study", "--out", str(tmp_path), "--status", "--aggregate-only")
    # step lists: 0 gave a KeyError after the timing
    assert "argument --ts: must be at least 1, got 0 (in '10,0')" in fails(capsys, "-parse", "bench", "agent",
                                                                          "--ts", "10,0")
    # sizes of 0: a late "no median for empty data", the preset's size taken silently, negative rates
    for flag in ("--steps", "--window", "--batch-size", "--joint-window"):
        assert "must be at least 1" in fails(capsys, "-parse", "bench", "train", flag, "0")
    assert "must be at least 1" in fails(capsys, "-parse", "bench", "sim", "--steps", "-5")
    assert "names no input" in fails(capsys, "tokenizer", "probe", "--tokenizer", "t.pt", "--data", str(tmp_path),
                                     "--val-data", str(tmp_path), "--inputs", ",")
    # --max-steps with the tours, which run until they have seen their house
    for steps in ("50", "300"):  # 300, the default, given is refused too
        assert "--max-steps is for --policy and --explore" in fails(capsys, "collect", "--frames", "10", "--out",
                                                                    str(tmp_path / "tours"), "--max-steps", steps)
    # a collection's root given where one of its splits is meant
    (tmp_path / "coll" / "train").mkdir(parents=True)
    (tmp_path / "coll" / "train" / "manifest.json").write_text(json.dumps({"shards": []}))
    msg = fails(capsys, "data", "verify", str(tmp_path / "coll"))
    assert "holds datasets, not one" in msg and str(tmp_path / "coll" / "train") in msg


def test_a_run_directory_of_another_kind_or_a_dataset_is_not_trained_into(capsys, tmp_path):
    """Training into another kind's run (or a dataset) overwrote its config.json beside its files;
    refused before any data is read. Advice never sends a run into a dataset."""
    ppo, entl_run, ds = tmp_path / "ppo", tmp_path / "entl", tmp_path / "ds"
    for d, files in ((ppo, {"config.json": {"kind": "ppo"}}), (entl_run, {"config.json": {"train": {}}}),
                     (ds, {"manifest.json": {"shards": []}})):
        d.mkdir()
        for name, obj in files.items():
            (d / name).write_text(json.dumps(obj))
    nothing = str(tmp_path / "nothing")
    for out, what in ((ppo, "a ppo run"), (ds, "a dataset")):
        msg = fails(capsys, "train", "--data", nothing, "--out", str(out))
        assert f"--out {out} holds {what}" in msg and "another --out" in msg
    assert "holds an ENTL run" in fails(capsys, "baseline", "train", "--kind", "il-lstm", "--data", nothing,
                                        "--tokenizer", nothing, "--out", str(entl_run))
    msg = fails(capsys, "baseline", "train", "--kind", "ppo", "--frames", "10", "--resume", "--out", str(entl_run))
    assert "holds an ENTL run" in msg and "without --resume" not in msg
    assert json.loads((ppo / "config.json").read_text()) == {"kind": "ppo"}  # untouched
    assert "--window is for the behaviour-cloning kinds" in fails(capsys, "baseline", "train", "--kind", "ppo",
                                                                 "--window", "8", "--out", str(tmp_path / "p2"))
    for flag in ("--no-hst", "--no-random-origin", "--random-origin"):  # named as given
        assert f"{flag} is for the behaviour-cloning kinds" in fails(capsys, "baseline", "train", "--kind", "ppo",
                                                                     flag, "--out", str(tmp_path / "p2"))
    msg = fails(capsys, "eval", "--agent", str(ds), "--task", "pointnav", "--episodes", "1")
    assert "holds a dataset" in msg and "entl train --out" not in msg


def test_a_missing_tokenizer_is_named_with_advice_the_command_can_follow(tmp_path):
    from entl.errors import EntlError
    from entl.rundir import run_tokenizer

    with pytest.raises(EntlError, match=r"tokenizer /no/tok.pt: no such file"):
        run_tokenizer("run", "/no/tok.pt", "/recorded.pt")
    with pytest.raises(EntlError, match=r"the tokenizer run was trained with \(/recorded.pt\) is missing; put it back"):
        run_tokenizer("run", None, "/recorded.pt")
    with pytest.raises(EntlError, match="is missing"):  # a directory is no tokenizer
        run_tokenizer("run", None, str(tmp_path))
    tok = tmp_path / "tok.pt"
    tok.write_bytes(b"x")
    assert run_tokenizer("run", None, str(tok)) == str(tok) == run_tokenizer("run", str(tok), "/moved.pt")


def test_counts_paths_and_flags_checked_before_the_work(capsys, tmp_path):
    for cmd in (["tokenizer", "eval"], ["tokenizer", "probe", "--val-data", "v"]):
        msg = fails(capsys, "-parse", *cmd, "--tokenizer", "t", "--data", "d", "--max-frames", "-5")
        assert "argument --max-frames: must be 0 or more, got -5" in msg
    assert "must be at least 1" in fails(capsys, "-parse", "bench", "tokenizer", "--frames", "-3")
    note = tmp_path / "note.txt"
    note.write_text("x")
    # refused before the frames are scored or the classifiers trained (the tokenizer is not even read)
    assert "is a directory" in fails(capsys, "tokenizer", "eval", "--tokenizer", str(note), "--data", str(tmp_path),
                                     "--json", str(tmp_path))
    assert "is a directory" in fails(capsys, "tokenizer", "probe", "--tokenizer", str(note), "--data", str(tmp_path),
                                     "--val-data", str(tmp_path), "--json", str(tmp_path))
    assert "give a file name ending in .png" in fails(capsys, "tokenizer", "recon", "--tokenizer", str(note),
                                                      "--data", str(tmp_path), "--out", str(tmp_path / "r.txt"))
    assert not list(tmp_path.glob("*.tmp"))
    # the expert's tours read no policy settings; a negative temperature was a greedy policy
    for flag, value in (("--temperature", "2"), ("--temperature", "0.5"), ("--expert-prob", "0.5"),
                        ("--expert-prob", "0")):
        assert f"{flag} is for --policy runs" in fails(capsys, "collect", "--frames", "10", "--out",
                                                       str(tmp_path / "c"), flag, value)
    from entl.data.collect import policy_settings

    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(b"x")
    with pytest.raises(ValueError, match="--temperature -4"):
        policy_settings(run, temperature=-4)
    # collection settings that are JSON but not an object
    c = tmp_path / "c2"
    c.mkdir()
    (c / "collection.json").write_text("[]")
    assert "collection.json is damaged" in fails(capsys, "collect", "--frames", "10", "--out", str(c))
    # the demo's learning rate was read only by its training stage, half an hour in
    assert "--lr -1.0: give a value > 0" in fails(capsys, "demo", "--lr", "-1", "--out", str(tmp_path / "demo"))
    assert not (tmp_path / "demo").exists()


def test_a_study_checks_the_datasets_it_is_given_before_collecting_the_others(capsys, tmp_path):
    (tmp_path / "empty").mkdir()
    msg = fails(capsys, "study", "--preset", "smoke", "--out", str(tmp_path / "st"), "--val-data",
                str(tmp_path / "empty"), "--quiet")
    assert "--val-data" in msg and "is not an ENTL dataset" in msg
    assert not (tmp_path / "st" / "data").exists()  # no training data collected first


def test_a_tokenizer_given_as_a_run_is_named_as_such(capsys, tokenized):
    msg = fails(capsys, "eval", "--agent", str(tokenized["tokenizer"]), "--task", "pointnav", "--episodes", "1")
    assert "is a tokenizer file (entl tokenizer train), not a run's checkpoint" in msg and "train it again" not in msg


def test_training_on_houses_that_evaluation_draws_from_is_refused(capsys, tmp_path, make_tokenized):
    """ENTL, the baselines and the tokenizer train on `train` collections only; a `val` one may be the
    validation data."""
    import shutil

    ds = make_tokenized(tmp_path / "t")
    val = tmp_path / "val"
    shutil.copytree(ds["data"], val)
    settings = json.loads((val / "collection.json").read_text())
    (val / "collection.json").write_text(json.dumps({**settings, "split": "val"}))
    tok, data = str(ds["tokenizer"]), str(ds["data"])
    said = f"--data {val} was collected on the 'val' houses"
    assert said in fails(capsys, "train", "--data", str(val), "--tokenizer", tok, "--out", str(tmp_path / "r"),
                         "--preset", "entl-tiny", "--steps", "1", "--quiet")
    assert "--extra-data" in fails(capsys, "train", "--data", data, "--extra-data", str(val), "--tokenizer", tok,
                                   "--out", str(tmp_path / "r"), "--preset", "entl-tiny", "--steps", "1", "--quiet")
    assert said in fails(capsys, "baseline", "train", "--kind", "il-lstm", "--data", str(val), "--tokenizer", tok,
                         "--out", str(tmp_path / "b"), "--steps", "1", "--quiet")
    assert said in fails(capsys, "tokenizer", "train", "--data", str(val), "--out", str(tmp_path / "tok.pt"),
                         "--preset", "quick", "--steps", "1", "--quiet")
    assert not (tmp_path / "r" / "last.pt").exists() and not (tmp_path / "tok.pt").exists()
    # as validation data it is read
    assert main(["baseline", "train", "--kind", "il-lstm", "--data", data, "--val-data", str(val), "--tokenizer", tok,
                 "--out", str(tmp_path / "b2"), "--steps", "1", "--window", "8", "--batch-size", "2",
                 "--quiet"]) == 0
