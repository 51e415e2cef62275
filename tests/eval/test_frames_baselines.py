"""The copy baselines of the future-frame evaluation, on frames whose answer is known."""

import numpy as np
import pytest

from entl.eval.frames import repeat_last_ssim_steps
from entl.tokenizer.metrics import ssim_per_image


def test_each_rollout_gets_the_copy_baseline_it_could_have():
    rng = np.random.default_rng(0)
    a, b = (rng.integers(0, 256, (16, 16, 3), dtype=np.uint8) for _ in range(2))
    frames = np.stack([a, a, b, b, b, b, b])  # the scene changes once, between frames 1 and 2, then stays
    s_ab = float(ssim_per_image(a[None], b[None])[0])
    assert s_ab < 0.1  # unrelated noise images
    open_loop, reseeded = repeat_last_ssim_steps(frames, c=1)
    # open loop has only frame 1 (= a) to copy: every target (b) is missed
    assert open_loop == pytest.approx([s_ab] * 5)
    # reseeded is given each true frame in turn: only the first step, across the change, is missed
    assert reseeded == pytest.approx([s_ab, 1, 1, 1, 1])


def test_the_tokenized_copies_and_the_ceiling_score_reconstructions_against_the_raw_frames():
    from entl.eval.frames import copy_baselines

    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (8, 16, 16, 3), dtype=np.uint8)  # every frame unrelated to the others
    # a perfect tokenizer: its copies are the raw copies and its ceiling is 1 at every step
    same = copy_baselines(frames, frames.copy(), c=2)
    assert same["ceil"] == pytest.approx([1.0] * 5)
    for raw, tok in (("rep", "rep_tok"), ("rep_reseed", "rep_tok_reseed")):
        np.testing.assert_allclose(same[tok], same[raw])
    assert same["rep_reseed"].max() < 0.1  # copying frame c+k-1 never hits frame c+k here
    # a lossy one: each reconstruction is its frame with every pixel but one row black
    recon = np.zeros_like(frames)
    recon[:, 0] = frames[:, 0]
    lossy = copy_baselines(frames, recon, c=2)
    target = frames[3:8]
    np.testing.assert_allclose(lossy["ceil"], ssim_per_image(recon[3:8], target))
    np.testing.assert_allclose(lossy["rep_tok"], ssim_per_image(np.repeat(recon[2][None], 5, 0), target))
    np.testing.assert_allclose(lossy["rep_tok_reseed"], ssim_per_image(recon[2:7], target))
    assert (lossy["ceil"] < 1).all() and (lossy["ceil"] > lossy["rep_tok_reseed"]).all()
