"""Baseline models: shapes, the Decision Transformer's causality, streaming equals recompute."""

import numpy as np
import pytest
import torch

from entl.baselines.agent import DTPolicy, LSTMPolicy
from entl.baselines.models import KINDS, BaselineConfig, build_model
from entl.errors import EntlError
from entl.model import tokens as tk

VOCAB, S, C = 16, 4, 3


def config(kind, **kw):
    return BaselineConfig(**{"kind": kind, "vocab_size": VOCAB, "image_tokens": S, "num_categories": C,
                             "window": 8, "d_model": 32, **kw})


def random_model(kind, seed=0, **kw):
    """Every weight random (no small init), so a leak through the mask would show."""
    torch.manual_seed(seed)
    model = build_model(config(kind, **kw)).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.normal_(0, 0.3)
    return model


def random_batch(B=2, T=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    goal = torch.stack([torch.randint(0, tk.NUM_TASKS, (B, T), generator=g),
                        torch.randint(990, 1010, (B, T), generator=g),
                        torch.randint(990, 1010, (B, T), generator=g)], -1)
    goal[..., 1] = torch.where(goal[..., 0] == tk.TASK_OBJECTNAV, goal[..., 1] % C, goal[..., 1])
    return {"image": torch.randint(0, VOCAB, (B, T, S), generator=g), "goal": goal,
            "action": torch.randint(0, tk.NUM_ACTIONS, (B, T), generator=g),
            "prev_action": torch.randint(0, tk.NUM_ACTIONS + 1, (B, T), generator=g),
            "action_label": torch.randint(0, tk.NUM_ACTIONS, (B, T), generator=g)}


def test_forward_shapes_and_losses():
    batch = random_batch(B=2, T=8)
    logits, (h, c) = build_model(config("il-lstm")).eval()(batch)
    assert logits.shape == (2, 8, tk.NUM_ACTIONS) and h.shape == c.shape == (2, 2, 32)  # 2 layers by default
    out = build_model(config("decision-transformer")).eval()(batch)
    assert out["action"].shape == (2, 8, tk.NUM_ACTIONS)
    assert out["next_frame"].shape == out["frame"].shape == (2, 8, 32)
    for kind in KINDS:
        with torch.no_grad():
            losses = build_model(config(kind)).losses(batch)
        assert torch.isfinite(losses["loss"]) and 0 <= float(losses["action_acc"]) <= 1
        assert abs(float(losses["action"]) - np.log(tk.NUM_ACTIONS)) < 0.3  # near uniform at init
    with torch.no_grad():
        dt = build_model(config("decision-transformer")).losses(batch)
    assert float(dt["next_frame"]) > 0.1  # the frame vectors are not collapsed at init
    assert torch.allclose(dt["loss"], dt["action"] + dt["next_frame"])


def test_decision_transformer_is_causal():
    model = random_model("decision-transformer")
    base = random_batch(B=1, T=8, seed=1)
    with torch.no_grad():
        ref = model(base)
    for t in range(8):
        for key in ("image", "goal", "action"):
            b = {k: v.clone() for k, v in base.items()}
            if key == "goal":
                b["goal"][0, t] = torch.tensor([tk.TASK_POINTNAV, 1100, 900]) if b["goal"][0, t, 0] != 1 \
                    else torch.tensor([tk.TASK_OBJECTNAV, 2, 0])
            else:
                b[key][0, t] = (b[key][0, t] + 1) % (VOCAB if key == "image" else tk.NUM_ACTIONS)
            with torch.no_grad():
                out = model(b)
            for head in ("action", "next_frame"):  # everything before step t is bit-identical
                assert torch.equal(out[head][0, :t], ref[head][0, :t]), (key, t, head)
            if key == "action":  # a_t is not an input of its own prediction, but of the next frame's
                assert torch.equal(out["action"][0, t], ref["action"][0, t])
                assert not torch.equal(out["next_frame"][0, t], ref["next_frame"][0, t])
            else:
                assert not torch.equal(out["action"][0, t], ref["action"][0, t]), (key, t)


def test_lstm_streaming_equals_full_forward():
    policy = LSTMPolicy(random_model("il-lstm"))
    policy.reset(tk.pointnav_goal(np.array([2.0, -1.5])))
    rng = np.random.default_rng(0)
    worst, actions = 0.0, []
    for _ in range(30):  # past the training window: the state carries the whole episode
        a = policy.step(rng.integers(0, VOCAB, S))
        ref = policy.recompute()["action"]
        assert a == int(ref.argmax())
        worst = max(worst, float((ref - policy.last["action_logits"]).abs().max()))
        actions.append(a)
    assert worst <= 1e-5
    assert [int(h["prev_action"]) for h in policy.history] == [tk.NUM_ACTIONS] + actions[:-1]


def test_dt_policy_slides_its_window():
    model = random_model("decision-transformer")
    policy = DTPolicy(model)
    policy.reset(tk.objectnav_goal(1))
    rng = np.random.default_rng(0)
    frames, actions = [], []
    for _ in range(12):
        frames.append(rng.integers(0, VOCAB, S))
        actions.append(policy.step(frames[-1]))
    assert len(policy.steps) == 8  # the trained window
    batch = {"image": torch.as_tensor(np.stack(frames[-8:]))[None], "goal": torch.tensor([[[2, 1, 0]]]).expand(1, 8, 3),
             "action": torch.tensor([actions[-8:-1] + [0]])}  # the last action token is masked anyway
    with torch.no_grad():
        ref = model(batch)["action"][0, -1]
    assert torch.allclose(ref, policy.last["action_logits"], atol=1e-6) and actions[-1] == int(ref.argmax())


def test_sampling_is_seeded_and_config_is_checked():
    runs = []
    for _ in range(2):
        policy = LSTMPolicy(random_model("il-lstm"), temperature=1.0, seed=5)
        policy.reset(tk.no_goal())
        runs.append([policy.step(np.full(S, t % VOCAB)) for t in range(15)])
    assert runs[0] == runs[1]
    for kind, Policy in (("il-lstm", LSTMPolicy), ("decision-transformer", DTPolicy)):
        with pytest.raises(ValueError, match=f"ObjectNav goal category {C} is out of range"):
            Policy(random_model(kind)).reset(tk.objectnav_goal(config(kind).num_categories))
    with pytest.raises(ValueError, match="il-lstm, decision-transformer"):
        config("ppo")
    with pytest.raises(EntlError, match="unknown baseline config fields"):
        BaselineConfig.from_dict({**config("il-lstm").to_dict(), "bogus": 1})
    assert BaselineConfig.from_dict(config("il-lstm").to_dict()) == config("il-lstm")
