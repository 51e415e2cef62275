"""Atomic checkpoints: written to ``NAME.tmp``, fsynced, then ``os.replace``d over ``NAME``.

A crash (even ``kill -9``) mid-write leaves the previous ``last.pt`` intact and at most a stray
``.tmp``, which the next save replaces. A checkpoint that cannot be read raises ``EntlError``
naming the file; it is never overwritten by a run that failed to load it.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from entl.errors import EntlError
from entl.fileio import atomic_torch_save

REQUIRED = ("model", "optimizer", "scheduler", "step", "config", "train_config", "rng", "data_position")


def save_checkpoint(state: dict, path: str | os.PathLike) -> None:
    atomic_torch_save(state, path)


def checkpoint_step(path: str | os.PathLike) -> int | None:
    """The step a checkpoint was saved at, None where there is no readable one. Memory-mapped: a
    large model's weights are not read to learn it."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        return int(state["step"])
    except Exception:  # missing, torn or damaged: not a finished step (resuming it says what is wrong)
        return None


def load_checkpoint(path: str | os.PathLike, resume: bool = True) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint`, or raise a clear ``EntlError``.

    :param resume: the checkpoint is read to continue its training (the advice on damage then says
        how to resume); False: to use the trained model (evaluation, a policy driving collection)."""
    path = Path(path)
    if not path.exists():
        raise EntlError(f"no checkpoint at {path}; start a run without --resume")
    others = sorted(p.name for p in path.parent.glob("ckpt-*.pt"))
    use = "resume from there" if resume else "use the model of that step"
    hint = (f"copy one of the periodic checkpoints ({', '.join(others[-3:])}) over it to {use}" if others else
            "start a new run with another --out" if resume else "the run has no other checkpoint: train it again")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for truncated/garbled files
        raise EntlError(f"checkpoint {path} is damaged ({type(exc).__name__}: {str(exc)[:120]}); it was "
                        f"left untouched: {hint}") from exc
    if isinstance(state, dict) and str(state.get("format", "")).startswith("entl-tokenizer"):
        raise EntlError(f"{path} is a tokenizer file (entl tokenizer train), not a run's checkpoint; give the "
                        "directory of a run of `entl train`")
    missing = [k for k in REQUIRED if not isinstance(state, dict) or k not in state]
    if missing:
        raise EntlError(f"checkpoint {path} is incomplete (missing {', '.join(missing)}); it was left "
                        f"untouched: {hint}")
    return state
