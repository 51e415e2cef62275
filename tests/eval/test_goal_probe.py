"""The ObjectNav goal probe: the states it picks, hand-computed probabilities from a stub model
whose Stop does or does not read the goal, and the real command on a tiny run (with the
future-frame evaluation of the same run, which needs one too)."""

import json
import math

import numpy as np
import pytest
import torch

from entl.eval.goal_probe import goal_probe, probe_states
from entl.model import tokens as tk


def test_probe_states_take_the_first_single_category_state_and_an_absent_category():
    vis = np.zeros((12, 3), bool)
    vis[1, [0, 1]] = True   # two categories: not a probe state
    vis[2, 1] = True        # window 0's probe state: category 1; category 2 is absent from it
    vis[9, :] = True        # window 1 (frames 6..11) sees every category: no absent one
    states = probe_states(vis, np.array([0, 6]), 6, np.random.default_rng(0))
    assert states == [(0, 2, 1, 2)]


class _Windows:
    """Windows of 4 steps; the single category in view at step 2 of window w is w % 3, and
    image[:, 0] = 1 + that category where it is in view, 0 elsewhere."""

    window = 4

    def __init__(self, n):
        self.starts = np.arange(n) * 4
        self.visible = np.zeros((4 * n, 3), bool)
        self.visible[self.starts + 2, np.arange(n) % 3] = True

    def __len__(self):
        return len(self.starts)

    def window_at(self, i, rng):
        s = self.starts[i]
        image = np.zeros((4, 2), np.int64)
        image[:, 0] = np.where(self.visible[s:s + 4].any(1), self.visible[s:s + 4].argmax(1) + 1, 0)
        return {"image": image, "goal": np.zeros((4, tk.GOAL_LEN), np.int64)}


class _Stub(torch.nn.Module):
    """Stop logit +5 where the goal is the category in view (if ``reads_goal``; with ``cue``, only
    where the goal also just changed), else −5; 0 for the other six actions."""

    def __init__(self, reads_goal, cue=False):
        super().__init__()
        self.reads_goal, self.cue = reads_goal, cue

    def forward(self, batch):
        seen = batch["image"][..., 0] - 1
        goal = batch["goal"][..., 1]
        match = (goal == seen) if self.reads_goal else (seen >= 0)
        if self.cue:
            match &= torch.cat([torch.zeros_like(goal[:, :1], dtype=torch.bool), goal[:, 1:] != goal[:, :-1]], 1)
        logits = torch.zeros(*seen.shape, tk.NUM_ACTIONS)
        logits[..., tk.STOP] = torch.where(match, 5.0, -5.0)
        return type("Out", (), {"logits": {"action": logits}})()


def test_a_goal_reading_stop_and_a_goal_blind_one():
    p_hit, p_miss = math.exp(5) / (math.exp(5) + 6), math.exp(-5) / (math.exp(-5) + 6)  # 0.9612, 0.0011
    r = goal_probe(_Stub(True), _Windows(10), n_windows=10, batch_size=4)
    assert r["states"] == 10 and r["windows"] == 10 and r["seed"] == 0
    assert r["p_stop_goal_in_view"] == pytest.approx(p_hit) and r["p_stop_goal_absent"] == pytest.approx(p_miss)
    assert r["stop_goal_dependence"] == pytest.approx(p_hit - p_miss) and r["share_more_likely_in_view"] == 1.0
    blind = goal_probe(_Stub(False), _Windows(10), n_windows=10, batch_size=4)
    assert blind["p_stop_goal_in_view"] == pytest.approx(p_hit) == pytest.approx(blind["p_stop_goal_absent"])
    assert blind["stop_goal_dependence"] == 0.0 and blind["share_more_likely_in_view"] == 0.0
    assert r["p_stop_goal_changed"] == pytest.approx(p_hit) and r["stop_change_cue"] == 0.0  # the goal at t alone
    # a Stop that reads the change of goal, as an incidental stop's one-frame goal offers
    cue = goal_probe(_Stub(True, cue=True), _Windows(10), n_windows=10, batch_size=4)
    assert cue["p_stop_goal_in_view"] == pytest.approx(p_miss) and cue["p_stop_goal_changed"] == pytest.approx(p_hit)
    assert cue["stop_change_cue"] == pytest.approx(p_hit - p_miss)


def test_the_command_on_a_tiny_run(tokenized, tmp_path, capsys):
    from entl.cli import main
    from entl.train.trainer import TrainConfig, train

    run = tmp_path / "run"
    train(TrainConfig(data=str(tokenized["data"]), val_data=str(tokenized["data"]), out=str(run),
                      tokenizer=str(tokenized["tokenizer"]), model={"d_model": 32, "n_heads": 2}, window=4,
                      steps=2, batch_size=2, warmup=1, quiet=True))
    out = tmp_path / "probe.json"
    assert main(["eval", "--agent", str(run), "--task", "goal-probe", "--episodes", "20", "--quiet",
                 "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["task"] == "goal-probe" and 0 < r["states"] <= r["windows"] <= 20
    assert 0 <= r["p_stop_goal_in_view"] <= 1 and 0 <= r["p_stop_goal_absent"] <= 1
    printed = capsys.readouterr().out
    assert "goal probe (" in printed and "change cue" in printed and 0 <= r["p_stop_goal_changed"] <= 1
    assert main(["eval", "--agent", str(run / "last.pt"), "--task", "goal-probe", "--episodes", "4", "--quiet"]) == 0
    assert main(["eval", "--agent", str(run), "--task", "goal-probe", "--split", "shift", "--quiet"]) == 2
    assert "validation tours" in capsys.readouterr().err
    # the same run's future-frame evaluation, one trajectory
    assert main(["eval", "--agent", str(run), "--task", "frames", "--episodes", "1", "--quiet", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["task"] == "frames" and r["noise"] == "none" and r["episodes"] == 1
    for k in ("ssim_1step", "ssim_5step_reseed", "ssim_5step_noreseed", "repeat_last_ssim", "tokenizer_ssim"):
        assert -1 <= r[k] <= 1, k


def test_without_goal_history_a_trained_run_has_no_change_cue(tokenized, tmp_path):
    """Its goal slots see only their own frame: the goal before the state cannot move its Stop."""
    from entl.eval.goal_probe import run_goal_probe
    from entl.train.trainer import TrainConfig, train

    run = tmp_path / "own"
    train(TrainConfig(data=str(tokenized["data"]), val_data=str(tokenized["data"]), out=str(run),
                      tokenizer=str(tokenized["tokenizer"]), window=4, steps=2, batch_size=2, warmup=1, quiet=True,
                      model={"d_model": 32, "n_heads": 2, "goal_history": False}))
    r = run_goal_probe(run, n_windows=20, progress=False)
    assert r["states"] > 0 and r["stop_change_cue"] == 0.0 and r["p_stop_goal_changed"] == r["p_stop_goal_in_view"]
