"""Atomic writes shared by every stage: a crash never leaves a half-written file under the
real name (write ``NAME.tmp``, flush and fsync, then ``os.replace``); and the check that an
output file can be written, made before the work whose result it holds."""

from __future__ import annotations

import json
import os
from pathlib import Path


def check_output_file(path: str | os.PathLike, flag: str) -> None:
    """Refuse, before any work, an output ``path`` that cannot become a file: an existing
    directory, or a path under an existing file."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path} is a directory; give a file name (e.g. {path / 'out'}"
                         f"{'.json' if flag.endswith('json') else ''})")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{flag} {path}: {parent} is a file, not a directory")
            break


def check_output_dir(path: str | os.PathLike, flag: str) -> None:
    """Refuse, before any work, an output directory ``path`` that is an existing file."""
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                raise ValueError(f"{flag} {path}: {p} is a file, not a directory; give a directory")
            return


def atomic_torch_save(obj, path: str | os.PathLike) -> None:
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_json(path: str | os.PathLike, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2))
