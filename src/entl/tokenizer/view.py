"""Tokenized views: a dataset's frames as image tokens, stored beside it, keyed by tokenizer.

Layout, inside the dataset directory::

    tokens-<tokenizer.hash[:16]>/
        view.json     {"tokenizer_hash", "vocab_size", "grid": [h, w], "frames",
                       "dataset_checksum": sha256 of the dataset's manifest.json bytes}
        tokens.zarr   zarr v3 array (frames, h, w), int16 (int32 if vocab > 32767),
                      row i = the tokens of global frame i

    latents-<tokenizer.hash[:16]>/    (``entl tokenizer encode --latents``)
        view.json     the same, with "latent_dim"
        latents.zarr  float16 (frames, h, w, F): the encoder's outputs before quantization,
                      the frame-encoder features ENTL can train on instead of tokens

A view is built in ``<name>.tmp`` and published by ``os.rename``. ``load_view`` refuses a view
whose tokenizer hash or dataset checksum differs from now, so a stale view is never read.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from entl.data.store import not_a_dataset
from entl.errors import EntlError

VIEW_JSON = "view.json"
KINDS = ("tokens", "latents")
ENCODE_BLOCK = 4096  # frames read and encoded at a time: bounded memory on any dataset


def dataset_checksum(dataset_dir: str | os.PathLike) -> str:
    path = Path(dataset_dir) / "manifest.json"
    if not path.is_file():
        raise not_a_dataset(dataset_dir)
    return hashlib.sha256(path.read_bytes()).hexdigest()


def view_dir(dataset_dir: str | os.PathLike, tokenizer_hash: str, kind: str = "tokens") -> Path:
    if kind not in KINDS:
        raise ValueError(f"unknown view kind {kind!r}; valid: {', '.join(KINDS)}")
    return Path(dataset_dir) / f"{kind}-{tokenizer_hash[:16]}"


def token_dtype(vocab_size: int) -> np.dtype:
    return np.dtype(np.int16 if vocab_size <= 32767 else np.int32)


def view_problem(dataset_dir: str | os.PathLike, tokenizer_hash: str, kind: str = "tokens") -> str | None:
    """Why the view for ``tokenizer_hash`` cannot be used, or None if it is valid."""
    d = view_dir(dataset_dir, tokenizer_hash, kind)
    meta_path = d / VIEW_JSON
    if not (Path(dataset_dir) / "manifest.json").is_file():
        raise not_a_dataset(dataset_dir)
    if not meta_path.is_file():
        return f"no tokenized view at {d}"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        return f"{meta_path} is unreadable"
    if meta.get("tokenizer_hash") != tokenizer_hash:
        return f"{d} was made by another tokenizer ({str(meta.get('tokenizer_hash'))[:16]}...)"
    if meta.get("dataset_checksum") != dataset_checksum(dataset_dir):
        return f"{d} is stale: the dataset's manifest changed since it was encoded"
    if not (d / f"{kind}.zarr").is_dir():
        return f"{d / f'{kind}.zarr'} is missing"
    return None


def _stale_error(dataset_dir, tokenizer_hash: str, problem: str, kind: str = "tokens") -> EntlError:
    flag = " --latents" if kind == "latents" else ""
    return EntlError(f"{problem}; run `entl tokenizer encode --tokenizer FILE --data {dataset_dir}{flag}` "
                     f"with the tokenizer whose hash starts {tokenizer_hash[:16]}")


def load_view(dataset_dir: str | os.PathLike, tokenizer_hash: str, kind: str = "tokens") -> np.ndarray:
    """Tokens (frames, h, w) — or with ``kind="latents"`` float16 latents (frames, h, w, F) — of
    every frame of the dataset, as written by ``write_view``."""
    import zarr

    problem = view_problem(dataset_dir, tokenizer_hash, kind)
    if problem:
        raise _stale_error(dataset_dir, tokenizer_hash, problem, kind)
    d = view_dir(dataset_dir, tokenizer_hash, kind)
    meta = json.loads((d / VIEW_JSON).read_text())
    path = d / f"{kind}.zarr"
    try:
        arr = zarr.open_array(str(path), mode="r", zarr_format=3)[...]
    except Exception as exc:  # zarr raises many types for damaged stores
        raise _stale_error(dataset_dir, tokenizer_hash,
                           f"{path} is corrupt ({type(exc).__name__}); delete {d}", kind) from None
    shape = (meta["frames"], *meta["grid"], *([meta["latent_dim"]] if kind == "latents" else []))
    if arr.shape != shape:
        raise _stale_error(dataset_dir, tokenizer_hash, f"{path} has shape {arr.shape}, expected {shape}; "
                           f"delete {d}", kind)
    return arr


def write_view(dataset_dir: str | os.PathLike, tokenizer, batch_size: int | None = None,
               progress: bool = False, kind: str = "tokens") -> Path:
    """Encode every frame of the dataset with ``tokenizer`` (its tokens, or with
    ``kind="latents"`` its encoder's latents); a no-op if a valid view exists."""
    return write_views(dataset_dir, tokenizer, (kind,), batch_size=batch_size, progress=progress)[0]


def write_views(dataset_dir: str | os.PathLike, tokenizer, kinds=KINDS, batch_size: int | None = None,
                progress: bool = False) -> list[Path]:
    """The views of ``kinds`` (tokens and/or latents), each a no-op if valid; the missing ones are
    written in one pass over the frames, so tokens and latents cost one encoder run, not two."""
    import zarr
    from tqdm import tqdm

    from entl.data import Dataset
    from entl.tokenizer.frames import check_resolution

    finals = [view_dir(dataset_dir, tokenizer.hash, kind) for kind in kinds]  # checks the kinds
    todo = [k for k in dict.fromkeys(kinds) if view_problem(dataset_dir, tokenizer.hash, k) is not None]
    if todo and tokenizer.encode_precision != "fp32":
        # a view is named by the tokenizer's weights alone, so its tokens must not depend on how they
        # were computed: bf16 encoding flips about 1% of them at near-ties
        raise ValueError(f"tokenized views are encoded in fp32, this tokenizer encodes in "
                         f"{tokenizer.encode_precision}; load it with precision 'auto' or 'fp32' "
                         "(`entl tokenizer encode` without --precision bf16)")
    if not todo:
        return finals
    ds = Dataset(dataset_dir)
    check_resolution(ds, tokenizer.resolution)
    checksum = dataset_checksum(dataset_dir)
    h, w = tokenizer.grid
    arrays, tmps = {}, {}
    for kind in todo:
        latents = kind == "latents"
        dtype = np.dtype(np.float16) if latents else token_dtype(tokenizer.vocab_size)
        row = (h, w, tokenizer.latent_dim) if latents else (h, w)
        final = view_dir(dataset_dir, tokenizer.hash, kind)
        tmps[kind] = tmp = final.with_name(final.name + ".tmp")
        if tmp.exists():
            shutil.rmtree(tmp)  # left by a crashed run
        tmp.mkdir()
        chunk = max(1, (1 << 20) // (int(np.prod(row)) * dtype.itemsize))  # ~1 MB chunks
        arrays[kind] = zarr.create_array(str(tmp / f"{kind}.zarr"), shape=(ds.frames, *row),
                                         chunks=(min(chunk, ds.frames), *row), dtype=dtype,
                                         compressors=[zarr.codecs.ZstdCodec(level=3)], zarr_format=3)
    for a in tqdm(range(0, ds.frames, ENCODE_BLOCK), desc=f"encode {' + '.join(todo)}", unit="block",
                  disable=not progress):
        b = min(a + ENCODE_BLOCK, ds.frames)
        rgb = ds.rgb(a, b)
        if len(todo) == 2:
            out = dict(zip(("tokens", "latents"), tokenizer.encode_with_latents(rgb, batch_size=batch_size)))
        else:
            out = {todo[0]: (tokenizer.latents if todo[0] == "latents" else tokenizer.encode)(rgb, batch_size=batch_size)}
        for kind, arr in arrays.items():
            arr[a:b] = out[kind].numpy().astype(arr.dtype)
    for kind in todo:
        meta = {"tokenizer_hash": tokenizer.hash, "vocab_size": tokenizer.vocab_size, "grid": [h, w],
                "frames": ds.frames, "dataset_checksum": checksum}
        if kind == "latents":
            meta["latent_dim"] = tokenizer.latent_dim
        (tmps[kind] / VIEW_JSON).write_text(json.dumps(meta, indent=2))
        _publish(tmps[kind], view_dir(dataset_dir, tokenizer.hash, kind))
    return finals


def _publish(tmp: Path, final: Path) -> None:
    if final.exists():  # a stale view under the same name: move it aside, publish, then delete
        old = final.with_name(final.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        os.rename(final, old)
        os.rename(tmp, final)
        shutil.rmtree(old)
    else:
        os.rename(tmp, final)
