"""A study's record: what its finished cells leave once checkpoints and data are gone.

A ``cpu`` study runs for most of a day, and the machine it began on may not last that long.
``entl study --out DIR --export REC`` copies what the tables and a continuation need: the
study's settings and timings, its tokenizer, a fingerprint of its data, and per finished cell
(every planned evaluation done) its resolved config, step log, ``cell.json`` and evaluations;
then it writes the tables of those cells into REC. Checkpoints, TensorBoard logs, the collected
data and cells left part-way stay out.

To continue on another machine, copy REC to a new DIR and run the same ``entl study`` command:
the data are collected again from the same seeds, the tokenizer is the recorded one, a finished
cell is neither trained nor evaluated again (it needs no checkpoint), and a cell left part-way
starts over. The data collected there are compared with the fingerprint: where they differ, the
study says which arrays and records it in ``timings.json``, so the tables can say that the cells
did not all train on the same bytes.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

from entl.errors import EntlError
from entl.fileio import atomic_write_json

FINGERPRINT = "data_fingerprint.json"
RECORD = "record.json"
STUDY_FILES = ("study_config.json", "timings.json", FINGERPRINT, "study.json", "study.md")
CELL_FILES = ("config.json", "metrics.jsonl", "cell.json")
HASH_FRAMES = 4096  # rgb frames decoded at a time (~50 MB at 64x64)


def code_commit() -> str | None:
    """The git commit of the entl source that runs (None outside a git checkout)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


def _array_hash(arr) -> str:
    h = hashlib.sha256(f"{arr.dtype}{tuple(arr.shape)}".encode())
    for a in range(0, max(1, arr.shape[0]), HASH_FRAMES):
        h.update(np.ascontiguousarray(arr[a:a + HASH_FRAMES]).tobytes())
    return h.hexdigest()


def dataset_fingerprint(root, known: dict | None = None, progress: bool = False) -> dict:
    """Per shard of the dataset at ``root``: its stored checksum and a sha256 of each array's decoded
    values (independent of the compressor's bytes). A shard whose stored checksum is in ``known``
    takes its array hashes from there instead of decoding again."""
    from tqdm import tqdm

    from entl.data.store import read_manifest, read_shard

    root, known = Path(root), known or {}
    shards = {}
    for entry in tqdm(read_manifest(root)["shards"], desc=f"fingerprint {root.name}", unit="shard",
                      disable=not progress, dynamic_ncols=True):
        old = known.get(entry["name"])
        if old and old.get("checksum") == entry["checksum"]:
            shards[entry["name"]] = old
            continue
        shard = read_shard(root / entry["name"])
        arrays = {k: _array_hash(v) for k, v in sorted(shard.items()) if k != "attrs"}
        shards[entry["name"]] = {"checksum": entry["checksum"], "frames": entry["frames"], "arrays": arrays}
    return shards


def compare_fingerprints(old: dict, new: dict) -> list[str]:
    """``split/shard: array, ...`` for every shard whose decoded arrays differ (or that one side lacks)."""
    diffs = []
    for split in sorted(set(old) | set(new)):
        a, b = old.get(split, {}), new.get(split, {})
        for shard in sorted(set(a) | set(b)):
            if shard not in a or shard not in b:
                diffs.append(f"{split}/{shard}: {'not recorded' if shard not in a else 'not collected here'}")
                continue
            arrays = sorted(k for k in set(a[shard]["arrays"]) | set(b[shard]["arrays"])
                            if a[shard]["arrays"].get(k) != b[shard]["arrays"].get(k))
            if arrays:
                diffs.append(f"{split}/{shard}: {', '.join(arrays)}")
    return diffs


def check_data(out, datasets: dict, progress: bool = False) -> list[str]:
    """Fingerprint ``datasets`` ({split: dir}) against ``out``'s record of them: the first call writes
    the record, later ones (on this machine or another) return where the data differ from it. The
    record keeps the data the study's first cells trained on; it is never overwritten."""
    path = Path(out) / FINGERPRINT
    try:
        old = json.loads(path.read_text()) if path.exists() else None
    except ValueError:
        old = None  # damaged: fingerprinted afresh
    new = {split: dataset_fingerprint(d, (old or {}).get(split), progress) for split, d in datasets.items()}
    if old is None:
        atomic_write_json(path, new)
        return []
    return compare_fingerprints(old, new)


def finished_cells(out) -> tuple[list[Path], list[Path]]:
    """The study's cell directories with every planned evaluation done, and the others."""
    from entl.study.aggregate import parse_cell_name
    from entl.study.presets import ROWS, preset_from_dict
    from entl.study.runner import cell_evaluated, read_study_config

    out = Path(out)
    p = preset_from_dict(read_study_config(out)["preset"])
    done, partial = [], []
    for cell in sorted(c for c in out.glob("runs/*/*") if c.is_dir()):
        seeds, row = parse_cell_name(cell.name), cell.parent.name
        if seeds is None or row not in ROWS:
            continue
        (done if cell_evaluated(p, row, cell, grid=seeds[0] == seeds[1]) else partial).append(cell)
    return done, partial


def export_study(out, dest) -> dict:
    """Write the record of the study at ``out`` to ``dest`` (replacing an earlier record there, never
    anything else); returns what it holds."""
    from entl.study.aggregate import PLOTS
    from entl.study.runner import read_study_config, write_study

    out, dest = Path(out), Path(dest)
    config = read_study_config(out)
    if dest.resolve() == out.resolve() or out.resolve() in dest.resolve().parents:
        raise EntlError(f"--export {dest} is inside the study {out}; give a directory elsewhere")
    previous = dest.with_name(dest.name + ".old")
    if not dest.exists() and (previous / RECORD).exists():  # an export killed between its two renames
        previous.rename(dest)
    if dest.exists() and any(dest.iterdir()) and not (dest / RECORD).exists():
        raise EntlError(f"--export {dest} exists and is not a study record; give a new or empty directory")
    done, partial = finished_cells(out)
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name in (*STUDY_FILES, *PLOTS):
        if (out / name).is_file():
            shutil.copy2(out / name, tmp / name)
    # the recorded path may be relative to where the study was started
    tokenizer = next((t for t in (Path(config.get("tokenizer") or out / "tokenizer.pt"), out / "tokenizer.pt")
                      if t.is_file()), None)
    if tokenizer is not None:
        shutil.copy2(tokenizer, tmp / "tokenizer.pt")
    elif done:  # its cells' tokens come from those weights: a record without them cannot be continued
        shutil.rmtree(tmp)
        raise EntlError(f"the study's tokenizer ({config.get('tokenizer')}) is not there; run --export from the "
                        "directory the study was started in")
    for cell in done:
        to = tmp / cell.relative_to(out)
        (to / "eval").mkdir(parents=True)
        for name in CELL_FILES:
            if (cell / name).is_file():
                shutil.copy2(cell / name, to / name)
        for result in sorted((cell / "eval").glob("*.json")):
            shutil.copy2(result, to / "eval" / result.name)
    record = {"exported": time.strftime("%Y-%m-%d %H:%M:%S"), "from": str(out), "code": code_commit(),
              "cells": [str(c.relative_to(out)) for c in done],
              "left_out": [str(c.relative_to(out)) for c in partial],
              "bytes": sum(f.stat().st_size for f in tmp.rglob("*") if f.is_file())}
    atomic_write_json(tmp / RECORD, record)
    write_study(tmp)  # the tables of the cells finished so far, readable where the record is kept
    # two renames, so that a kill at any point leaves a whole record at dest, or at dest.old
    shutil.rmtree(previous, ignore_errors=True)
    if dest.exists():
        dest.rename(previous)
    tmp.rename(dest)
    shutil.rmtree(previous, ignore_errors=True)
    return record


__all__ = ["export_study", "check_data", "dataset_fingerprint", "compare_fingerprints", "finished_cells",
           "code_commit"]
