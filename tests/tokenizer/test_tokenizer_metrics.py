"""Metrics with hand-checked answers."""

import numpy as np
import pytest

from entl.tokenizer import metrics


def test_psnr_of_a_known_error():
    a = np.zeros((1, 4, 4, 3), np.uint8)
    b = np.full((1, 4, 4, 3), 255, np.uint8)
    assert metrics.psnr(a, b) == pytest.approx(0.0)
    b = np.full((1, 4, 4, 3), 1, np.uint8)  # mse 1 -> 20 log10(255)
    assert metrics.psnr(a, b) == pytest.approx(20 * np.log10(255))
    assert metrics.psnr(a, a) == 100.0  # capped, not inf


def test_ssim_is_one_for_identical_images():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (2, 16, 16, 3), dtype=np.uint8)
    assert metrics.ssim(a, a) == pytest.approx(1.0)
    assert metrics.ssim(a, 255 - a) < 0.5


def test_usage_and_perplexity():
    counts = metrics.code_counts(np.array([[0, 1], [2, 3]]), 8)
    assert metrics.codebook_usage(counts) == 0.5
    assert metrics.perplexity(counts) == pytest.approx(4.0)  # four codes, equally often
    assert metrics.perplexity(metrics.code_counts(np.zeros(10, int), 8)) == pytest.approx(1.0)


def test_consecutive_pairs_skip_episode_starts_and_gaps():
    starts = np.array([0, 5])
    index = np.array([3, 4, 5, 6, 8])
    # 4 follows 3; 5 starts an episode; 6 follows 5; 8 does not follow 6
    assert metrics.consecutive_pairs(starts, index).tolist() == [1, 3]
