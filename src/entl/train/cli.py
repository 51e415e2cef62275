"""``entl train``: train ENTL on a dataset's tokenized view (``--resume`` continues RUN/last.pt)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from entl.errors import positive_int
from entl.model.config import PRESETS as MODEL_PRESETS
from entl.precision import PRECISION_HELP, PRECISIONS


def _kv(text: str):
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train ENTL (single process or under torchrun)")
    p.add_argument("--data", required=True, help="dataset directory (entl collect)")
    p.add_argument("--tokenizer", help="tokenizer file whose tokenized view of --data is used")
    p.add_argument("--extra-data", action="append", default=[], metavar="DIR",
                   help="another dataset directory to train on as well, e.g. policy-driven episodes "
                        "(`entl collect --policy`), tokenized with the same tokenizer (repeatable)")
    p.add_argument("--tokens", help="image tokens as a .npy array (N, h, w) instead of --tokenizer")
    p.add_argument("--frame-input", choices=("tokens", "latents"),
                   help="the model's frame input: VQ tokens (the default), or the tokenizer encoder's latents before "
                        "quantization (a frame encoder's features; `entl tokenizer encode --latents` first)")
    p.add_argument("--val-data", help="validation dataset directory (same tokenizer)")
    p.add_argument("--val-tokens", help="validation tokens .npy (with --tokens)")
    p.add_argument("--preset", help=" | ".join(MODEL_PRESETS) + " (default entl-tiny)")
    p.add_argument("--set", action="append", default=[], type=_kv, metavar="KEY=VALUE",
                   help="override an ENTLConfig field, e.g. --set d_model=64 (repeatable)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--steps", type=positive_int,
                   help="total steps (default 1000; a resumed run continues up to its own, or up to this)")
    p.add_argument("--stop-at", type=positive_int, help="stop after this step; the schedule still spans --steps")
    p.add_argument("--batch-size", type=positive_int, help="global batch size, split across ranks (default 8)")
    p.add_argument("--window", type=positive_int, help="frames per window (default: the preset's)")
    p.add_argument("--seed", type=int, help="model initialisation seed (default 0)")
    p.add_argument("--data-seed", type=int, help="data order and HST seed (default 0)")
    p.add_argument("--data-frames", type=positive_int, metavar="N",
                   help="train on the first episodes, whole, up to N frames (a smaller training set): those of --data, "
                        "then of each --extra-data in turn, so an N below --data's frames leaves the extra data out")
    p.add_argument("--precision", choices=PRECISIONS, help=PRECISION_HELP + " (default auto)")
    p.add_argument("--lr", type=float, help="peak learning rate (default 1e-4)")
    p.add_argument("--warmup", type=int, help="linear warmup steps before the cosine decay (default 100)")
    p.add_argument("--min-lr-ratio", type=float, help="the cosine ends at lr × this (default 0.1)")
    p.add_argument("--weight-decay", type=float, help="AdamW weight decay (default 0.1)")
    p.add_argument("--grad-clip", type=float, help="gradient norm clip (default 1.0)")
    p.add_argument("--no-hst", dest="hst", action="store_false", default=None,
                   help="ablation: no hindsight relabelling")
    p.add_argument("--no-random-origin", dest="random_origin", action="store_false", default=None,
                   help="poses relative to each window's first frame (default: a random earlier frame). An "
                        "ablation only: the agent keeps poses relative to the episode's start, which after a "
                        "window's length of steps such a model never saw")
    p.add_argument("--frame-loss-weight", type=float, help="(default 1.0)")
    p.add_argument("--pose-loss-weight", type=float, help="(default 1.0)")
    p.add_argument("--action-loss-weight", type=float, help="(default 1.0)")
    p.add_argument("--val-every", type=positive_int, help="steps between validations (default 200)")
    p.add_argument("--val-windows", type=positive_int, help="validation windows (default 64)")
    p.add_argument("--log-every", type=positive_int, help="steps between metrics lines (default 10)")
    p.add_argument("--save-every", type=positive_int, help="steps between writes of RUN/last.pt (default 100)")
    p.add_argument("--keep-every", type=positive_int, help="steps between kept RUN/ckpt-STEP.pt (default 1000)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.add_argument("--threads", type=positive_int, help="torch CPU threads (on a shared machine 1 avoids spin-waiting)")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the training step (after minutes of compiling: 1.1-1.3x faster steps on one "
                        "2-core CPU, 0.93x for entl-50m on another; measure with `entl bench train --compile`)")
    p.add_argument("--resume", action="store_true",
                   help="continue RUN/last.pt up to --steps, with the run's own settings (of those above only "
                        "the paths (--extra-data too), --steps, --stop-at, --compile and the logging and saving "
                        "intervals may be given anew; another value of any other is refused)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


# Options left out (None) take TrainConfig's defaults on a new run and the checkpoint's on a resumed
# one. Those given: RESUME_OPTIONAL replace the checkpoint's; SETTINGS (TrainConfig fields of the same
# name) are checked against it, and one that differs is refused (trainer.check_resume_settings).
RESUME_OPTIONAL = ("steps", "val_every", "val_windows", "log_every", "save_every", "keep_every")
SETTINGS = ("preset", "frame_input", "batch_size", "window", "seed", "data_seed", "data_frames", "precision",
            "lr", "warmup", "min_lr_ratio", "weight_decay", "grad_clip", "hst", "random_origin",
            "frame_loss_weight", "pose_loss_weight", "action_loss_weight")


def run(args) -> int:
    import torch

    from entl.train.trainer import TrainConfig, train

    if args.threads:
        torch.set_num_threads(args.threads)

    def absolute(path):  # a run must find its data and tokenizer from any working directory
        return str(Path(path).resolve()) if path else None

    given = {k: getattr(args, k) for k in RESUME_OPTIONAL + SETTINGS if getattr(args, k) is not None}
    if args.set:
        given["model"] = dict(args.set)
    if args.extra_data:
        given["extra_data"] = [absolute(d) for d in args.extra_data]
    cfg = TrainConfig(
        data=absolute(args.data), out=args.out, tokenizer=absolute(args.tokenizer), stop_at=args.stop_at,
        val_data=absolute(args.val_data), device=args.device, compile=args.compile, quiet=args.quiet, **given)
    tokens = np.load(args.tokens) if args.tokens else None
    val_tokens = np.load(args.val_tokens) if args.val_tokens else None
    if args.val_data and tokens is not None and val_tokens is None:
        raise ValueError("--val-data with --tokens needs --val-tokens")
    train(cfg, resume=args.resume, tokens=tokens, val_tokens=val_tokens, given=set(given))
    return 0
