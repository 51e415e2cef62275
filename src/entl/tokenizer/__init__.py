"""Image tokenizer stage (DESIGN §3–4): a VQ autoencoder trained on a dataset's frames, and
the tokenized views it writes beside the dataset.

Public API (imported lazily, so ``entl --help`` does not pay for torch)::

    Tokenizer            encode/decode frames, .hash, .save/.load   (tokenizer.py)
    TokenizerConfig      architecture + training settings           (config.py)
    PRESETS, preset()    quick / mid / base / paper                    (config.py)
    train()              train or resume a tokenizer                (trainer.py)
    evaluate()           PSNR, SSIM, codebook use, repeat-last SSIM (evaluation.py)
    view_dir(), load_view(), write_view(), write_views()   tokenized views   (view.py)
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Tokenizer": "entl.tokenizer.tokenizer",
    "TokenizerConfig": "entl.tokenizer.config",
    "PRESETS": "entl.tokenizer.config",
    "preset": "entl.tokenizer.config",
    "train": "entl.tokenizer.trainer",
    "evaluate": "entl.tokenizer.evaluation",
    "view_dir": "entl.tokenizer.view",
    "load_view": "entl.tokenizer.view",
    "write_view": "entl.tokenizer.view",
    "write_views": "entl.tokenizer.view",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'entl.tokenizer' has no attribute {name!r}")
