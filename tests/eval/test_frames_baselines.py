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
