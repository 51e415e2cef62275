"""Zarr v3 shard store: lossless (zstd) episodes concatenated with an ``episode_ends`` index.

A shard holds whole episodes. Per frame ``t`` (arrays of length N = frames in the shard):

* ``rgb``      (N, H, W, 3) uint8  the observation at t
* ``action``   (N,) int8           the action taken after observing t (the last frame: Stop)
* ``expert_action`` (N,) int8      the planner's action at t, the training label (differs from
  ``action`` only where the collection perturbed the expert, ``--perturb``)
* ``pose``     (N, 4) float32      x, y (m), heading θ (deg), camera pitch (deg), world frame
* ``visible``  (N, C) bool         per category: in view, unoccluded, within 1.5 m
* ``target``   (N,) int16          category the expert is heading for at t (-1: none)
* ``target_instance`` (N,) int16   only in tours: the object (instance index) the expert is
  heading for at t; it tells apart two legs in a row whose targets share a category
* ``point_goal`` (N, 2) float32    only in PointNav collections (``entl collect --policy`` or
  ``--explore``): the PointNav goal (x, y m, world frame) the expert labels head for
* ``object_goal`` (N,) int16       only in ObjectNav collections (``entl collect --explore
  objectnav``): the goal category the expert labels search for

Per episode (length E): ``episode_ends`` (exclusive end index of each episode, int64),
``scene_seed``, ``episode_seed`` (int64); the group's attributes carry the settings and
each episode's target order.

A shard is written into ``<name>.tmp`` and published by ``os.rename`` only when complete, so a
reader never sees a partial shard; a crash leaves only a ``.tmp`` that the next run discards.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from entl.errors import EntlError
from entl.fileio import fsync_dir, fsync_tree

FRAME_ARRAYS = ("rgb", "action", "expert_action", "pose", "visible", "target")
# in a shard only when every one of its episodes has them
OPTIONAL_FRAME_ARRAYS = ("point_goal", "object_goal", "target_instance")
SMALL_ARRAYS = ("action", "expert_action", "pose", "visible", "target") + OPTIONAL_FRAME_ARRAYS
EPISODE_ARRAYS = ("episode_ends", "scene_seed", "episode_seed")
MANIFEST = "manifest.json"
SETTINGS = "collection.json"
RGB_CHUNK = 256  # frames per rgb chunk: ~3 MB raw at 64x64, a good zstd block and read unit


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.zarr"


@dataclass
class EpisodeBuffer:
    """Frames of finished episodes held in memory until the shard is written."""

    frames: dict[str, list] = field(default_factory=lambda: {k: [] for k in FRAME_ARRAYS + OPTIONAL_FRAME_ARRAYS})
    episode_ends: list[int] = field(default_factory=list)
    scene_seed: list[int] = field(default_factory=list)
    episode_seed: list[int] = field(default_factory=list)
    target_orders: list[list[int]] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return self.episode_ends[-1] if self.episode_ends else 0

    def add_episode(self, episode: dict, *, scene_seed: int, episode_seed: int, target_order) -> None:
        n = len(episode["action"])
        for k in FRAME_ARRAYS + OPTIONAL_FRAME_ARRAYS:
            if k not in episode and k in OPTIONAL_FRAME_ARRAYS:
                if self.frames[k]:
                    raise ValueError(f"episode lacks {k!r}, which the earlier episodes of this shard have")
                continue
            if len(episode[k]) != n:
                raise ValueError(f"episode array {k!r} has {len(episode[k])} frames, expected {n}")
            if k in OPTIONAL_FRAME_ARRAYS and self.episode_ends and not self.frames[k]:
                raise ValueError(f"episode has {k!r}, which the earlier episodes of this shard lack")
            self.frames[k].append(np.asarray(episode[k]))
        self.episode_ends.append(self.num_frames + n)
        self.scene_seed.append(int(scene_seed))
        self.episode_seed.append(int(episode_seed))
        self.target_orders.append([int(t) for t in target_order])


def _codec():
    import zarr

    return [zarr.codecs.ZstdCodec(level=3)]


def _tree_checksum(path: Path, skip: tuple[str, ...] = ()) -> str:
    """sha256 over every file of a store (relative path and bytes), in sorted order."""
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file() and p.name not in skip):
        h.update(str(f.relative_to(path)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _file_sizes(path: Path) -> dict[str, int]:
    """{relative path: bytes} of every file of a store: what opening a dataset checks, by ``stat``
    alone (zarr reads a missing chunk as zeros, so a deleted file would otherwise go unnoticed)."""
    return {str(f.relative_to(path)): f.stat().st_size for f in sorted(path.rglob("*"))
            if f.is_file() and f.name != "entl-shard.json"}


def check_shard_files(root: Path, entry: dict) -> None:
    """Raise ``EntlError`` naming the shard where a file its entry records is missing or of
    another size, or one it does not record is there (entries written before ``files``: unchecked)."""
    if "files" not in entry:
        return
    path = root / entry["name"]
    if not path.is_dir():
        raise EntlError(f"shard {path} is missing; run `entl data verify {root}` and re-run the collection")
    now = _file_sizes(path)
    missing = sorted(set(entry["files"]) - set(now))
    other = sorted(f for f in set(entry["files"]) & set(now) if entry["files"][f] != now[f])
    added = sorted(set(now) - set(entry["files"]))
    if missing or other or added:
        what = (f"missing {', '.join(missing[:3])}" if missing else
                f"{', '.join(other[:3])} of another size (truncated?)" if other else f"unknown files {', '.join(added[:3])}")
        raise EntlError(f"shard {path} is damaged ({what}); run `entl data verify {root}` and re-run the `entl "
                        "collect` command that made it (it remakes damaged shards once they are moved away)")


def publish_shard(root: str | os.PathLike, index: int, buf: EpisodeBuffer, attrs: dict,
                  extra: dict | None = None) -> dict:
    """Write ``buf`` as shard ``index`` of ``root`` atomically; return its manifest entry
    (``extra``, e.g. timings, is added to the entry but not to the checksum)."""
    import zarr

    root = Path(root)
    final = root / shard_name(index)
    tmp = root / (shard_name(index) + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    group = zarr.open_group(str(tmp), mode="w", zarr_format=3)
    for k in FRAME_ARRAYS + tuple(k for k in OPTIONAL_FRAME_ARRAYS if buf.frames[k]):
        data = np.concatenate(buf.frames[k], axis=0)
        chunks = (RGB_CHUNK,) + data.shape[1:] if k == "rgb" else (max(1, len(data)),) + data.shape[1:]
        arr = group.create_array(k, shape=data.shape, dtype=data.dtype, chunks=chunks, compressors=_codec())
        arr[...] = data
    for k in EPISODE_ARRAYS:
        data = np.asarray(getattr(buf, k), dtype=np.int64)
        arr = group.create_array(k, shape=data.shape, dtype=data.dtype, chunks=data.shape, compressors=_codec())
        arr[...] = data
    group.attrs.update({**attrs, "target_orders": buf.target_orders})
    entry = {
        "name": final.name,
        "frames": buf.num_frames,
        "episodes": len(buf.episode_ends),
        "min_episode_len": int(np.diff([0] + buf.episode_ends).min()),
        "checksum": _tree_checksum(tmp),
        "files": _file_sizes(tmp),
        **(extra or {}),
    }
    (tmp / "entl-shard.json").write_text(json.dumps(entry))  # lets resume trust a published shard
    fsync_tree(tmp)  # on disk before it is published: a power loss leaves a whole shard or none
    if final.exists():  # moved aside whole before it is deleted: a kill never leaves half a shard at final
        stale = final.with_name(final.name + ".stale")
        shutil.rmtree(stale, ignore_errors=True)
        os.rename(final, stale)
        os.rename(tmp, final)
        fsync_dir(root)  # the renames themselves, before the old shard goes
        shutil.rmtree(stale)
    else:
        os.rename(tmp, final)
        fsync_dir(root)  # the rename itself
    return entry


def read_shard_entry(root: str | os.PathLike, index: int) -> dict | None:
    """The manifest entry a published shard was written with, or None if it is not published."""
    meta = Path(root) / shard_name(index) / "entl-shard.json"
    if not meta.exists():
        return None
    try:
        entry = json.loads(meta.read_text())
        if isinstance(entry, dict) and "frames" in entry and "name" in entry:
            return entry
    except json.JSONDecodeError:
        pass
    raise EntlError(f"{meta} is damaged (not a shard's entry); delete {meta.parent} and re-run the `entl collect` "
                    "command that made it: it makes the shard again")


def read_shard(path: str | os.PathLike) -> dict:
    """Open one shard: a dict of zarr arrays (read lazily) plus ``attrs``."""
    import zarr

    try:
        group = zarr.open_group(str(path), mode="r", zarr_format=3)
        out = {k: group[k] for k in FRAME_ARRAYS + EPISODE_ARRAYS}
        out.update({k: group[k] for k in OPTIONAL_FRAME_ARRAYS if k in group})
    except Exception as exc:  # zarr raises many types for damaged stores
        raise EntlError(f"shard {path} is corrupt or truncated ({type(exc).__name__}: {exc}); "
                        f"run `entl data verify {Path(path).parent}` and re-run the collection") from exc
    out["attrs"] = dict(group.attrs)
    return out


def not_a_dataset(root: str | os.PathLike) -> EntlError:
    """The error for a directory without a manifest; a collection's root names its splits."""
    root = Path(root)
    splits = sorted(d.name for d in root.iterdir() if (d / MANIFEST).is_file()) if root.is_dir() else []
    if splits:
        return EntlError(f"{root} holds datasets, not one: give one of its splits, e.g. {root / splits[0]} "
                         f"(found: {', '.join(splits)})")
    return EntlError(f"{root} is not an ENTL dataset (no {MANIFEST}); give a directory written by `entl collect`")


def read_manifest(root: Path) -> dict:
    """``root``'s manifest, checked: a missing or damaged one is a clear ``EntlError``."""
    path = root / MANIFEST
    if not path.exists():
        raise not_a_dataset(root)
    try:
        m = json.loads(path.read_text())
        ok = isinstance(m, dict) and all(isinstance(e, dict) and "name" in e and "frames" in e for e in m["shards"])
    except (json.JSONDecodeError, KeyError, TypeError):
        ok = False
    if not ok:
        raise EntlError(f"{path} is damaged (not a manifest of shards); re-run the `entl collect` command that made "
                        "it: it resumes from the shards on disk")
    return m


def read_settings(root: Path, advice: str = "collect the dataset again into a new directory") -> dict:
    """``root``'s collection settings ({} where it has none). A damaged file is rebuilt from a
    published shard's attributes (each shard keeps the settings it was collected with); with no
    such shard it is a clear error that ends with ``advice``."""
    path = Path(root) / SETTINGS
    if not path.exists():
        return {}
    try:
        settings = json.loads(path.read_text())
        if isinstance(settings, dict):
            return settings
    except ValueError:
        pass
    except OSError as exc:
        raise EntlError(f"{path} cannot be read ({exc}); {advice}") from None
    settings = settings_from_shards(Path(root))
    if settings is None:
        raise EntlError(f"{path} is damaged (not a JSON object of settings) and no published shard holds a copy; "
                        f"{advice}")
    return settings


def check_training_split(root: str | os.PathLike, flag: str = "--data") -> None:
    """Refuse to train on a collection of houses that evaluation draws from: any split but ``train``
    (``val``, ``shift`` and their factors hold the reported episodes; ``dev``, those settings are
    chosen on). A validation loss may read them (``--val-data``); training may not."""
    split = read_settings(Path(root)).get("split")
    if split is not None and split != "train":
        raise EntlError(f"{flag} {root} was collected on the {split!r} houses, which evaluation draws its episodes "
                        f"from: a model trained on them would be scored on houses it has seen; train on a "
                        f"collection of `entl collect --split train` (a {split} one may be --val-data)")


def settings_from_shards(root: Path) -> dict | None:
    """The collection settings kept in the attributes of ``root``'s first readable published shard."""
    for shard in sorted(root.glob("shard-*.zarr")):
        if not (shard / "entl-shard.json").exists():  # never published
            continue
        try:
            attrs = read_shard(shard)["attrs"]
        except EntlError:
            continue
        if "format" in attrs:
            return {k: v for k, v in attrs.items() if k not in ("shard", "target_orders")}
    return None


class Dataset:
    """Read access to a collected dataset directory.

    Non-image arrays of every shard are loaded into memory at open (they are small);
    ``rgb`` stays on disk and is read per episode or per frame range.

    :param root: dataset directory written by ``entl collect``.
    """

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        if not (self.root / SETTINGS).exists():
            raise EntlError(f"{self.root} is incomplete (no {SETTINGS}); re-run the `entl collect` command that "
                            "made it")
        self.settings = read_settings(self.root)
        from entl.data.collect import READABLE_FORMATS

        if self.settings.get("format") not in READABLE_FORMATS:
            raise EntlError(f"{self.root} was collected by another version of entl (format "
                            f"{self.settings.get('format')}, this one reads {', '.join(map(str, READABLE_FORMATS))}); "
                            "collect it again")
        for s in self.manifest["shards"]:
            check_shard_files(self.root, s)
        self.shards = [read_shard(self.root / s["name"]) for s in self.manifest["shards"]]
        # global frame offset of each shard, and per-episode (shard, start, end) in global frames
        self._shard_offsets = np.cumsum([0] + [s["frames"] for s in self.manifest["shards"]])
        ends = []
        for i, (shard, entry) in enumerate(zip(self.shards, self.manifest["shards"])):
            e = self._read(i, lambda: np.asarray(shard["episode_ends"][...]))
            if len(e) != entry.get("episodes", len(e)) or (len(e) and int(e[-1]) != entry["frames"]):
                raise EntlError(f"shard {self.root / entry['name']} holds {len(e)} episodes ending at frame "
                                f"{int(e[-1]) if len(e) else 0}, its manifest entry {entry.get('episodes')} of "
                                f"{entry['frames']} frames; run `entl data verify {self.root}`")
            ends.append(e + self._shard_offsets[i])
        self.episode_ends = np.concatenate(ends) if ends else np.zeros(0, np.int64)
        self.episode_starts = np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)
        self._small = {k: np.concatenate([np.asarray(s[k][...]) for s in self.shards])
                       for k in SMALL_ARRAYS if all(k in s for s in self.shards)} if self.shards else {}
        self.scene_seed = np.concatenate([np.asarray(s["scene_seed"][...]) for s in self.shards])
        self.episode_seed = np.concatenate([np.asarray(s["episode_seed"][...]) for s in self.shards])

    @property
    def frames(self) -> int:
        return int(self._shard_offsets[-1])

    @property
    def num_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def categories(self) -> list[str]:
        return list(self.settings["categories"])

    @property
    def resolution(self) -> int:
        return int(self.settings["resolution"])

    def episode_lengths(self) -> np.ndarray:
        return self.episode_ends - self.episode_starts

    def array(self, name: str) -> np.ndarray:
        """All frames of a small array (``action``, ``expert_action``, ``pose``, ``visible``, ``target``)."""
        return self._small[name]

    def optional_array(self, name: str) -> np.ndarray | None:
        """All frames of an array of :data:`OPTIONAL_FRAME_ARRAYS`, or None where the dataset has none."""
        return self._small.get(name)

    def rgb(self, start: int, stop: int) -> np.ndarray:
        """Frames ``[start, stop)`` in global frame indices (may span shards)."""
        out = []
        for i, shard in enumerate(self.shards):
            lo, hi = self._shard_offsets[i], self._shard_offsets[i + 1]
            a, b = max(start, lo), min(stop, hi)
            if a < b:
                out.append(self._read(i, lambda: np.asarray(shard["rgb"][a - lo:b - lo])))
        return np.concatenate(out) if out else np.zeros((0, self.resolution, self.resolution, 3), np.uint8)

    def _read(self, i: int, read):
        """``read()`` of shard ``i``'s data, a decoding failure named by its shard."""
        try:
            return read()
        except Exception as exc:  # zarr and its codecs raise many types for damaged chunks
            path = self.root / self.manifest["shards"][i]["name"]
            raise EntlError(f"shard {path} is corrupt or truncated ({type(exc).__name__}: {str(exc)[:120]}); "
                            f"run `entl data verify {self.root}` and re-run the collection") from exc

    def episode(self, i: int, with_rgb: bool = True) -> dict:
        """Episode ``i`` as numpy arrays (keys of ``FRAME_ARRAYS``) plus its seeds."""
        a, b = int(self.episode_starts[i]), int(self.episode_ends[i])
        ep = {k: v[a:b] for k, v in self._small.items()}
        if with_rgb:
            ep["rgb"] = self.rgb(a, b)
        ep["scene_seed"] = int(self.scene_seed[i])
        ep["episode_seed"] = int(self.episode_seed[i])
        return ep
