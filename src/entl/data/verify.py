"""``entl data info`` and ``entl data verify``: what a dataset holds, and whether it is intact."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from entl.data.store import FRAME_ARRAYS, OPTIONAL_FRAME_ARRAYS, _tree_checksum, read_manifest, read_settings, read_shard


def info(root: str | Path) -> dict:
    """Summary of a dataset: frames, episodes, shards, episode lengths, settings, bytes on disk."""
    root = Path(root)
    m = read_manifest(root)
    settings = read_settings(root)
    lengths = []
    for s in m["shards"]:
        ends = np.asarray(read_shard(root / s["name"])["episode_ends"][...])
        lengths.extend(np.diff(np.concatenate([[0], ends])).tolist())
    size = sum(f.stat().st_size for s in m["shards"] for f in (root / s["name"]).rglob("*") if f.is_file())
    return {
        "frames": m["frames"], "episodes": m["episodes"], "shards": len(m["shards"]),
        "min_episode_len": int(min(lengths)) if lengths else 0,
        "mean_episode_len": float(np.mean(lengths)) if lengths else 0.0,
        "max_episode_len": int(max(lengths)) if lengths else 0,
        "bytes": size, "bytes_per_frame": round(size / max(1, m["frames"]), 1),
        **{k: settings.get(k) for k in ("split", "resolution", "noise", "seed")},
    }


def verify(root: str | Path, progress: bool = False) -> list[str]:
    """Check every shard of the manifest: present, checksum as recorded, arrays consistent and
    readable (every chunk decoded: half a minute for 120k frames, hence ``progress``). Returns one
    line per problem (empty when the dataset is intact)."""
    from tqdm import tqdm

    root = Path(root)
    m = read_manifest(root)
    problems = []
    for s in tqdm(m["shards"], desc="verify", unit="shard", disable=not progress, dynamic_ncols=True):
        path = root / s["name"]
        if not path.exists():
            problems.append(f"{s['name']}: missing")
            continue
        if _tree_checksum(path, skip=("entl-shard.json",)) != s["checksum"]:
            problems.append(f"{s['name']}: checksum mismatch (corrupt or truncated)")
            continue
        try:  # what resuming the collection reads
            entry = json.loads((path / "entl-shard.json").read_text())
            if entry.get("checksum") != s["checksum"]:
                raise ValueError("another shard's entry")
        except (OSError, ValueError) as exc:
            problems.append(f"{s['name']}: entl-shard.json damaged or missing ({exc}); resuming its collection would fail")
            continue
        try:
            shard = read_shard(path)
            n = int(np.asarray(shard["episode_ends"][...])[-1])
            for k in FRAME_ARRAYS + tuple(k for k in OPTIONAL_FRAME_ARRAYS if k in shard):
                arr = np.asarray(shard[k][...])  # decodes every chunk
                if len(arr) != n:
                    raise ValueError(f"array {k} has {len(arr)} frames, episode_ends says {n}")
            if n != s["frames"]:
                raise ValueError(f"{n} frames, manifest says {s['frames']}")
        except Exception as exc:  # any decoding failure names the shard
            problems.append(f"{s['name']}: unreadable ({type(exc).__name__}: {exc})")
    return problems
