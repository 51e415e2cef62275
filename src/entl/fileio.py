"""Atomic writes shared by every stage: a crash never leaves a half-written file under the
real name (write ``NAME.tmp``, flush and fsync, then ``os.replace``); JSON that other tools
can read (a mean over no episodes or an interval over one is NaN in Python, ``null`` on disk:
Python's ``json`` would write the bare ``NaN`` that strict parsers such as ``jq`` or a browser
refuse); and the check that an output file can be written, made before the work whose result
it holds."""

from __future__ import annotations

import json
import math
import os
from contextlib import contextmanager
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


def fsync_tree(path: str | os.PathLike) -> None:
    """Flush every file and directory under ``path`` to disk: a directory written file by file
    (a zarr store) and then renamed into place holds its data after a power loss, not empty files."""
    for dirpath, _, files in os.walk(path):
        for name in files:
            with open(os.path.join(dirpath, name), "rb") as f:
                os.fsync(f.fileno())
        fsync_dir(dirpath)


def fsync_dir(path: str | os.PathLike) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def json_safe(obj):
    """``obj`` with every non-finite float (NaN, ±inf) replaced by None, recursively through
    dicts, lists and tuples; numpy scalars become Python numbers."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "item") and getattr(obj, "shape", None) == ():  # a numpy or torch scalar
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def to_json(obj, indent: int | None = 2) -> str:
    """Strict JSON text of ``obj`` (non-finite floats as ``null``, see :func:`json_safe`)."""
    return json.dumps(json_safe(obj), indent=indent, allow_nan=False)


def jsonl_line(record) -> str:
    """One line of a JSON-lines log: strict JSON (a NaN loss is ``null``), newline-terminated."""
    return to_json(record, indent=None) + "\n"


def atomic_write_json(path: str | os.PathLike, obj) -> None:
    atomic_write_text(path, to_json(obj))


@contextmanager
def atomic_path(path: str | os.PathLike):
    """A temporary name beside ``path`` for a writer that takes a file name (a figure, an image,
    a GIF), moved onto ``path`` when the block ends; removed if it raises. The name keeps the
    suffix: such writers choose the format by it."""
    path = Path(path)
    tmp = path.with_name(f"{path.stem}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """The records of a JSON-lines log (``metrics.jsonl``), without a line that does not parse:
    the last one, where a kill cut it short."""
    out = []
    for ln in Path(path).read_text().splitlines() if Path(path).exists() else []:
        try:
            rec = json.loads(ln)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out


def truncate_jsonl(path: str | os.PathLike, upto: float, key: str = "step") -> None:
    """Keep the records of a log whose ``key`` is at most ``upto`` (those written after the
    checkpoint a killed run resumes from go, and a torn last line), rewriting it atomically."""
    if Path(path).exists():
        keep = [r for r in read_jsonl(path) if isinstance(r.get(key), (int, float)) and r[key] <= upto]
        atomic_write_text(path, "".join(jsonl_line(r) for r in keep))
