"""Strict JSON on disk: a mean over no episodes or an interval over one is NaN in Python and
``null`` in the results, records, configs and printouts the stages write, so that strict readers
(jq, a browser) parse them; a training log's line holds a diverged step's NaN loss as ``null``. Logs
that a kill cut short, and writers that fail, leave nothing half-written behind."""

import json
import math

import numpy as np
import pytest

from entl.eval.cli import write_result
from entl.fileio import atomic_write_json, json_safe, to_json


def _strict(text):
    def refuse(name):
        raise ValueError(f"bare {name} in JSON")
    return json.loads(text, parse_constant=refuse)


def test_non_finite_floats_become_null_at_any_depth():
    obj = {"a": float("nan"), "b": [1.0, float("inf"), (float("-inf"), 2)], "c": {"d": np.float32("nan")},
           "e": np.float64(0.25), "f": np.int64(3), "g": "nan", "h": None, "i": True}
    assert json_safe(obj) == {"a": None, "b": [1.0, None, [None, 2]], "c": {"d": None}, "e": 0.25, "f": 3,
                              "g": "nan", "h": None, "i": True}
    assert _strict(to_json(obj))["b"] == [1.0, None, [None, 2]]
    assert type(json_safe(np.int64(3))) is int and type(json_safe(np.float32(0.5))) is float


def test_an_evaluation_with_one_episode_writes_strict_json(tmp_path):
    # one episode: the success interval is undefined, and no stop was reached
    result = {"task": "pointnav", "success": 1.0, "success_ci95": float("nan"),
              "distance_to_goal": float("nan"), "examples": [object()]}
    write_result(result, tmp_path / "sub" / "r.json")
    loaded = _strict((tmp_path / "sub" / "r.json").read_text())
    assert loaded == {"task": "pointnav", "success": 1.0, "success_ci95": None, "distance_to_goal": None}
    assert not list((tmp_path / "sub").glob("*.tmp"))
    assert math.isnan(result["success_ci95"])  # the caller's dict is left as it was


def test_a_value_json_cannot_hold_is_still_refused(tmp_path):
    with pytest.raises(TypeError):
        atomic_write_json(tmp_path / "x.json", {"a": object()})
    assert not (tmp_path / "x.json").exists()


def test_a_torn_log_line_is_left_out_and_a_truncated_log_is_rewritten_whole(tmp_path):
    from entl.fileio import read_jsonl, truncate_jsonl

    log = tmp_path / "metrics.jsonl"
    assert read_jsonl(log) == []
    log.write_text('{"step": 1}\n{"step": 2}\n[3]\n{"step": 3, "frames": 30}\n{"step": 4, "spl')
    assert read_jsonl(log) == [{"step": 1}, {"step": 2}, {"step": 3, "frames": 30}]
    truncate_jsonl(log, 2)
    assert read_jsonl(log) == [{"step": 1}, {"step": 2}] and log.read_text().endswith("}\n")
    log.write_text('{"frames": 10}\n{"frames": 20}\n{"frames": 3')
    truncate_jsonl(log, 15, key="frames")  # PPO's log counts frames
    assert read_jsonl(log) == [{"frames": 10}]
    assert not list(tmp_path.glob("*.tmp"))


def test_a_writer_that_fails_leaves_neither_a_file_nor_its_temporary(tmp_path):
    from entl.fileio import atomic_path

    target = tmp_path / "fig.png"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            assert tmp.suffix == ".png" and tmp.parent == tmp_path  # writers pick the format by the suffix
            tmp.write_bytes(b"half")
            raise RuntimeError("killed")
    assert target.read_bytes() == b"old" and list(tmp_path.iterdir()) == [target]
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new" and list(tmp_path.iterdir()) == [target]


def test_a_diverged_loss_is_logged_as_null_and_the_curves_skip_it(tmp_path):
    from entl.baselines.train import _log as baseline_log
    from entl.fileio import read_jsonl
    from entl.report.figures import training_curves
    from entl.train.trainer import _log as entl_log

    class Board:  # TensorBoard keeps the float as it is
        def __init__(self):
            self.scalars = []

        def add_scalar(self, tag, value, step):
            self.scalars.append((tag, value, step))

    board, log = Board(), tmp_path / "metrics.jsonl"
    with open(log, "w") as f:
        entl_log(f, board, {"step": 1, "split": "train", "loss": 2.0, "pose": 1.0, "action": 0.5, "frame": 0.5})
        entl_log(f, board, {"step": 2, "split": "train", "loss": float("nan"), "pose": float("inf"),
                           "action": 0.4, "frame": 0.4})
        baseline_log(f, {"step": 3, "split": "train", "loss": float("nan")})
    lines = log.read_text().splitlines()
    assert [_strict(ln)["loss"] for ln in lines] == [2.0, None, None] and _strict(lines[1])["pose"] is None
    assert len(read_jsonl(log)) == 3 and math.isnan(dict(((t, st), v) for t, v, st in board.scalars)["train/loss", 2])
    assert training_curves(tmp_path, tmp_path / "curves.png").stat().st_size > 0
