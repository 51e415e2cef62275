"""ENTL model: shapes, presets, parameter counts, losses, streaming encoder equals full recompute."""

import math

import pytest
import torch

from entl.model import ENTL, PRESETS, ENTLConfig, KVCache
from entl.model import tokens as tk
from entl.model.model import object_labels


def test_output_shapes_and_losses(make_model):
    model = make_model()
    batch = ENTL.example_batch(model.config, B=3, T=5)
    out = model(batch)
    S, V = model.config.image_tokens, model.config.vocab_size
    assert out.logits["pose"].shape == (3, 5, 3, tk.POS_BINS)
    assert out.logits["action"].shape == (3, 5, tk.NUM_ACTIONS)
    assert out.logits["frame"].shape == (3, 5, S, V)
    assert torch.isinf(out.logits["pose"][:, :, 2, tk.HEADING_BINS:]).all()
    assert set(out.losses) == {"pose", "action", "frame"}
    assert torch.isfinite(out.loss)
    assert torch.allclose(out.loss, sum(out.losses.values()))


def test_loss_weights_and_action_label(make_model):
    model = make_model(frame_loss_weight=0.0, pose_loss_weight=2.0)
    batch = ENTL.example_batch(model.config, B=2, T=4)
    out = model(batch)
    assert torch.allclose(out.loss, 2 * out.losses["pose"] + out.losses["action"])
    batch["action_label"] = torch.full_like(batch["action"], tk.STOP)
    assert not torch.equal(model(batch).losses["action"], out.losses["action"])


def test_frame_loss_predicts_next_frame(make_model):
    model = make_model()
    batch = ENTL.example_batch(model.config, B=2, T=4)
    logits = model(batch).logits["frame"]
    manual = torch.nn.functional.cross_entropy(logits[:, :-1].reshape(-1, 32), batch["image"][:, 1:].reshape(-1))
    assert torch.allclose(model(batch).losses["frame"], manual)


def test_presets_and_overrides():
    assert set(PRESETS) == {"entl-micro", "entl-tiny", "entl-small", "entl-10m", "entl-50m", "entl-100m"}
    cfg = ENTLConfig.preset("entl-tiny", vocab_size=64)
    assert cfg.vocab_size == 64 and ENTLConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown preset"):
        ENTLConfig.preset("entl-huge")
    with pytest.raises(ValueError, match="unknown ENTLConfig field"):
        ENTLConfig.preset("entl-tiny", d_modle=3)
    with pytest.raises(ValueError, match="divisible"):
        ENTLConfig(d_model=100, n_heads=8)


def test_paper_model_has_96m_parameters():
    with torch.device("meta"):  # count without allocating
        model = ENTL(ENTLConfig.preset("entl-100m", image_tokens=256, vocab_size=16384))
    n = model.param_counts()["params"]
    assert abs(n - 96e6) <= 0.1 * 96e6, n


@pytest.mark.parametrize("encoder", ["motion_encoder", "pixel_encoder"])
def test_a_pixel_reading_encoder_is_counted_apart_and_needs_rgb(encoder):
    cfg = ENTLConfig.preset("entl-tiny", **{encoder: 8})
    assert cfg.reads_rgb and not ENTLConfig.preset("entl-tiny").reads_rgb
    model = ENTL(cfg)
    counts = model.param_counts()
    assert counts[encoder] == sum(p.numel() for p in getattr(model, encoder).parameters()) > 0
    assert sum(v for k, v in counts.items() if k != "params") == counts["params"]
    batch = ENTL.example_batch(cfg, B=1, T=3, resolution=32)
    assert batch["rgb"].shape == (1, 3, 32, 32, 3) and batch["rgb"].dtype == torch.uint8
    model(batch)
    with pytest.raises(ValueError, match="rgb"):
        model({k: v for k, v in batch.items() if k != "rgb"})
    with pytest.raises(ValueError, match="channel count"):
        ENTLConfig.preset("entl-tiny", **{encoder: -1})


def test_training_flops_count_the_pixel_encoders_convolutions():
    plain, pixels = ENTL(ENTLConfig.preset("entl-tiny")), ENTL(ENTLConfig.preset("entl-tiny", pixel_encoder=16))
    assert plain.rgb_encoder_flops() == 0
    # 2 × outputs × fan-in per convolution on a 64 × 64 frame, C = 16 channels, d = 128
    convs = (2 * 32 * 32 * 16 * 3 * 9      # 3 -> C, stride 2: 32 × 32
             + 2 * 16 * 16 * 32 * 16 * 9   # C -> 2C, stride 2: 16 × 16
             + 2 * 8 * 8 * 64 * 32 * 9     # 2C -> 4C, stride 2: 8 × 8
             + 2 * 8 * 8 * 64 * 64 * 9     # 4C -> 4C at 8 × 8
             + 2 * 4 * 4 * 128 * 64)       # pooled to the 4 × 4 grid, 1 × 1 to d
    first = 2 * 32 * 32 * 16 * 3 * 9  # reads the pixels: no input gradient, so 2 x its forward
    assert pixels.rgb_encoder_flops(64) == 3 * convs - first
    assert pixels.flops_per_frame(16) - plain.flops_per_frame(16) == 3 * convs - first
    assert pixels.rgb_encoder_flops(128) == 4 * pixels.rgb_encoder_flops(64) - 3 * 3 * 2 * 4 * 4 * 128 * 64
    motion = ENTL(ENTLConfig.preset("entl-tiny", motion_encoder=8))
    assert motion.flops_per_frame(16) > plain.flops_per_frame(16)
    # the window only changes temporal attention's mean context, (T + 1) / 2 frames, for every
    # slot (but the 3 goal slots without goal_history: they see their own frame only)
    c, N = plain.config, plain.layout.N
    assert plain.flops_per_frame(32) - plain.flops_per_frame(16) == pytest.approx(3 * c.n_temporal * N * 4 * c.d_model * 8)
    own = ENTL(ENTLConfig.preset("entl-tiny", goal_history=False))
    assert own.flops_per_frame(32) - own.flops_per_frame(16) == pytest.approx(3 * c.n_temporal * (N - 3) * 4 * c.d_model * 8)


def test_the_pixel_encoder_fills_the_token_grid_row_major():
    """One feature per token slot, slot (i, j) from the pixels of grid cell (i, j): changing only
    the top-right quadrant of a 64×64 frame changes the top-right slots of the 4×4 grid most.
    It starts at zero."""
    from entl.model.pixels import PixelEncoder

    torch.manual_seed(0)
    enc = PixelEncoder(4, 8, 16)
    rgb = torch.randint(0, 256, (1, 1, 64, 64, 3), dtype=torch.uint8)
    with torch.no_grad():
        assert not enc(rgb).any()  # it starts at zero: the tokens-only model
        torch.nn.init.normal_(enc.net[-1].weight)
    other = rgb.clone()
    other[..., :32, 32:, :] = 255 - other[..., :32, 32:, :]  # the top-right quadrant
    with torch.no_grad():
        a, b = enc(rgb), enc(other)
    assert a.shape == (1, 1, 16, 8)
    change = (a - b).abs().sum(-1).view(4, 4)  # row-major slots
    quadrants = change.view(2, 2, 2, 2).transpose(1, 2).mean((2, 3))  # [[top-left, top-right], [bottom-...]]
    assert int(quadrants.argmax()) == 1 and quadrants[0, 1] > 3 * quadrants[1, 0]
    with pytest.raises(ValueError, match="square"):
        PixelEncoder(4, 8, 12)


@pytest.mark.parametrize("goal_history", [False, True])
def test_streaming_encoder_equals_full_recompute(make_model, goal_history):
    model = make_model(goal_history=goal_history)
    batch = ENTL.example_batch(model.config, B=2, T=6)
    with torch.no_grad():
        x = model.embed(batch)
        full = model.encode(x)
        cache = KVCache()
        steps = [model.encode(x[:, t:t + 1], cache) for t in range(6)]
        assert cache.frames == 6 and cache.next_pos == 6
        assert torch.allclose(torch.cat(steps, 1), full, atol=1e-5, rtol=1e-5)
        # two frames at once after a cached prefix
        cache = KVCache()
        model.encode(x[:, :3], cache)
        assert torch.allclose(model.encode(x[:, 3:5], cache), full[:, 3:5], atol=1e-5, rtol=1e-5)
        # a trial step against a copy leaves the cache as it was
        trial = KVCache(list(cache.kv), cache.next_pos)
        model.encode(x[:, 5:6], trial)
        assert cache.frames == 5 and trial.frames == 6
        cache.trim(3)
        assert cache.frames == 3 and cache.next_pos == 5


@pytest.mark.parametrize("goal_history", [False, True])
@pytest.mark.parametrize("W", [1, 3, 5])
def test_sliding_context_streaming_equals_banded_full_recompute(make_model, W, goal_history):
    """Past the window, a sliding cache equals a full recompute in which each frame sees W frames."""
    model = make_model(goal_history=goal_history)
    batch = ENTL.example_batch(model.config, B=2, T=12, seed=5)
    with torch.no_grad():
        x = model.embed(batch)
        full = model.encode(x, max_context=W)
        cache = KVCache()
        steps = torch.cat([model.encode(x[:, t:t + 1], cache, max_context=W) for t in range(12)], 1)
        assert cache.frames == W - 1
        assert torch.allclose(steps, full, atol=1e-5, rtol=1e-5)
        assert not torch.allclose(full, model.encode(x), atol=1e-3)  # the band matters past W
        assert torch.equal(model.encode(x[:, :W], max_context=W), model.encode(x[:, :W]))  # windows ≤ W: no change


def test_streaming_embed_with_explicit_previous(make_model):
    """One frame at a time with prev_pose/prev_action equals the shifted full-sequence embedding."""
    model = make_model()
    batch = ENTL.example_batch(model.config, B=2, T=3)
    with torch.no_grad():
        full = model.embed(batch)
        step = {k: v[:, 2:3] for k, v in batch.items()}
        step["prev_pose"], step["prev_action"] = batch["pose"][:, 1:2], batch["action"][:, 1:2]
        step["prev_image"] = batch["image"][:, 1:2]
        # equal up to rounding: a matmul over 1 frame and over 3 may take different kernels
        torch.testing.assert_close(model.embed(step), full[:, 2:3], rtol=1e-6, atol=1e-6)


def test_image_tokens_that_stayed_are_marked(make_model):
    """A frame equal to the one before (a blocked move): every image slot gets ``same_token``."""
    model = make_model()
    batch = ENTL.example_batch(model.config, B=1, T=3)
    batch["image"][:, 2] = batch["image"][:, 1]
    S = model.config.image_tokens
    with torch.no_grad():
        stayed = model.embed(batch)[:, 2, :S]
        fresh = model.embed({**batch, "prev_image": torch.full_like(batch["image"], -1)})[:, 2, :S]
        assert torch.allclose(stayed - fresh, model.same_token.expand(1, S, -1), atol=1e-6)


def test_streaming_steps_match_full_forward(make_model):
    """The agent's protocol: pose from a step with placeholders, action after filling the pose."""
    model = make_model()
    batch = ENTL.example_batch(model.config, B=2, T=6, seed=4)
    full = model(batch, compute_loss=False).logits
    cache = KVCache()
    for t in range(6):
        frame = {k: v[:, t:t + 1] for k, v in batch.items()}
        if t:
            frame["prev_pose"], frame["prev_action"] = batch["pose"][:, t - 1:t], batch["action"][:, t - 1:t]
            frame["prev_image"] = batch["image"][:, t - 1:t]
        blind = {**frame, "pose": torch.zeros_like(frame["pose"]), "action": torch.zeros_like(frame["action"])}
        pose = model.step(blind, cache, commit=False)["pose"]
        assert torch.allclose(pose, full["pose"][:, t:t + 1], atol=1e-5)
        action = model.step({**blind, "pose": frame["pose"]}, cache, commit=False)["action"]
        assert torch.allclose(action, full["action"][:, t:t + 1], atol=1e-5)
        out = model.step(frame, cache)
        assert torch.allclose(out["frame"], full["frame"][:, t:t + 1], atol=1e-5)
    assert cache.frames == 6
    with pytest.raises(ValueError, match="prev_pose"):
        model.step({k: v[:, :1] for k, v in batch.items()}, cache)


def test_step_refuses_incomplete_frames_and_unknown_categories(make_model):
    """A motion model's later frame needs prev_rgb (zeros would be read as I_{t-1}); a trimmed cache
    holding no frame still is past the first; an ObjectNav category without embedding is refused."""
    model = make_model(motion_encoder=4)
    batch = ENTL.example_batch(model.config, B=1, T=2, seed=1, resolution=16)
    cache = KVCache()
    model.step({k: v[:, :1] for k, v in batch.items()}, cache)
    later = {k: v[:, 1:2] for k, v in batch.items()}
    later.update(prev_pose=batch["pose"][:, :1], prev_action=batch["action"][:, :1], prev_image=batch["image"][:, :1])
    with pytest.raises(ValueError, match="prev_rgb"):
        model.step(later, cache)
    model.step({**later, "prev_rgb": batch["rgb"][:, :1]}, cache)
    plain = make_model()
    b = ENTL.example_batch(plain.config, B=1, T=2, seed=1)
    c = KVCache()
    plain.step({k: v[:, :1] for k, v in b.items()}, c, max_context=1)
    assert c.frames == 0 and c.next_pos == 1  # trimmed to nothing, but past the first frame
    with pytest.raises(ValueError, match="prev_pose"):
        plain.step({k: v[:, 1:2] for k, v in b.items()}, c, max_context=1)
    goal = torch.tensor([[[tk.TASK_OBJECTNAV, plain.config.num_categories, 0]]])
    with pytest.raises(ValueError, match="out of range"):
        plain.step({**{k: v[:, :1] for k, v in b.items()}, "goal": goal}, KVCache())


def test_model_counts_and_configs(make_model):
    counts = make_model(object_loss_weight=1.0).param_counts()
    assert counts["object_head"] == (32 + 1) * (5 + 1)  # d_model × (categories + none), and its bias
    assert counts["embeddings"] == make_model().param_counts()["embeddings"]
    with pytest.raises(ValueError, match="n_heads must be ≥ 1"):
        ENTLConfig(n_heads=0)


def test_backward_reaches_every_parameter(make_model):
    model = make_model()
    model.train()
    model(ENTL.example_batch(model.config, B=2, T=4)).loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None]
    assert not missing, missing


def test_the_object_head_reads_what_is_in_view_from_the_image_slots(make_model):
    """``object_loss_weight``: logits (B, T, categories + none) of the image slots only; with a
    zero output layer every logit is 0 and the loss is ln(C + 1), added to the total with its weight."""
    model = make_model(object_loss_weight=0.5)
    batch = ENTL.example_batch(model.config, B=2, T=4)
    C = model.config.num_categories
    batch["visible"] = torch.zeros(2, 4, C)
    batch["visible"][0, 1, 2] = batch["visible"][1, 3, [0, 4]] = 1
    assert object_labels(batch["visible"]).tolist() == [[C, 2, C, C], [C, C, C, -100]]  # none, one, several
    with torch.no_grad():
        model.object_out.weight.zero_()
        model.object_out.bias.zero_()
    out = model(batch)
    assert out.logits["object"].shape == (2, 4, C + 1)
    assert out.losses["object"].item() == pytest.approx(math.log(C + 1), rel=1e-6)
    rest = sum(out.losses[k] for k in ("pose", "action", "frame"))
    assert out.loss.item() == pytest.approx((rest + 0.5 * out.losses["object"]).item(), rel=1e-6)
    # a goal, pose or action of frame t does not reach it (group C)
    other = {**batch, "goal": torch.zeros_like(batch["goal"]), "action": (batch["action"] + 1) % tk.NUM_ACTIONS}
    assert torch.equal(model(other, compute_loss=False).logits["object"][:, :1],
                       model(batch, compute_loss=False).logits["object"][:, :1])
    with pytest.raises(ValueError, match="visible"):
        model({k: v for k, v in batch.items() if k != "visible"})
    assert "object" not in make_model()(batch).losses  # off by default: no head, no loss


def test_the_task_slot_carries_the_objectnav_category(make_model):
    """Two categories give different task slots; a checkpoint from before that feature loads
    with it zero (the model it was trained as)."""
    model = make_model()
    goal = torch.tensor([[[tk.TASK_OBJECTNAV, 1, 0], [tk.TASK_OBJECTNAV, 2, 0]]])
    task_slots = model.embed_goal(goal)[0, :, 0]
    assert not torch.equal(task_slots[0], task_slots[1])
    state = {k: v for k, v in model.state_dict().items() if k != "task_category.weight"}
    fresh = make_model()
    fresh.load_weights(state)
    assert not fresh.task_category.weight.any()
    pn = torch.tensor([[[tk.TASK_POINTNAV, 5, 6]]])
    assert torch.equal(fresh.embed_goal(goal)[0, 0, 0], fresh.embed_goal(goal)[0, 1, 0])  # old: category not there
    assert torch.equal(fresh.embed_goal(pn), model.embed_goal(pn))  # PointNav goals: unchanged
