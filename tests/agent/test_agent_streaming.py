"""Streaming agent: cached steps equal a full recompute, the cache slides, clear load errors."""

import numpy as np
import pytest
import torch

from entl.agent import Agent, StreamingPolicy
from entl.agent.agent import advance_estimate, estimate_tokens
from entl.errors import EntlError
from entl.model import ENTL, ENTLConfig
from entl.model import tokens as tk


def random_model(window=8, seed=0, **kw):
    torch.manual_seed(seed)
    cfg = ENTLConfig.preset("entl-tiny", window=window, d_model=64, n_heads=4, image_tokens=16, vocab_size=64, **kw)
    model = ENTL(cfg)
    with torch.no_grad():  # leave the zero-initialised temporal projections behind: time must matter
        for p in model.parameters():
            p.normal_(0, 0.1)
    return model.eval()


def pose_gap(a, b) -> float:
    """Largest difference of two pose logits (3, bins): x and y over every bin, the heading over
    its 100 (the rest of its row is -inf padding)."""
    return max(float((a[:2] - b[:2]).abs().max()), float((a[2, :tk.HEADING_BINS] - b[2, :tk.HEADING_BINS]).abs().max()))


@pytest.mark.parametrize("goal_history", [False, True])
def test_cached_steps_equal_recompute_over_100_steps(goal_history):
    policy = StreamingPolicy(random_model(window=8, goal_history=goal_history))
    policy.reset(tk.pointnav_goal(np.array([2.0, -1.0])))
    rng = np.random.default_rng(0)
    worst = 0.0
    for t in range(100):
        action = policy.step(rng.integers(0, 64, 16))
        ref = policy.recompute()
        assert action == int(ref["action"].argmax())
        worst = max(worst, float((ref["action"] - policy.last["action_logits"]).abs().max()),
                    float((ref["frame"] - policy.next_frame_logits()).abs().max()))
        if t > 0:
            worst = max(worst, pose_gap(ref["pose"], policy.last["pose_logits"]))
    assert worst <= 1e-4
    assert policy.stream.frames == 7  # slid: the next frame sees these 7 and itself (window 8)


@pytest.mark.parametrize("encoder", ["motion_encoder", "pixel_encoder"])
def test_a_model_that_reads_pixels_streams_them(encoder):
    """The frames' pixels (the motion encoder: the RGB pair (I_{t-1}, I_t) and a_{t-1}) reach the
    heads through the cache as in a full forward; the pixels matter."""
    policy = StreamingPolicy(random_model(window=8, **{encoder: 4}))
    policy.reset(tk.pointnav_goal(np.array([2.0, -1.0])))
    rng = np.random.default_rng(0)
    worst = 0.0
    with pytest.raises(ValueError, match="rgb"):
        policy.step(rng.integers(0, 64, 16))
    for t in range(12):
        policy.step(rng.integers(0, 64, 16), action=int(rng.integers(0, 4)),
                    rgb=rng.integers(0, 256, (32, 32, 3), dtype=np.uint8))
        ref = policy.recompute()
        worst = max(worst, float((ref["action"] - policy.last["action_logits"]).abs().max()),
                    float((ref["frame"] - policy.next_frame_logits()).abs().max()))
        if t > 0:
            worst = max(worst, pose_gap(ref["pose"], policy.last["pose_logits"]))
    assert worst <= 1e-4
    history = [dict(h) for h in policy.history]
    history[-1]["rgb"] = torch.zeros_like(history[-1]["rgb"])
    batch = {k: torch.stack([h[k] for h in history])[None] for k in history[0]}
    with torch.no_grad():
        m = policy.model
        alt = m.heads(m.encode(m.embed(batch), max_context=8), ("pose",))["pose"][0, -1]
    assert (alt[:2] - ref["pose"][:2]).abs().max() > 1e-4


def test_deferred_action_slots_equal_recompute():
    """Action slots wait for the next step's pass unless the frame head asks: frames asked for
    rarely, and for another action than the one taken, still equal a full recompute."""
    model = random_model(window=8, seed=1)
    policy = StreamingPolicy(model)
    policy.reset(tk.objectnav_goal(1))
    rng = np.random.default_rng(1)
    worst = 0.0
    for t in range(30):
        policy.step(rng.integers(0, 64, 16))
        ref = policy.recompute()
        worst = max(worst, float((ref["action"] - policy.last["action_logits"]).abs().max()))
        if t % 7 == 1:  # the no-cache agent's step (the benchmark's baseline) computes the same
            step = policy.recompute_step()
            worst = max(worst, float((step["action"] - policy.last["action_logits"]).abs().max()),
                        pose_gap(step["pose"], policy.last["pose_logits"]))
        if t in (12, 29):
            taken = int(policy.history[-1]["action"])
            other = (taken + 1) % tk.NUM_ACTIONS
            worst = max(worst, float((ref["frame"] - policy.next_frame_logits()).abs().max()))
            history = [dict(h) for h in policy.history]
            history[-1]["action"] = torch.tensor(other)
            batch = {k: torch.stack([h[k] for h in history])[None] for k in history[0]}
            with torch.no_grad():
                alt = model.heads(model.encode(model.embed(batch), max_context=8), ("frame",))["frame"][0, -1]
            worst = max(worst, float((alt - policy.next_frame_logits(other)).abs().max()))
            assert (alt - ref["frame"]).abs().max() > 1e-4  # the action matters
    assert worst <= 1e-4


@pytest.mark.parametrize("integrate", [False, True])
def test_predicted_pose_is_fed_back_and_first_pose_is_origin(integrate):
    policy = StreamingPolicy(random_model(), integrate_pose=integrate)
    policy.reset(tk.no_goal())
    policy.step(np.zeros(16, int))
    assert policy.history[0]["pose"].tolist() == [tk.ORIGIN_BIN, tk.ORIGIN_BIN, 0]
    policy.step(np.ones(16, int))
    lg = policy.last["pose_logits"]
    if integrate:
        first = policy.history[0]
        expected = estimate_tokens(advance_estimate(first["pose"].double(), lg, first["pose"], int(first["action"]),
                                                    policy.head_weight))
    else:
        expected = torch.stack([lg[0].argmax(), lg[1].argmax(), lg[2, :tk.HEADING_BINS].argmax()])
    assert policy.history[1]["pose"].tolist() == expected.tolist()


def _peaked_logits(bins: dict) -> torch.Tensor:
    """Pose logits (3, POS_BINS): coordinate i has equal mass on the bins ``bins[i]``, none elsewhere."""
    lg = torch.full((3, tk.POS_BINS), -1e4)
    for i, bs in bins.items():
        lg[i, bs] = 0.0
    return lg


def test_pose_estimate_advances_by_the_expected_bin_and_keeps_fractions():
    prev = torch.tensor([1000, 1000, 0])
    # x: half on +2, half on +3 bins → +2.5 (a 0.25 m step); y: stays; θ: 8 and 9 bins → 8.5
    lg = _peaked_logits({0: [1002, 1003], 1: [1000], 2: [8, 9]})
    est = advance_estimate(torch.tensor([1000.2, 1000.0, 0.0], dtype=torch.float64), lg, prev)
    assert est.tolist() == pytest.approx([1002.7, 1000.0, 8.5])
    assert estimate_tokens(est).tolist() == [1003, 1000, 8]  # 8.5 rounds to even
    # two such steps keep the 5 bins that argmax feedback (2 + 2 or 3 + 3) would lose or gain
    est2 = advance_estimate(est, _peaked_logits({0: [1005, 1006], 1: [1000], 2: [16, 17]}), estimate_tokens(est))
    assert est2[0].item() == pytest.approx(1005.2) and est2[2].item() == pytest.approx(17.0)


def test_pose_estimate_heading_wraps_the_short_way():
    prev = torch.tensor([1000, 1000, 96])
    lg = _peaked_logits({0: [1000], 1: [1000], 2: [4]})  # 96 → 4 is +8 bins, not -92
    est = advance_estimate(torch.tensor([1000.0, 1000.0, 96.0], dtype=torch.float64), lg, prev)
    assert est[2].item() == pytest.approx(104.0)
    assert estimate_tokens(est).tolist() == [1000, 1000, 4]


def test_next_frame_depends_on_the_action():
    policy = StreamingPolicy(random_model())
    policy.reset(tk.no_goal())
    for _ in range(3):
        policy.step(np.arange(16) % 64, action=0)
    ahead, left = policy.next_frame_logits(0), policy.next_frame_logits(2)
    assert ahead.shape == (16, 64) and (ahead - left).abs().max() > 1e-5
    assert torch.equal(policy.next_frame_tokens(), ahead.argmax(-1))  # default: the action taken


def test_sampling_with_temperature_is_seeded():
    acts = []
    for _ in range(2):
        policy = StreamingPolicy(random_model(), temperature=1.0, seed=3)
        policy.reset(tk.objectnav_goal(2))
        acts.append([policy.step(np.full(16, t % 64)) for t in range(20)])
    assert acts[0] == acts[1]


def test_missing_or_incompatible_run_is_a_clear_error(tmp_path):
    with pytest.raises(EntlError, match="entl train"):
        Agent.from_checkpoint(tmp_path / "nope")
    (tmp_path / "last.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(EntlError, match="damaged"):
        Agent.from_checkpoint(tmp_path)


def test_commanded_motion_with_the_head_telling_a_blocked_move():
    from entl.envs.world import MOVE_AHEAD, ROTATE_LEFT

    start = torch.tensor([1000.0, 1000.0, 0.0], dtype=torch.float64)
    prev = torch.tensor([1000, 1000, 0])
    moved = _peaked_logits({0: [1002, 1003], 1: [1000], 2: [0]})
    # head_weight 0: the commanded 0.25 m (2.5 bins) exactly, not the head's read of it
    est = advance_estimate(start, _peaked_logits({0: [1002], 1: [1000], 2: [0]}), prev, MOVE_AHEAD, 0.0)
    assert est.tolist() == pytest.approx([1002.5, 1000.0, 0.0])
    # half weight: halfway to the head's +2 bins
    est = advance_estimate(start, _peaked_logits({0: [1002], 1: [1000], 2: [0]}), prev, MOVE_AHEAD, 0.5)
    assert est.tolist() == pytest.approx([1002.25, 1000.0, 0.0])
    # the head sees no motion: blocked, the estimate stays
    est = advance_estimate(start, _peaked_logits({0: [1000], 1: [1000], 2: [0]}), prev, MOVE_AHEAD, 0.0)
    assert est.tolist() == pytest.approx([1000.0, 1000.0, 0.0])
    # at 90°, a move is along +y; a turn is 30° (8.33 bins) whatever the head's rounding
    north = torch.tensor([1000.0, 1000.0, 25.0], dtype=torch.float64)
    est = advance_estimate(north, _peaked_logits({0: [1000], 1: [1002, 1003], 2: [25]}), torch.tensor([1000, 1000, 25]),
                           MOVE_AHEAD, 0.0)
    assert est.tolist() == pytest.approx([1000.0, 1002.5, 25.0])
    est = advance_estimate(start, _peaked_logits({0: [1000], 1: [1000], 2: [8]}), prev, ROTATE_LEFT, 0.0)
    assert est[2].item() == pytest.approx(30 / tk.HEADING_BIN_DEG)
    # weight 1 is the head alone (the expected bin), as without an action
    assert advance_estimate(start, moved, prev, MOVE_AHEAD, 1.0).tolist() == advance_estimate(start, moved, prev).tolist()


def test_the_heading_weight_takes_the_heads_turn_and_the_commanded_step():
    from entl.envs.world import MOVE_AHEAD, ROTATE_LEFT

    start = torch.tensor([1000.0, 1000.0, 0.0], dtype=torch.float64)
    prev = torch.tensor([1000, 1000, 0])
    # the head reads a turn of 9 bins (32.4°), not the commanded 8.33 bins (30°)
    turned = _peaked_logits({0: [1000], 1: [1000], 2: [9]})
    est = advance_estimate(start, turned, prev, ROTATE_LEFT, 0.0, heading_weight=1.0)
    assert est[2].item() == pytest.approx(9.0)
    assert advance_estimate(start, turned, prev, ROTATE_LEFT, 0.0)[2].item() == pytest.approx(30 / tk.HEADING_BIN_DEG)
    # a step keeps its commanded length while the heading weight is 1
    est = advance_estimate(start, _peaked_logits({0: [1002], 1: [1000], 2: [0]}), prev, MOVE_AHEAD, 0.0,
                           heading_weight=1.0)
    assert est.tolist() == pytest.approx([1002.5, 1000.0, 0.0])
    with pytest.raises(ValueError, match="heading_weight"):
        StreamingPolicy(random_model(), heading_weight=1.5)


def test_a_head_torn_between_forward_and_back_does_not_stop_a_move():
    from entl.envs.world import MOVE_AHEAD

    # forward (+2) and backward (-2) bins equally likely: the head's mean says "no motion", but
    # only moving ahead (2.5 bins) or staying (0) are possible, and staying has no mass
    lg = _peaked_logits({0: [998, 1002], 1: [1000], 2: [0]})
    start = torch.tensor([1000.0, 1000.0, 0.0], dtype=torch.float64)
    est = advance_estimate(start, lg, torch.tensor([1000, 1000, 0]), MOVE_AHEAD, 0.0)
    assert est[0].item() == pytest.approx(1002.5)


def test_head_weight_must_be_a_weight():
    with pytest.raises(ValueError, match="head_weight"):
        StreamingPolicy(random_model(), head_weight=1.5)


def test_a_two_frame_window_streams_exactly_and_bad_settings_are_refused_up_front():
    from entl.model.stream import FrameStream

    policy = StreamingPolicy(random_model(window=2))
    policy.reset(tk.pointnav_goal(np.array([1.0, 0.5])))
    rng = np.random.default_rng(1)
    for _ in range(6):
        policy.step(rng.integers(0, 64, 16))
        assert torch.allclose(policy.recompute()["action"], policy.last["action_logits"], atol=1e-4)
    assert policy.stream.frames == 1
    with pytest.raises(ValueError, match="at least 2 frames"):
        FrameStream(random_model(), 1)  # would keep every frame: [-(1 - 1):] is the whole cache
    with pytest.raises(ValueError, match="precision"):
        StreamingPolicy(random_model(), precision="auto")
    policy = StreamingPolicy(random_model(num_categories=4))
    with pytest.raises(ValueError, match="out of range"):
        policy.reset(tk.objectnav_goal(4))


def _stopping_model(in_view: bool, category: int = 2):
    """A model whose action head always prefers Stop (then MoveAhead) and whose object head says the
    goal's category is in view (or that nothing is)."""
    model = random_model(object_loss_weight=1.0)
    with torch.no_grad():
        model.action_out.weight.zero_()
        model.action_out.bias.fill_(0.0)
        model.action_out.bias[tk.STOP] = 5.0
        model.action_out.bias[tk.ACTIONS.index("MoveAhead")] = 2.0
        model.object_out.weight.zero_()
        model.object_out.bias.fill_(0.0)
        model.object_out.bias[category if in_view else -1] = 4.0  # the last class: nothing in view
    return model


def test_the_stop_gate_rules_out_stop_unless_the_object_head_sees_the_goal():
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 64, 16)
    forward = tk.ACTIONS.index("MoveAhead")
    for in_view, gate, category, expected in ((False, 0.5, 2, forward), (True, 0.5, 2, tk.STOP),
                                              (False, None, 2, tk.STOP), (True, 0.5, 3, forward),
                                              (False, 0.5, None, tk.STOP)):  # no category: PointNav, no gate
        policy = StreamingPolicy(_stopping_model(in_view), stop_gate=gate)
        goal = tk.objectnav_goal(category if category is not None else 2)
        policy.reset(goal, category)
        actions = [policy.step(frame) for _ in range(3)]
        assert actions == [expected] * 3, (in_view, gate, category)
    p = policy.last.get("object_probs")
    assert p is None  # the gate was not consulted without a category
    policy = StreamingPolicy(_stopping_model(True), stop_gate=0.5)
    policy.reset(tk.objectnav_goal(2), 2)
    policy.step(frame)
    assert float(policy.last["object_probs"][2]) > 0.5  # e^4 / (e^4 + 16) = 0.77


def test_the_stop_gate_needs_the_object_head_and_a_probability():
    with pytest.raises(ValueError, match="object_loss_weight=1"):
        StreamingPolicy(random_model(), stop_gate=0.5)
    with pytest.raises(ValueError, match="probability"):
        StreamingPolicy(random_model(object_loss_weight=1.0), stop_gate=1.5)


def test_without_a_pose_sensor_the_agent_reads_no_true_pose():
    """The harness hands every agent ``info``; with ``pose_sensor="none"`` its true pose (start pose
    included) changes nothing the agent computes, with ``"gt"`` it does."""
    from entl.tokenizer import Tokenizer
    from entl.tokenizer.config import TokenizerConfig
    from entl.tokenizer.model import VQModel

    torch.manual_seed(0)
    tok = Tokenizer(VQModel(TokenizerConfig(resolution=64, grid=4, patch=4, channels=(8, 8, 8), latent_dim=8,
                                            quantizer="fsq", fsq_levels=(4, 4))))
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (6, 64, 64, 3), dtype=np.uint8)
    goal = np.array([2.0, 1.0], np.float32)
    walked = np.array([(0.25 * t, 0.0, 0.0, 0.0) for t in range(6)])
    elsewhere = np.column_stack([rng.uniform(-9, 9, (6, 2)), rng.uniform(0, 360, 6), np.zeros(6)])

    def logits(sensor, poses):
        agent = Agent(StreamingPolicy(random_model()), tok, pose_sensor=sensor).as_eval_agent("pointnav")
        agent.reset(None, {"rgb": frames[0], "goal": goal}, {"pose": poses[0]})
        out = []
        for t in range(6):
            agent.act({"rgb": frames[t], "goal": goal}, {"pose": poses[t]})
            out.append(agent.agent.policy.last["action_logits"].clone())
        return torch.stack(out)

    assert torch.equal(logits("none", walked), logits("none", elsewhere))
    assert not torch.equal(logits("gt", walked), logits("gt", elsewhere))
