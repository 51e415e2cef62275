"""``entl study --status``: cell states and the time left, from a hand-built study directory."""

import dataclasses
import json

import pytest

import entl.study.status as status_mod
from entl.cli import main
from entl.errors import EntlError
from entl.study.presets import PRESETS
from entl.study.runner import eval_plan, eval_settings
from entl.study.status import render_status, study_status

SMOKE = PRESETS["smoke"]  # 4 steps of batch 2 on entl-tiny's 16-frame windows: 128 frames a cell


def _run(out, row, cell, step=None, rate=None, evals=(), eval_seconds=None, grid=True, saved=None):
    """A cell logged up to ``step``, its checkpoint saved at ``saved`` (default: that step)."""
    import torch

    run = out / "runs" / row / cell
    (run / "eval").mkdir(parents=True)
    if step is not None:
        torch.save({"step": step if saved is None else saved}, run / "last.pt")
        lines = [{"step": s, "split": "train", "frames_per_s": rate} for s in range(1, step + 1)]
        (run / "metrics.jsonl").write_text("".join(json.dumps(ln) + "\n" for ln in lines))
    for task, split in evals:
        result = {"study": eval_settings(SMOKE, row, task, split, SMOKE.steps)}
        (run / "eval" / f"{task}-{split}.json").write_text(json.dumps(result))
    if eval_seconds:
        (run / "cell.json").write_text(json.dumps({"eval_seconds": eval_seconds}))


@pytest.fixture
def study(tmp_path):
    out = tmp_path / "study"
    out.mkdir()
    (out / "study_config.json").write_text(json.dumps({
        "preset": dataclasses.asdict(SMOKE), "rows": ["entl", "il-lstm", "entl-10m"],
        "invocation_rows": ["entl", "il-lstm", "entl-micro"], "seeds": 2, "tokenizer": str(tmp_path / "none.pt")}))
    (out / "timings.json").write_text(json.dumps({"sessions": [{"seconds": 3600.0, "jobs": 1},
                                                               {"seconds": 1800.0, "jobs": 2}]}))
    plan = eval_plan("entl")
    _run(out, "entl", "seed-0", step=4, rate=10.0, evals=plan,
         eval_seconds={f"{t}-{s}": 5.0 for t, s in plan})  # done; each evaluation took 5 s
    _run(out, "entl", "seed-1", step=2, rate=8.0)  # half trained: 64 frames left at 8 frames/s
    return out


def test_status_states_and_time_left(study, monkeypatch):
    monkeypatch.setattr(status_mod, "_flops_per_frame", lambda model, tok: {"entl-tiny": 4.0, "entl-micro": 1.0}[model])
    s = study_status(study)
    cells = {(c["row"], c["cell"]): c for c in s["cells"]}
    # the invocation's rows, not every row the study ever ran: entl-10m is not planned any more
    assert sorted({r for r, _ in cells}) == ["entl", "entl-micro", "il-lstm"]
    assert len(cells) == 4 + 2 + 2 and s["done"] == 1 and s["jobs"] == 2 and s["wall_seconds_so_far"] == 5400.0
    assert cells["entl", "seed-0"]["seconds_left"] == 0.0
    # 64 frames at its own 8 frames/s, then seven evaluations of 5 s
    assert cells["entl", "seed-1"]["seconds_left"] == pytest.approx(64 / 8 + 7 * 5)
    # a queued sensitivity cell: the row's median rate (9), its five val evaluations
    assert cells["entl", "model-0-data-1"]["seconds_left"] == pytest.approx(128 / 9 + 5 * 5)
    assert cells["entl", "model-0-data-1"]["evals_planned"] == 5
    # entl-micro has a quarter of the FLOPs per frame: four times the entl row's rate
    assert cells["entl-micro", "seed-0"]["seconds_left"] == pytest.approx(128 / 36 + 7 * 5)
    # nothing measured for the baseline: named, not guessed
    assert cells["il-lstm", "seed-0"]["seconds_left"] is None and s["not_estimated"] == ["il-lstm"]
    known = sum(c["seconds_left"] for c in s["cells"] if c["seconds_left"] is not None)
    assert s["cell_seconds_left"] == pytest.approx(known) and s["wall_seconds_left"] == pytest.approx(known / 2)
    text = render_status(s)
    assert "8 cells, 1 done" in text and "trained 50% (training now)" in text and "queued" in text
    assert "plus the rows not yet measured: il-lstm" in text and "at --jobs 2" in text


def test_the_time_left_counts_the_validation_and_saving_finished_cells_took(study, monkeypatch):
    monkeypatch.setattr(status_mod, "_flops_per_frame", lambda model, tok: None)
    info = json.loads((study / "runs/entl/seed-0/cell.json").read_text())
    # its 128 frames at 10 frames/s are 12.8 s of steps; the cell trained for 19.2 s in all
    (study / "runs/entl/seed-0/cell.json").write_text(json.dumps({**info, "train_seconds": 19.2}))
    cells = {(c["row"], c["cell"]): c for c in study_status(study)["cells"]}
    assert cells["entl", "seed-1"]["seconds_left"] == pytest.approx(64 / 8 * 1.5 + 7 * 5)
    # a cell resumed in a later invocation counts only that one's seconds: never below the steps' own time
    (study / "runs/entl/seed-0/cell.json").write_text(json.dumps({**info, "train_seconds": 2.0}))
    cells = {(c["row"], c["cell"]): c for c in study_status(study)["cells"]}
    assert cells["entl", "seed-1"]["seconds_left"] == pytest.approx(64 / 8 + 7 * 5)


def test_status_names_bf16_cells_that_would_resume_emulated(study, monkeypatch):
    monkeypatch.setattr(status_mod, "_flops_per_frame", lambda model, tok: None)
    for cell in ("seed-0", "seed-1"):  # both trained in bf16; seed-1 stopped half-way
        (study / "runs" / "entl" / cell / "config.json").write_text(json.dumps({"train": {"precision": "bf16"}}))
    import entl.precision

    monkeypatch.setattr(entl.precision, "cpu_has_native_bf16", lambda: True)
    assert study_status(study)["resumes_emulated"] == [] and "warning" not in render_status(study_status(study))
    monkeypatch.setattr(entl.precision, "cpu_has_native_bf16", lambda: False)
    s = study_status(study)
    assert s["resumes_emulated"] == ["entl/seed-1"]  # the finished cell needs no more training
    assert "entl/seed-1" in render_status(s) and "delete those cells' directories" in render_status(s)


def test_status_through_the_cli_and_without_a_study(study, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(status_mod, "_flops_per_frame", lambda model, tok: None)  # no FLOPs: micro not estimated
    assert main(["study", "--out", str(study), "--status"]) == 0
    out = capsys.readouterr().out
    assert "seed-0" in out and "done" in out and "entl-micro, il-lstm" in out
    with pytest.raises(EntlError, match="no study_config.json"):
        study_status(tmp_path / "nothing")


def test_status_judges_training_by_the_checkpoint_and_plans_this_invocations_seeds(study, monkeypatch):
    """A log that reached the last step before the final save was written: not trained (the
    runner trains it again); a study run with --seeds 1 after --seeds 2 plans one seed."""
    monkeypatch.setattr(status_mod, "_flops_per_frame", lambda model, tok: None)
    _run(study, "il-lstm", "seed-0", step=SMOKE.steps, rate=8.0, saved=SMOKE.steps - 2)
    _run(study, "il-lstm", "seed-1", step=SMOKE.steps, rate=8.0)
    cells = {(c["row"], c["cell"]): c for c in study_status(study)["cells"]}
    assert cells["il-lstm", "seed-0"]["trained"] is False and cells["il-lstm", "seed-1"]["trained"] is True
    config = json.loads((study / "study_config.json").read_text())
    (study / "study_config.json").write_text(json.dumps({**config, "invocation_seeds": 1}))
    assert {c["cell"] for c in study_status(study)["cells"] if c["row"] == "il-lstm"} == {"seed-0"}
