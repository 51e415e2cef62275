"""Pictures for the report: training curves, a rollout map, a future-frame grid, a video.
Each is written whole or not at all (a killed report leaves no half picture beside report.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from entl.fileio import atomic_path, read_jsonl


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def training_curves(run: Path, path: Path) -> Path | None:
    """Per-head train and validation loss against step, from ``RUN/metrics.jsonl``."""
    log = Path(run) / "metrics.jsonl"
    if not log.exists():
        return None
    rows = read_jsonl(log)  # a torn last line (a killed run) is left out, not an error
    plt = _plt()
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.4))
    for ax, key in zip(axes, ("loss", "pose", "action", "frame")):
        for split, style in (("train", "-"), ("val", "o-")):
            # a diverged step's loss is logged as null: no point, not a break in the figure
            pts = [(r["step"], r[key]) for r in rows if r.get("split") == split and isinstance(r.get(key), (int, float))]
            if pts:
                s, v = zip(*pts)
                ax.plot(s, v, style, label=split, markersize=3)
        ax.set_title("total loss" if key == "loss" else f"{key} head")
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path


def rollout_figure(top: np.ndarray, scale: dict, path_xz: np.ndarray, goal_xz, frames: list, path: Path,
                   title: str = "", blocked_xz: np.ndarray | None = None) -> Path:
    """Top-down map with the agent's path (left) beside first-person frames along it (right).

    ``goal_xz`` is one point (x, z) or several (an ObjectNav goal's instances); ``blocked_xz``
    marks where moves were blocked (a wall or an object in the way).
    """
    plt = _plt()
    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_axes([0.0, 0.08, 0.42, 0.84])  # room below for the legend
    ax.imshow(top)

    def px(xz):
        xz = np.asarray(xz, float).reshape(-1, 2)
        return xz[:, 0] * scale["x_scale"] + scale["x_offset"], xz[:, 1] * scale["z_scale"] + scale["z_offset"]

    x, z = px(path_xz)
    ax.plot(x, z, "-", color="orange", lw=2)
    ax.plot(x[0], z[0], "o", color="lime", ms=8, label="start")
    ax.plot(x[-1], z[-1], "s", color="red", ms=7, label="stop")
    if goal_xz is not None:
        ax.plot(*px(goal_xz), "*", color="magenta", ms=14, ls="none", label="goal")
    if blocked_xz is not None and len(blocked_xz):
        ax.plot(*px(blocked_xz), "x", color="red", ms=6, ls="none", label=f"blocked move ({len(blocked_xz)})")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=4, fontsize=8)
    fig.suptitle(title, x=0.01, ha="left", fontsize=10)  # may be wider than the map
    ax.axis("off")
    k = min(8, len(frames))
    idx = np.linspace(0, len(frames) - 1, k).astype(int)
    for j, i in enumerate(idx):
        a = fig.add_axes([0.44 + (j % 4) * 0.14, 0.48 - (j // 4) * 0.46, 0.13, 0.42])
        a.imshow(frames[i])
        a.set_title(f"t={i}", fontsize=8)
        a.axis("off")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path


def frame_grid(examples: list[dict], path: Path) -> Path | None:
    """Per example: ground truth / predicted (reseeded) / predicted (open loop) over 5 steps."""
    if not examples:
        return None
    plt = _plt()
    h = len(examples[0]["truth"])
    rows = 3 * len(examples)
    fig, axes = plt.subplots(rows, h + 1, figsize=(1.6 * (h + 1), 1.6 * rows))
    for e, ex in enumerate(examples):
        for r, (name, imgs) in enumerate((("truth", ex["truth"]), ("pred", ex["pred_reseed"]),
                                          ("open loop", ex["pred_noreseed"]))):
            row = axes[3 * e + r]
            row[0].imshow(ex["context"] if r == 0 else np.zeros_like(ex["context"]))
            row[0].set_ylabel(name, fontsize=8)
            if r == 0:
                row[0].set_title("last seen", fontsize=8)
            for k in range(h):
                row[k + 1].imshow(imgs[k])
                if e == 0 and r == 0:
                    row[k + 1].set_title(f"t+{k + 1}", fontsize=8)
            for a in row:
                a.set_xticks([])
                a.set_yticks([])
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path


def video(frames: list[np.ndarray], path: Path, fps: int = 8, scale: int = 4) -> Path:
    """An animated GIF of first-person frames (upscaled so a person can see them)."""
    import imageio.v2 as imageio

    big = [np.repeat(np.repeat(f, scale, 0), scale, 1) for f in frames]
    with atomic_path(path) as tmp:  # duration: milliseconds per frame (imageio's Pillow plugin)
        imageio.mimsave(tmp, big, duration=1000 / fps, loop=0)
    return path
