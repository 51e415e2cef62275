"""Which frames of a dataset the tokenizer trains and is evaluated on, and reading them.

The last ``holdout_fraction`` of a dataset's episodes (at least one, when there are two or
more) never enter training; ``eval`` scores them when given the same ``train`` dataset, and
scores every episode of a ``val`` or ``shift`` dataset, which training never saw.
"""

from __future__ import annotations

import numpy as np

from entl.data import Dataset
from entl.errors import EntlError

EVAL_SPLITS = ("auto", "holdout", "all")


def holdout_count(num_episodes: int, fraction: float) -> int:
    if num_episodes < 2 or fraction <= 0:
        return 0
    return min(num_episodes - 1, max(1, round(num_episodes * fraction)))


def train_episodes(ds: Dataset, fraction: float) -> np.ndarray:
    return np.arange(ds.num_episodes - holdout_count(ds.num_episodes, fraction))


def eval_episodes(ds: Dataset, fraction: float, which: str = "auto") -> np.ndarray:
    """Episode indices to evaluate on: the held-out tail, or all (``auto``: by the split)."""
    if which == "auto":
        which = "holdout" if ds.settings.get("split", "train") == "train" else "all"
    if which == "all":
        return np.arange(ds.num_episodes)
    k = holdout_count(ds.num_episodes, fraction)
    if k == 0:
        raise EntlError(f"{ds.root} has {ds.num_episodes} episode(s): too few to hold one out; "
                        f"evaluate on a separate dataset (e.g. a `val` collection) or pass --split all")
    return np.arange(ds.num_episodes - k, ds.num_episodes)


def check_resolution(ds: Dataset, resolution: int) -> None:
    if ds.frames == 0:
        raise EntlError(f"{ds.root} has no frames; collect some with `entl collect`")
    if ds.resolution != resolution:
        raise EntlError(f"{ds.root} holds {ds.resolution}x{ds.resolution} frames but the tokenizer takes "
                        f"{resolution}x{resolution}; pick a preset of that resolution or collect at "
                        f"--resolution {resolution}")


def episode_frames(ds: Dataset, episodes: np.ndarray, max_frames: int | None = None) -> np.ndarray:
    """Global frame indices of ``episodes``; with ``max_frames``, whole episodes evenly spaced."""
    episodes = np.asarray(episodes)
    lengths = ds.episode_lengths()[episodes]
    if max_frames is not None and lengths.sum() > max_frames:
        keep = max(1, int(len(episodes) * max_frames / lengths.sum()))
        episodes = episodes[np.linspace(0, len(episodes) - 1, keep).round().astype(int)]
    return np.concatenate([np.arange(ds.episode_starts[e], ds.episode_ends[e]) for e in episodes])


def read_frames(ds: Dataset, index: np.ndarray) -> np.ndarray:
    """RGB of sorted global frame indices, reading contiguous runs in one call each."""
    index = np.asarray(index)
    if len(index) == 0:
        return np.zeros((0, ds.resolution, ds.resolution, 3), np.uint8)
    breaks = np.flatnonzero(np.diff(index) != 1) + 1
    runs = np.split(index, breaks)
    return np.concatenate([ds.rgb(int(r[0]), int(r[-1]) + 1) for r in runs])
