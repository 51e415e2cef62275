"""``entl model info``: JSON with parameter counts; paper preset at 96M ± 10%."""

import json

from entl.cli import main


def test_model_info_json(capsys):
    assert main(["model", "info", "--preset", "entl-100m", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["config"]["image_tokens"] == 256 and info["config"]["vocab_size"] == 16384
    assert abs(info["params"] - 96e6) <= 9.6e6
    parts = ("embeddings", "encoder", "pose_head", "action_head", "frame_head")
    assert sum(info[k] for k in parts) == info["params"]


def test_model_info_bad_preset(capsys):
    assert main(["model", "info", "--preset", "entl-7b"]) == 2
    assert "valid: entl-micro, entl-tiny" in capsys.readouterr().err


def test_model_info_overrides(capsys):
    assert main(["model", "info", "--preset", "entl-100m", "--image-tokens", "16", "--vocab-size", "1024", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["config"]["image_tokens"] == 16 and info["tokens_per_frame"] == 27


def test_model_info_of_a_pixel_reading_model_counts_its_encoder():
    from entl.model.cli import info

    plain, motion = info("entl-tiny"), info("entl-tiny", motion_encoder=8)  # built on the meta device
    assert motion["params"] > plain["params"] and motion["train_flops_per_frame"] > plain["train_flops_per_frame"]
