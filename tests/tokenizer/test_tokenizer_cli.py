"""``entl tokenizer ...`` and ``entl bench tokenizer`` end to end through ``entl.cli.main``."""

import json

from entl.cli import main


def test_train_eval_encode_recon(tmp_path, capsys, make_ds):
    data = make_ds(tmp_path / "ds", episodes=3, length=10, res=64)
    tok = tmp_path / "tok.pt"
    assert main(["tokenizer", "train", "--data", str(data), "--out", str(tok), "--preset", "quick",
                 "--steps", "2", "--batch-size", "4", "--no-progress"]) == 0
    assert tok.is_file() and (tmp_path / "tok.pt.ckpt").is_file() and (tmp_path / "tok.pt.logs").is_dir()

    out = tmp_path / "eval.json"
    assert main(["tokenizer", "eval", "--tokenizer", str(tok), "--data", str(data), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    for key in ("psnr", "ssim", "codebook_usage", "perplexity", "baseline_repeat_last_ssim"):
        assert isinstance(result[key], float), key
    assert result["frames"] == 9  # the held-out episode, less its first frame

    capsys.readouterr()
    assert main(["tokenizer", "encode", "--tokenizer", str(tok), "--data", str(data)]) == 0
    assert "wrote" in capsys.readouterr().out
    assert main(["tokenizer", "encode", "--tokenizer", str(tok), "--data", str(data)]) == 0
    assert "up to date" in capsys.readouterr().out

    png = tmp_path / "grid.png"
    assert main(["tokenizer", "recon", "--tokenizer", str(tok), "--data", str(data), "--out", str(png),
                 "--n", "4"]) == 0
    import imageio.v3 as iio

    img = iio.imread(png)
    assert img.shape == ((2 * 64 + 3 * 2) * 2, (4 * 64 + 5 * 2) * 2, 3)  # 64px tiles, 2px gutters, upscaled 2x


def test_bad_checkpoint_is_one_line_error(tmp_path, capsys, make_ds):
    data = make_ds(tmp_path / "ds", episodes=2, length=4, res=64)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00" * 100)
    assert main(["tokenizer", "eval", "--tokenizer", str(bad), "--data", str(data)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("entl tokenizer: error:") and "truncated" in err and "\n" not in err


def test_bad_steps_and_missing_data(tmp_path, capsys):
    assert main(["tokenizer", "train", "--data", str(tmp_path), "--out", str(tmp_path / "t.pt"),
                 "--steps", "0"]) == 2
    assert "--steps must be at least 1" in capsys.readouterr().err
    assert main(["tokenizer", "train", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "t.pt")]) == 2
    assert "not an ENTL dataset" in capsys.readouterr().err


def test_bench_runs_small(capsys):
    assert main(["bench", "tokenizer", "--json", "--presets", "quick", "--frames", "2", "--repeats", "1"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["quick_fp32_encode_fps"] > 0 and result["quick_bf16_decode_fps"] > 0
    assert result["machine"]["cores"] >= 1  # every benchmark says where it ran
    assert result["options"]["frames"] == 2 and result["options"]["repeats"] == 1  # and what it timed


def test_object_frames_one_per_category_alone_in_view():
    import numpy as np

    from entl.tokenizer.recon import object_frames

    vis = np.zeros((10, 3), bool)
    vis[[1, 4, 7], 0] = True   # category 0 alone at 1, 4, 7: the middle one is 4
    vis[5, [1, 2]] = True      # two at once: no category's frame
    vis[8, 2] = True
    frames, cats = object_frames(vis, np.arange(10), n=8)
    assert frames.tolist() == [4, 8] and cats == [0, 2]
    assert object_frames(vis, np.arange(10), n=1)[1] == [0]
    assert object_frames(vis, np.arange(6), n=8)[0].tolist() == [4]  # only the frames of the index


def test_recon_objects_names_the_columns(tokenized, tmp_path, capsys):
    png = tmp_path / "objects.png"
    args = ["tokenizer", "recon", "--tokenizer", str(tokenized["tokenizer"]), "--data", str(tokenized["data"]),
            "--out", str(png), "--objects", "--split", "all"]
    assert main(args) == 0
    out = capsys.readouterr().out
    from entl.envs.house import CATEGORY_NAMES

    assert out.startswith(f"{png}: columns ") and set(out.split("columns ")[1].strip().split(", ")) <= set(CATEGORY_NAMES)
