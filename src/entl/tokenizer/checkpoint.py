"""Reading and writing tokenizer files and training checkpoints, atomically and defensively.

Both are ``torch.save`` dicts tagged with ``format``. Writes go to ``<path>.tmp`` and are
published with ``os.replace``, so a crash never leaves a half-written file under the real
name. Reads use ``weights_only=True`` (no arbitrary pickles) and turn every failure — a
truncated file, someone else's checkpoint, a text file — into one ``EntlError``.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from entl.errors import EntlError
from entl.fileio import atomic_torch_save

TOKENIZER_FORMAT = "entl-tokenizer"
TRAIN_FORMAT = "entl-tokenizer-train"
VERSION = 1


atomic_save = atomic_torch_save


def load_checked(path: str | os.PathLike, fmt: str, hint: str) -> dict:
    """Load a file written by ``atomic_save`` and check it is an ENTL ``fmt`` file.

    :param hint: what the user should do instead, appended to the error message.
    """
    path = Path(path)
    if not path.is_file():
        raise EntlError(f"{path}: no such file; {hint}")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, EOFError, UnpicklingError, ...
        raise EntlError(f"{path} is truncated or not a torch file "
                        f"({type(exc).__name__}: {str(exc).splitlines()[0][:120]}); {hint}") from None
    if not isinstance(obj, dict) or obj.get("format") != fmt:
        found = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        # a training checkpoint (entl train / entl baseline train) is the likeliest wrong file
        what = ("it is a training checkpoint" if isinstance(obj, dict) and {"model", "optimizer", "step"} <= obj.keys()
                else f"found {found!r}")
        raise EntlError(f"{path} is not an ENTL {fmt} file ({what}); {hint}")
    if obj.get("version") != VERSION:
        raise EntlError(f"{path} has {fmt} version {obj.get('version')}, this entl reads {VERSION}; {hint}")
    return obj
