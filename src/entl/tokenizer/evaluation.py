"""Scoring a tokenizer on held-out frames, beside the repeat-last-frame baseline.

Metrics are computed on the frames that have a predecessor in their episode, so the
tokenizer's reconstruction SSIM and the repeat-last baseline's SSIM are on the same frames:
a future-frame model decoded through this tokenizer can only beat copying the last frame if
the first number is above the second.
"""

from __future__ import annotations

import os

import numpy as np

from entl.data import Dataset
from entl.tokenizer import metrics
from entl.tokenizer.frames import check_resolution, episode_frames, eval_episodes, read_frames


def evaluate(tokenizer, data_dir: str | os.PathLike, *, split: str = "auto", max_frames: int | None = 2000,
             batch_size: int | None = None) -> dict:
    """Reconstruction and codebook metrics of ``tokenizer`` on a dataset's evaluation frames.

    :param split: ``auto`` (held-out episodes of a ``train`` dataset, all of any other),
        ``holdout`` or ``all``.
    :param max_frames: cap on frames scored (whole episodes, evenly spaced); None for all.
    """
    ds = Dataset(data_dir)
    check_resolution(ds, tokenizer.resolution)
    episodes = eval_episodes(ds, tokenizer.cfg.holdout_fraction, split)
    index = episode_frames(ds, episodes, max_frames)
    frames = read_frames(ds, index)
    tokens = tokenizer.encode(frames, batch_size).numpy()
    recon = tokenizer.decode(tokens, batch_size)

    pos = metrics.consecutive_pairs(ds.episode_starts, index)  # frames with a predecessor
    scored = pos if len(pos) else np.arange(len(index))
    counts = metrics.code_counts(tokens, tokenizer.vocab_size)
    out = {
        "psnr": metrics.psnr(frames[scored], recon[scored]),
        "ssim": metrics.ssim(frames[scored], recon[scored]),
        "codebook_usage": metrics.codebook_usage(counts),
        "perplexity": metrics.perplexity(counts),
        "baseline_repeat_last_ssim": metrics.ssim(frames[pos - 1], frames[pos]) if len(pos) else None,
        "baseline_repeat_last_psnr": metrics.psnr(frames[pos - 1], frames[pos]) if len(pos) else None,
        # the baseline a model decoding through this tokenizer would face: decode(encode(last))
        "baseline_tokenized_repeat_last_ssim": metrics.ssim(recon[pos - 1], frames[pos]) if len(pos) else None,
        "frames": int(len(scored)),
        "episodes": int(len(np.unique(np.searchsorted(ds.episode_ends, index, side="right")))),
        "data": str(data_dir),
        "split": split,
        "tokenizer_hash": tokenizer.hash,
        "vocab_size": tokenizer.vocab_size,
        "grid": list(tokenizer.grid),
        "precision": {"encode": tokenizer.encode_precision, "decode": tokenizer.precision},
    }
    return out
