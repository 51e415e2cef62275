"""A study's record (``entl study --export``): what it holds and leaves out, a study continued from
it in a new directory without retraining or re-evaluating its finished cells, and the data
fingerprint that says when the data collected there differ from those the cells trained on."""

import dataclasses
import json
import shutil

import numpy as np
import pytest

from entl.cli import main
from entl.errors import EntlError
from entl.study.presets import get_preset
from entl.study.record import check_data, compare_fingerprints, dataset_fingerprint, export_study
from entl.study.runner import StudyConfig, run_study
from entl.study.status import study_status


def _config(tiny_inputs, out):
    preset = dataclasses.replace(get_preset("smoke"), steps=2, batch_size=2, warmup=1)
    return StudyConfig(preset=preset, out=str(out), seeds=2, rows=("entl", "il-lstm"), data=str(tiny_inputs["data"]),
                       val_data=str(tiny_inputs["data"]), tokenizer=str(tiny_inputs["tokenizer"]), quiet=True)


def _trainings(calls):
    return [a for a in calls if a[0] in ("train", "baseline")]


def _copy_with_one_pixel_changed(src, dst):
    import zarr

    shutil.copytree(src, dst)
    rgb = zarr.open_group(str(dst / "shard-00000.zarr"), mode="r+")["rgb"]
    frame = np.asarray(rgb[3])
    frame[0, 0, 0] ^= 1
    rgb[3] = frame
    manifest = json.loads((dst / "manifest.json").read_text())  # as a collection that wrote these bytes
    manifest["shards"][0]["checksum"] = "other bytes"
    (dst / "manifest.json").write_text(json.dumps(manifest))
    return dst


def test_fingerprint_is_of_the_decoded_arrays_and_names_what_differs(tiny_inputs, tmp_path):
    data = tiny_inputs["data"]
    a = dataset_fingerprint(data)
    assert list(a) == ["shard-00000.zarr"] and {"rgb", "action", "pose", "episode_ends"} <= set(a["shard-00000.zarr"]["arrays"])
    assert compare_fingerprints({"train": a}, {"train": dataset_fingerprint(data)}) == []
    # one pixel changed: its shard's rgb differs, nothing else
    other = _copy_with_one_pixel_changed(data, tmp_path / "other")
    b = dataset_fingerprint(other)
    assert compare_fingerprints({"train": a}, {"train": b}) == ["train/shard-00000.zarr: rgb"]
    assert compare_fingerprints({"train": a}, {"train": {}}) == ["train/shard-00000.zarr: not collected here"]
    # a shard whose stored checksum is known is not decoded again: its recorded hashes are kept
    known = {"shard-00000.zarr": {**a["shard-00000.zarr"], "arrays": {"rgb": "recorded"}}}
    assert dataset_fingerprint(data, known)["shard-00000.zarr"]["arrays"] == {"rgb": "recorded"}


def test_check_data_records_once_and_then_reports(tiny_inputs, tmp_path):
    data = tiny_inputs["data"]
    out = tmp_path / "study"
    out.mkdir()
    assert check_data(out, {"train": data}) == []
    first = (out / "data_fingerprint.json").read_text()
    assert check_data(out, {"train": data}) == []
    other = _copy_with_one_pixel_changed(data, tmp_path / "other")
    assert check_data(out, {"train": other}) == ["train/shard-00000.zarr: rgb"]
    assert (out / "data_fingerprint.json").read_text() == first  # the first cells' data stay the record


def test_a_study_continues_from_its_record_without_redoing_finished_cells(tiny_inputs, tmp_path, fake_eval, calls):
    out = tmp_path / "study"
    run_study(_config(tiny_inputs, out))
    metrics = {r: v["metrics"] for r, v in json.loads((out / "study.json").read_text())["results"].items()}
    # one cell loses an evaluation: it is left out of the record, and the continuation redoes it
    (out / "runs" / "il-lstm" / "seed-1" / "eval" / "objectnav-shift.json").unlink()
    rec = tmp_path / "rec"
    assert main(["study", "--out", str(out), "--export", str(rec)]) == 0
    record = json.loads((rec / "record.json").read_text())
    assert "runs/il-lstm/seed-1" in record["left_out"] and len(record["cells"]) == 5
    files = {str(p.relative_to(rec)) for p in rec.rglob("*") if p.is_file()}
    assert not [f for f in files if f.endswith((".pt", ".zip")) and f != "tokenizer.pt"]  # no checkpoints
    assert not [f for f in files if "tfevents" in f] and "data_fingerprint.json" in files
    assert "runs/entl/seed-0/eval/pointnav-val.json" in files and "runs/entl/seed-0/metrics.jsonl" in files
    assert not any(f.startswith("runs/il-lstm/seed-1") for f in files)
    # the tables of the finished cells are written into the record: il-lstm has one seed there
    tables = json.loads((rec / "study.json").read_text())["results"]
    assert tables["il-lstm"]["n_seeds"] == 1 and tables["entl"]["n_seeds"] == 2 and "study.md" in files
    assert record["bytes"] < 2e6

    again = tmp_path / "again"
    shutil.copytree(rec, again)
    assert study_status(again)["done"] == 5  # finished without checkpoints
    calls.clear()
    fake_eval.clear()
    run_study(_config(tiny_inputs, again))
    trained = _trainings(calls)
    assert len(trained) == 1 and trained[0][trained[0].index("--out") + 1].endswith("il-lstm/seed-1")
    assert {c[1:3] for c in fake_eval} == {("pointnav", "val"), ("pointnav", "shift"), ("objectnav", "val"),
                                           ("objectnav", "shift")}
    results = json.loads((again / "study.json").read_text())["results"]
    assert {r: v["metrics"] for r, v in results.items()} == metrics
    timings = json.loads((again / "timings.json").read_text())["sessions"]
    assert len(timings) == 2 and "data_differs" not in timings[-1]

    # a carried cell that the plan asks more of has no checkpoint: it trains again from scratch, and
    # the results of the training that is gone are set aside, not mixed with the new one's
    cell = again / "runs" / "entl" / "seed-0"
    (cell / "eval" / "frames-val.json").unlink()  # as a plan that grew by an evaluation
    before = {p.name for p in (cell / "eval").glob("*.json")}
    calls.clear()
    fake_eval.clear()
    run_study(_config(tiny_inputs, again))
    trained = _trainings(calls)
    assert len(trained) == 1 and "--resume" not in trained[0] and trained[0][trained[0].index("--out") + 1] == str(cell)
    assert {p.name for p in (cell / "eval-before-retrain").glob("*.json")} == before | {"cell.json"}
    from entl.study.runner import eval_plan

    assert len(fake_eval) == len(eval_plan("entl")) and {c[0] for c in fake_eval} == {str(cell)}

    # an export replaces an earlier record, and nothing else
    assert export_study(again, rec)["left_out"] == []
    assert not (tmp_path / "rec.old").exists() and not (tmp_path / "rec.tmp").exists()
    # an export killed between its two renames left the earlier record aside: the next one finds it
    rec.rename(tmp_path / "rec.old")
    assert export_study(again, rec)["left_out"] == [] and (rec / "record.json").exists()
    assert not (tmp_path / "rec.old").exists()
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "x.txt").write_text("mine")
    with pytest.raises(EntlError, match="not a study record"):
        export_study(again, tmp_path / "notes")
    with pytest.raises(EntlError, match="inside the study"):
        export_study(again, again / "rec")
    # the tokenizer the cells read cannot be found: no record, rather than one that cannot be continued
    config = json.loads((again / "study_config.json").read_text())
    (again / "study_config.json").write_text(json.dumps({**config, "tokenizer": str(tmp_path / "gone.pt")}))
    (again / "tokenizer.pt").unlink()  # the copy the record brought
    with pytest.raises(EntlError, match="tokenizer"):
        export_study(again, tmp_path / "rec2")
    assert not (tmp_path / "rec2").exists() and not (tmp_path / "rec2.tmp").exists()


def test_export_refuses_other_modes(tmp_path, capsys):
    assert main(["study", "--out", str(tmp_path), "--export", str(tmp_path / "r"), "--status"]) == 2
    assert "--export only copies" in capsys.readouterr().err
    assert main(["study", "--out", str(tmp_path / "none"), "--export", str(tmp_path / "r")]) == 2
    assert "holds no study" in capsys.readouterr().err


def test_record_is_kept_up_to_date_after_each_cell(tiny_inputs, tmp_path, fake_eval, monkeypatch):
    import entl.study.record

    seen, real = [], entl.study.record.export_study

    def spy(out, dest):
        seen.append(len(real(out, dest)["cells"]))
        return {}

    monkeypatch.setattr(entl.study.record, "export_study", spy)
    rec = tmp_path / "rec"
    run_study(dataclasses.replace(_config(tiny_inputs, tmp_path / "study"), rows=("il-lstm",), record=str(rec)))
    assert seen == [1, 2, 2]  # after each of the two cells, then with the tables
    assert (rec / "study.md").exists() and len(json.loads((rec / "record.json").read_text())["cells"]) == 2

