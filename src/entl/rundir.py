"""What a directory holds, so that a command neither writes a run over another kind of run or
into a dataset, nor answers a wrong path with advice that would do so.

ENTL runs (``entl train``) have a ``config.json`` without ``"kind"`` and ``last.pt``; baseline runs
(``entl baseline train``) a ``config.json`` with ``"kind"`` (PPO's checkpoint is ``last.zip``);
datasets (``entl collect``) a ``manifest.json`` or, while collecting, a ``collection.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

from entl.errors import EntlError

ENTL_RUN = "an ENTL run (entl train)"


def run_kind(run: str | Path) -> str | None:
    """``"kind"`` of the run at ``run`` (a directory or its checkpoint) from its config.json;
    None for an ENTL run (no "kind") or a path without a config.json."""
    run = Path(run)
    path = (run if run.is_dir() else run.parent) / "config.json"
    if not path.is_file():
        return None
    try:
        config = json.loads(path.read_text())
    except ValueError as exc:
        raise EntlError(f"{path} is not valid JSON ({exc}); restore it from the run or retrain") from None
    return config.get("kind") if isinstance(config, dict) else None


def holds(path: str | Path) -> str | None:
    """What the directory ``path`` holds, in words (``ENTL_RUN``, ``"a ppo run (...)"``, ``"a
    dataset (...)"``); None for a missing, empty or other directory."""
    path = Path(path)
    if not path.is_dir():
        return None
    if (path / "manifest.json").is_file() or (path / "collection.json").is_file():
        return "a dataset (entl collect)"
    kind = run_kind(path)
    if kind:
        return f"a {kind} run (entl baseline train)"
    if (path / "last.pt").is_file() or (path / "config.json").is_file():
        return ENTL_RUN
    return None


def check_run_out(out: str | Path, kind: str | None = None) -> None:
    """Refuse an ``--out`` that holds a dataset or a run of another kind than ``kind`` (None:
    ENTL), before any work: training there would overwrite its config.json beside its files."""
    what = holds(out)
    mine = ENTL_RUN if kind is None else f"a {kind} run (entl baseline train)"
    if what is not None and what != mine:
        raise EntlError(f"--out {out} holds {what}; give another --out (each run in a directory of its own)")


def run_tokenizer(run: str | Path, given: str | None, recorded: str | None) -> str:
    """The tokenizer file a run's agent encodes with: ``given`` (``--tokenizer``) or the one the
    run ``recorded`` at training; a clear error where that file is not there."""
    if given and not Path(given).is_file():
        raise EntlError(f"tokenizer {given}: no such file; give the tokenizer file {run} was trained with")
    path = given or recorded
    if not path or not Path(path).is_file():
        raise EntlError(f"the tokenizer {run} was trained with ({path}) is missing; put it back at that path "
                        "(`entl eval` also takes its new path: --tokenizer FILE)")
    return path


def agent_source(checkpoint: str | Path, step: int | None, tokenizer=None, **settings) -> dict:
    """What an evaluation result records of its agent, beside its name: the checkpoint (path and
    step; PPO's step is its frames), the tokenizer's hash and the settings it acts with (those
    that are None, left at the agent's own default, are left out)."""
    out = {"checkpoint": str(Path(checkpoint).resolve()), "step": None if step is None else int(step)}
    if tokenizer is not None:
        out["tokenizer_hash"] = tokenizer.hash
    out.update({k: v for k, v in settings.items() if v is not None})
    return out


def check_run_tokenizer(run: str | Path, tok_path: str, tokenizer, state: dict) -> None:
    """Refuse a tokenizer other than the one the run's checkpoint ``state`` was trained with (by
    its hash, where the checkpoint records one): another tokenizer of the same grid and codebook
    size loads and runs, but feeds the model codes that mean other things."""
    want = state.get("tokenizer_hash")
    if want and tokenizer.hash != want:
        raise EntlError(f"tokenizer {tok_path} (hash {tokenizer.hash[:12]}) is not the one {run} was trained with "
                        f"(hash {want[:12]}); give the run's own tokenizer")
