"""DESIGN §5 information flow, proven by perturbing every input at every step of a T=6 batch.

pose head at t: I_≤t, p_<t, a_<t (not the goal); action head: I_≤t, p_≤t, a_<t, g_≤t (g_t alone
without ``goal_history``); frame head: I_≤t, p_≤t, a_≤t and nothing of I_{t+1}.
"Unchanged" means bit-identical.
"""

import contextlib

import pytest
import torch

from entl.model import ENTL
from entl.model import tokens as tk

T = 6


def run(model, batch, precision):
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext()
    with torch.no_grad(), ctx:
        return model(batch, compute_loss=False).logits


def perturbed(batch, key, t):
    b = {k: v.clone() for k, v in batch.items()}
    if key == "action":
        b["action"][:, t] = (b["action"][:, t] + 3) % tk.NUM_ACTIONS
    elif key == "pose":
        b["pose"][:, t] = (b["pose"][:, t] + torch.tensor([37, 501, 13])) % torch.tensor(
            [tk.POS_BINS, tk.POS_BINS, tk.HEADING_BINS])
    elif key == "image":
        b["image"][:, t] = (b["image"][:, t] + 5) % 32
        if "features" in b:
            b["features"][:, t] = torch.randn_like(b["features"][:, t])
        if "rgb" in b:  # the frame's pixels, which a motion encoder reads
            b["rgb"][:, t] = 255 - b["rgb"][:, t]
    elif key == "goal":
        b["goal"][:, t] = torch.where(b["goal"][:, t, :1] == tk.TASK_POINTNAV,
                                      torch.tensor([tk.TASK_OBJECTNAV, 3, 0]), torch.tensor([tk.TASK_POINTNAV, 1234, 77]))
    return b


def same(a, b):
    return torch.equal(a, b)


SETUPS = [(i, p) for i in ("tokens", "features", "motion", "pixels") for p in ("fp32", "bf16")]


@pytest.fixture(params=SETUPS, ids=lambda p: "-".join(p))
def setup(request, make_model):
    return make_setup(make_model, *request.param)


@pytest.fixture(params=[s for s in SETUPS if s[0] in ("motion", "pixels")], ids=lambda p: "-".join(p))
def rgb_setup(request, make_model):
    return make_setup(make_model, *request.param), request.param[0]


def make_setup(make_model, inputs, precision):
    model = make_model(frame_features=24 if inputs == "features" else 0, motion_encoder=4 if inputs == "motion" else 0,
                       pixel_encoder=4 if inputs == "pixels" else 0)
    batch = ENTL.example_batch(model.config, B=2, T=T, seed=1, resolution=16)
    if inputs == "features":
        # a randomly initialised frame encoder: patches of random images → per-patch features
        torch.manual_seed(3)
        encoder = torch.nn.Linear(48, 24)
        with torch.no_grad():
            batch["features"] = encoder(torch.rand(2, T, 4, 48))
    return model, batch, precision


@pytest.mark.parametrize("t", range(T))
def test_action_t(setup, t):
    model, batch, precision = setup
    a, b = run(model, batch, precision), run(model, perturbed(batch, "action", t), precision)
    assert same(a["action"][:, :t + 1], b["action"][:, :t + 1])
    assert same(a["pose"][:, :t + 1], b["pose"][:, :t + 1])
    assert same(a["frame"][:, :t], b["frame"][:, :t])
    assert not same(a["frame"][:, t], b["frame"][:, t])
    if t + 1 < T:  # a_t reaches every head from step t+1 on
        assert not same(a["pose"][:, t + 1], b["pose"][:, t + 1])


@pytest.mark.parametrize("t", range(T))
def test_pose_t(setup, t):
    model, batch, precision = setup
    a, b = run(model, batch, precision), run(model, perturbed(batch, "pose", t), precision)
    assert same(a["pose"][:, :t + 1], b["pose"][:, :t + 1])
    assert same(a["action"][:, :t], b["action"][:, :t])
    assert same(a["frame"][:, :t], b["frame"][:, :t])
    assert not same(a["action"][:, t], b["action"][:, t])
    assert not same(a["frame"][:, t], b["frame"][:, t])
    if t + 1 < T:  # the pose head uses p_<t (dead reckoning)
        assert not same(a["pose"][:, t + 1], b["pose"][:, t + 1])


@pytest.mark.parametrize("t", range(T))
def test_image_t(setup, t):
    model, batch, precision = setup
    a, b = run(model, batch, precision), run(model, perturbed(batch, "image", t), precision)
    for head in ("pose", "action", "frame"):
        assert same(a[head][:, :t], b[head][:, :t]), head  # no head at s < t sees I_t
        assert not same(a[head][:, t], b[head][:, t]), head


@pytest.mark.parametrize("t", range(T))
def test_rgb_t(rgb_setup, t):
    """The pixels of I_t reach every head from step t on, none before (through the motion
    encoder I_0 reaches them from step 1: the first frame has no pair)."""
    (model, batch, precision), inputs = rgb_setup
    b = {k: v.clone() for k, v in batch.items()}
    b["rgb"][:, t] = 255 - b["rgb"][:, t]
    a, b = run(model, batch, precision), run(model, b, precision)
    first = max(t, 1) if inputs == "motion" else t
    for head in ("pose", "action", "frame"):
        assert same(a[head][:, :first], b[head][:, :first]), head
        assert not same(a[head][:, first], b[head][:, first]), head


@pytest.mark.parametrize("t", range(T))
def test_goal_t(setup, t):
    model, batch, precision = setup
    a, b = run(model, batch, precision), run(model, perturbed(batch, "goal", t), precision)
    assert same(a["pose"], b["pose"])  # pose head never sees the goal
    assert same(a["frame"], b["frame"])  # nor does the frame head
    assert same(a["action"][:, :t], b["action"][:, :t])
    assert not same(a["action"][:, t], b["action"][:, t])
    if t + 1 < T:  # the goal slots remember earlier goals
        assert not same(a["action"][:, t + 1], b["action"][:, t + 1])


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_without_goal_history_a_goal_reaches_only_its_own_step(make_model, precision):
    """g_t reaches the action head at t and at no later step: a goal that changed (after a
    hindsight-relabelled stop) is no cue for a Stop."""
    model = make_model(goal_history=False)
    batch = ENTL.example_batch(model.config, B=2, T=T, seed=1, resolution=16)
    for t in range(T):
        a, b = run(model, batch, precision), run(model, perturbed(batch, "goal", t), precision)
        assert same(a["pose"], b["pose"]) and same(a["frame"], b["frame"])
        assert same(a["action"][:, :t], b["action"][:, :t]) and same(a["action"][:, t + 1:], b["action"][:, t + 1:])
        assert not same(a["action"][:, t], b["action"][:, t])
    for key in ("image", "pose", "action"):  # the other inputs still reach later steps
        a, b = run(model, batch, precision), run(model, perturbed(batch, key, 0), precision)
        assert not same(a["action"][:, T - 1], b["action"][:, T - 1]), key


def test_nothing_of_the_future_reaches_the_past(setup):
    """frame[:, t] predicts image[:, t+1]: replacing all of steps > t changes no logits at ≤ t."""
    model, batch, precision = setup
    other = ENTL.example_batch(model.config, B=2, T=T, seed=9, resolution=16)
    if "features" in batch:
        other["features"] = torch.randn_like(batch["features"])
    a = run(model, batch, precision)
    for t in range(T - 1):
        b = {k: torch.cat([v[:, :t + 1], other[k][:, t + 1:]], 1) for k, v in batch.items()}
        out = run(model, b, precision)
        for head in ("pose", "action", "frame"):
            assert same(a[head][:, :t + 1], out[head][:, :t + 1]), (head, t)
            assert not same(a[head][:, t + 1], out[head][:, t + 1]), (head, t)
