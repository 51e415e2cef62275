"""Image and codebook metrics, as pure functions on numpy arrays.

* ``psnr``: over uint8 images, peak 255, mean of per-image PSNR (dB).
* ``ssim``: scikit-image's SSIM per image (colour channels averaged), then the mean.
* ``codebook_usage``: fraction of the vocabulary that occurs at least once.
* ``perplexity``: exp of the entropy of code frequencies; equals the vocabulary size when
  every code is used equally, 1 when one code takes everything.
"""

from __future__ import annotations

import numpy as np


def psnr_per_image(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, H, W, 3) uint8 pairs -> (N,) PSNR in dB; identical images give inf."""
    err = (a.astype(np.float64) - b.astype(np.float64)) ** 2
    mse = err.reshape(len(a), -1).mean(axis=1)
    with np.errstate(divide="ignore"):
        return 10 * np.log10(255.0 ** 2 / mse)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    # Capped at 100 dB so one identical pair does not make the mean infinite.
    return float(np.minimum(psnr_per_image(a, b), 100.0).mean())


def ssim_per_image(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from skimage.metrics import structural_similarity

    return np.array([structural_similarity(x, y, channel_axis=-1, data_range=255) for x, y in zip(a, b)])


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    return float(ssim_per_image(a, b).mean()) if len(a) else float("nan")


def code_counts(tokens: np.ndarray, vocab_size: int) -> np.ndarray:
    return np.bincount(np.asarray(tokens).reshape(-1).astype(np.int64), minlength=vocab_size)


def codebook_usage(counts: np.ndarray) -> float:
    return float((counts > 0).mean())


def perplexity(counts: np.ndarray) -> float:
    p = counts[counts > 0] / counts.sum()
    return float(np.exp(-(p * np.log(p)).sum()))


def consecutive_pairs(episode_starts: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Positions ``i`` in ``index`` (sorted global frames) whose frame's predecessor in the
    same episode is ``index[i-1]``: the frames the repeat-last-frame baseline can score."""
    index = np.asarray(index)
    ok = np.zeros(len(index), bool)
    ok[1:] = np.diff(index) == 1
    ok &= ~np.isin(index, episode_starts)  # first frames of episodes have no predecessor
    return np.flatnonzero(ok)
