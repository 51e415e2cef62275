"""A reconstruction grid: evaluation frames in the top row, their reconstructions below.

With ``objects``, one frame per object category, each with that category alone in view (a
valid ObjectNav goal state): whether a tokenizer keeps the objects an ObjectNav agent must tell
apart shows at a glance.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from entl.data import Dataset
from entl.fileio import atomic_path
from entl.tokenizer.frames import check_resolution, eval_episodes, read_frames


def grid_image(originals: np.ndarray, recons: np.ndarray, scale: int = 1, pad: int = 2) -> np.ndarray:
    """Two rows of (N, H, W, 3) uint8 tiles with white gutters, upscaled by ``scale``."""
    n, h, w, _ = originals.shape
    img = np.full((2 * h + 3 * pad, n * w + (n + 1) * pad, 3), 255, np.uint8)
    for row, tiles in enumerate((originals, recons)):
        for i, t in enumerate(tiles):
            y, x = pad + row * (h + pad), pad + i * (w + pad)
            img[y:y + h, x:x + w] = t
    return img.repeat(scale, 0).repeat(scale, 1) if scale > 1 else img


def object_frames(visible: np.ndarray, index: np.ndarray, n: int) -> tuple[np.ndarray, list[int]]:
    """Frames of ``index`` with one category alone in view: the middle one of each category's,
    for the first ``n`` categories that have any (by category), and those categories."""
    vis = visible[index]
    single = vis.sum(1) == 1
    frames, cats = [], []
    for c in range(vis.shape[1]):
        hits = index[single & vis[:, c]]
        if len(hits) and len(cats) < n:
            frames.append(hits[len(hits) // 2])
            cats.append(c)
    return np.array(frames, np.int64), cats


def write_recon_grid(tokenizer, data_dir: str | os.PathLike, out: str | os.PathLike, *, n: int = 8,
                     split: str = "auto", scale: int | None = None, objects: bool = False) -> tuple[Path, list[str]]:
    """Pick ``n`` evaluation frames spread over the episodes (with ``objects``, one per object
    category in view) and write the grid as PNG; return its path and, with ``objects``, the
    category of each column."""
    import imageio.v3 as iio

    from entl.errors import EntlError

    ds = Dataset(data_dir)
    check_resolution(ds, tokenizer.resolution)
    episodes = eval_episodes(ds, tokenizer.cfg.holdout_fraction, split)
    index = np.concatenate([np.arange(ds.episode_starts[e], ds.episode_ends[e]) for e in episodes])
    names: list[str] = []
    if objects:
        pick, cats = object_frames(np.asarray(ds.array("visible")), index, n)
        if not len(pick):
            raise EntlError(f"no evaluation frame of {data_dir} has one object category alone in view; "
                            "drop --objects or collect more tours")
        names = [ds.categories[c] for c in cats]
    else:
        pick = np.unique(index[np.linspace(0, len(index) - 1, min(n, len(index))).round().astype(int)])
    originals = read_frames(ds, pick)
    recons = tokenizer.reconstruct(originals)
    scale = scale or max(1, 128 // tokenizer.resolution)  # tiles at least 128 px so they can be seen
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        iio.imwrite(tmp, grid_image(originals, recons, scale))
    return out, names
