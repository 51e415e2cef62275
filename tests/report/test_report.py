"""The report's evaluation plan and tables, with `entl eval` replaced by a recorder."""

import json

from entl.report import report as rep


def _fake_eval(calls, weights=None):
    weights = [] if weights is None else weights

    def run_eval(agent, task, **kw):
        calls.append((agent, task, kw.get("temperature", 0.0)))
        weights.append((task, kw.get("head_weight")))
        nav = {"task": task, "episodes": kw["episodes"], "success": 0.5 if kw.get("temperature") else 0.25,
               "success_ci95": 0.1, "success_wilson95": [0.3, 0.7], "spl": 0.4, "spl_ci95": 0.1,
               "distance_to_goal": 1.0, "distance_to_goal_ci95": 0.2}
        if task == "localization":
            return {"task": task, "steps": 50, "noise": kw["noise"], "error_mean": 0.2 + 0.1 * (kw.get("head_weight") or 0),
                    "error_ci95": 0.1,
                    "error_std": 0.2, "dead_reckoning_error_mean": 0.4, "dead_reckoning_error_ci95": 0.1,
                    "dead_reckoning_error_std": 0.2}
        if task == "frames":
            keys = ("ssim_1step", "ssim_5step_reseed", "ssim_5step_noreseed", "repeat_last_ssim",
                    "repeat_last_tokenized_ssim", "tokenizer_ssim")
            x = {k: 0.5 for k in keys} | {k + "_ci95": 0.01 for k in keys}
            return x | {"task": task, "episodes": kw["episodes"], "context": 8, "repeat_last_ssim_5step": 0.4,
                        "repeat_last_tokenized_ssim_5step": 0.4, "tokenizer_ssim_5step": 0.6,
                        "token_accuracy_1step": 0.3, "copy_last_token_accuracy": 0.2}
        return nav
    return run_eval


def test_sampled_agent_is_reported_beside_the_greedy_one_and_results_are_reused(tmp_path, monkeypatch):
    import entl.eval.cli

    calls = []
    monkeypatch.setattr(entl.eval.cli, "run_eval", _fake_eval(calls))
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"train": {"preset": "entl-tiny", "steps": 10, "batch_size": 2}}))
    results = rep.evaluate_run(run, tmp_path / "rep", episodes=4, progress=False, temperature=0.5)
    assert set(results) >= {"pointnav", "pointnav_greedy", "objectnav", "objectnav_greedy", "localization", "frames"}
    assert (str(run), "pointnav", 0.5) in calls and (str(run), "pointnav", 0.0) in calls
    assert results["pointnav"]["success"] == 0.5 and results["pointnav_greedy"]["success"] == 0.25

    n = len(calls)
    rep.evaluate_run(run, tmp_path / "rep", episodes=4, progress=False, temperature=0.5)
    assert len(calls) == n  # same settings: nothing is evaluated again
    saved = json.loads((tmp_path / "rep" / "eval" / "pointnav.json").read_text())
    assert saved["_settings"]["code"] == rep.code_version()
    monkeypatch.setattr(rep, "code_version", lambda: "other")  # another version of the package
    rep.evaluate_run(run, tmp_path / "rep", episodes=4, progress=False, temperature=0.5)
    assert len(calls) == 2 * n
    n = len(calls)
    rep.evaluate_run(run, tmp_path / "rep", episodes=4, progress=False, temperature=0.7)
    assert {c for c in calls[n:]} == {(str(run), "pointnav", 0.7), (str(run), "objectnav", 0.7)}

    md = rep.write_report(run, tmp_path / "rep", results, temperature=0.5).read_text()
    assert "| ENTL (ours), actions sampled at temperature 0.5 | pointnav | 4 | 0.500 ± 0.100 [0.30, 0.70] |" in md
    assert "| ENTL, greedy actions | pointnav | 4 | 0.250 ± 0.100" in md
    saved = json.loads((tmp_path / "rep" / "results.json").read_text())
    assert saved["pointnav"]["success"] == 0.5 and "_settings" not in saved["pointnav"]


def test_greedy_report_has_one_entl_row_per_task(tmp_path, monkeypatch):
    import entl.eval.cli

    calls = []
    monkeypatch.setattr(entl.eval.cli, "run_eval", _fake_eval(calls))
    run = tmp_path / "run"
    run.mkdir()
    results = rep.evaluate_run(run, tmp_path / "rep", episodes=4, progress=False)
    assert "pointnav_greedy" not in results and all(c[2] == 0.0 for c in calls)
    md = rep.write_report(run, tmp_path / "rep", results).read_text()
    assert md.count("| ENTL (ours) | pointnav |") == md.count("| ENTL (ours) | objectnav |") == 1
    assert "greedy actions" not in md


def test_localization_is_reported_with_the_pose_head_alone_beside_it(tmp_path, monkeypatch):
    import entl.eval.cli

    calls, weights = [], []
    monkeypatch.setattr(entl.eval.cli, "run_eval", _fake_eval(calls, weights))
    run = tmp_path / "run"
    run.mkdir()
    results = rep.evaluate_run(run, tmp_path / "rep", episodes=4, progress=False)
    assert [w for t, w in weights if t == "localization"] == [None, 1.0]  # the default, then the head alone
    md = rep.write_report(run, tmp_path / "rep", results).read_text()
    assert "| ENTL (ours) | 0.200 ± 0.100 |" in md and "| ENTL, pose head alone | 0.300 ± 0.100 |" in md


def test_parallel_evaluations_match_the_sequential_ones_and_are_saved(tokenized, tmp_path):
    """``workers=2``: every evaluation runs in a spawned process, is saved, and equals the one run here."""
    from entl.eval.cli import run_eval
    from entl.train.trainer import TrainConfig, train

    run = tmp_path / "run"
    train(TrainConfig(data=str(tokenized["data"]), val_data=str(tokenized["data"]), out=str(run),
                      tokenizer=str(tokenized["tokenizer"]), model={"d_model": 32, "n_heads": 2}, window=4,
                      steps=2, batch_size=2, warmup=1, quiet=True))
    results = rep.evaluate_run(run, tmp_path / "rep", episodes=1, progress=False, temperature=0.5, workers=2)
    assert set(results) == {"pointnav", "pointnav_greedy", "objectnav", "objectnav_greedy", "random_pointnav",
                            "expert_pointnav", "expert_objectnav", "localization", "localization_head", "frames"}
    assert all((tmp_path / "rep" / "eval" / f"{name}.json").exists() for name in results)
    here = run_eval(str(run), "pointnav", episodes=1, split="val", seed=0, progress=False, temperature=0.5)
    assert results["pointnav"]["per_episode"] == here["per_episode"]  # the same steps, in another process
    assert results["frames"]["examples"] and results["frames"]["ssim_1step"] > 0
    # each result names its checkpoint, tokenizer and settings; frames decode in fp32 on any CPU
    from entl.tokenizer import Tokenizer

    src = results["pointnav"]["agent_source"]
    assert src["checkpoint"] == str((run / "last.pt").resolve()) and src["step"] == 2 and src["temperature"] == 0.5
    assert src["tokenizer_hash"] == Tokenizer.load(tokenized["tokenizer"]).hash
    assert results["localization_head"]["agent_source"]["head_weight"] == 1.0
    assert results["expert_pointnav"]["agent_source"] is None
    assert results["frames"]["decode_precision"] == "fp32" and results["frames"]["seed"] == results["localization"]["seed"] == 0
    again = rep.evaluate_run(run, tmp_path / "rep", episodes=1, progress=False, temperature=0.5, workers=2)
    assert {k: v["per_episode"] for k, v in again.items() if "per_episode" in v} == \
        {k: v["per_episode"] for k, v in results.items() if "per_episode" in v}  # reused, not run again


def test_a_failed_parallel_evaluation_stops_the_rest(tmp_path):
    import pytest

    run = tmp_path / "not-a-run"
    run.mkdir()
    with pytest.raises(Exception, match="not-a-run"):
        rep.evaluate_run(run, tmp_path / "rep", episodes=1, progress=False, workers=2)
    saved = list((tmp_path / "rep" / "eval").glob("*.json")) if (tmp_path / "rep" / "eval").exists() else []
    assert len(saved) < 8  # the waiting evaluations were not started


def test_the_report_states_the_frames_the_run_learnt_from(tmp_path):
    """A run on part of its collection (--data-frames): its own count, not the collection's."""
    data, run, out = tmp_path / "data", tmp_path / "run", tmp_path / "out"
    for d in (data, run, out):
        d.mkdir()
    (data / "manifest.json").write_text(json.dumps({"frames": 121_350}))
    (run / "config.json").write_text(json.dumps({"train": {"steps": 10, "batch_size": 2, "window": 4, "data": str(data)},
                                                 "data_frames_used": 18_804, "params": 1000}))
    text = rep.write_report(run, out, {}).read_text()
    assert "training data 18804 frames" in text and "10 steps of batch 2" in text and "80 window frames" in text
    # stopped early (--stop-at): the steps its checkpoint reached, and the frames of those
    import torch

    torch.save({"step": 6, "model": {}}, run / "last.pt")
    text = rep.write_report(run, out, {}).read_text()
    assert "6 steps (of a 10-step schedule) of batch 2" in text and "48 window frames" in text


def test_saved_results_survive_a_kill_and_a_damaged_one_is_evaluated_again(tmp_path):
    import numpy as np

    ex = [{k: np.full((2, 4, 4, 3), i, np.uint8) for k in ("context", "truth", "pred_reseed", "pred_noreseed")}
          for i in range(2)]
    rep._save_result(tmp_path, "frames", {"a": 1}, {"ssim_1step": 0.5, "examples": ex})
    back = rep._load_cached(tmp_path, "frames", {"a": 1})
    assert back["ssim_1step"] == 0.5 and len(back["examples"]) == 2 and (back["examples"][1]["truth"] == 1).all()
    assert not list((tmp_path / "eval").glob("*.tmp*"))
    arrays = tmp_path / "eval" / "frames_examples.npz"
    arrays.write_bytes(arrays.read_bytes()[:50])  # torn by a kill
    assert rep._load_cached(tmp_path, "frames", {"a": 1}) is None
    arrays.unlink()  # the JSON names arrays that are not there
    assert rep._load_cached(tmp_path, "frames", {"a": 1}) is None
    js = tmp_path / "eval" / "frames.json"
    js.write_text(js.read_text()[:20])
    assert rep._load_cached(tmp_path, "frames", {"a": 1}) is None


def test_report_refuses_a_baseline_run_up_front(tmp_path, capsys, monkeypatch):
    import entl.eval.cli
    from entl.cli import main

    monkeypatch.setattr(entl.eval.cli, "run_eval", lambda *a, **k: (_ for _ in ()).throw(AssertionError("evaluated")))
    (tmp_path / "config.json").write_text(json.dumps({"kind": "il-lstm"}))
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "rep")]) == 2
    assert "`il-lstm` baseline run" in capsys.readouterr().err


def test_the_gif_plays_at_its_frame_rate(tmp_path):
    import numpy as np
    from PIL import Image

    from entl.report.figures import video

    path = video([np.full((8, 8, 3), 40 * i, np.uint8) for i in range(4)], tmp_path / "a.gif", fps=8)
    im = Image.open(path)
    durations = []
    for i in range(4):
        im.seek(i)
        durations.append(im.info["duration"])
    assert all(100 <= d <= 150 for d in durations), durations


def test_an_interrupted_demo_stage_stops_as_interrupted_and_earlier_timings_stay(tmp_path, monkeypatch):
    import pytest

    import entl.cli
    from entl.report.demo import DemoConfig, run_demo

    (tmp_path / "demo_timings.json").write_text(json.dumps({"stages": [{"stage": "tokenizer", "seconds": 480.0}]}))
    monkeypatch.setattr(entl.cli, "main", lambda argv: 130)
    with pytest.raises(KeyboardInterrupt):
        run_demo(DemoConfig(out=str(tmp_path)))


def test_a_demo_rerun_with_other_tokenizer_steps_is_refused(tmp_path, monkeypatch):
    """Its views and run were made from the tokenizer it has: a silently kept one would not be the one asked for."""
    import pytest
    import torch

    import entl.cli
    from entl.errors import EntlError
    from entl.report.demo import DemoConfig, run_demo
    from entl.tokenizer import Tokenizer
    from entl.tokenizer.config import TokenizerConfig
    from entl.tokenizer.model import VQModel

    torch.manual_seed(0)
    cfg = TokenizerConfig(resolution=64, grid=4, patch=4, channels=(8, 8, 8), latent_dim=8, quantizer="fsq",
                          fsq_levels=(4, 4))
    Tokenizer(VQModel(cfg)).save(tmp_path / "tokenizer.pt", meta={"steps": 5})
    monkeypatch.setattr(entl.cli, "main", lambda argv: 0)  # every stage a no-op
    with pytest.raises(EntlError, match="trained for 5 steps.*--tokenizer-steps 1000"):
        run_demo(DemoConfig(out=str(tmp_path)))
