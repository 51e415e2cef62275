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
    p.add_argument("--frame-input", choices=("tokens", "latents"), default="tokens",
                   help="the model's frame input: VQ tokens, or the tokenizer encoder's latents before "
                        "quantization (a frame encoder's features; `entl tokenizer encode --latents` first)")
    p.add_argument("--val-data", help="validation dataset directory (same tokenizer)")
    p.add_argument("--val-tokens", help="validation tokens .npy (with --tokens)")
    p.add_argument("--preset", default="entl-tiny", help=" | ".join(MODEL_PRESETS))
    p.add_argument("--set", action="append", default=[], type=_kv, metavar="KEY=VALUE",
                   help="override an ENTLConfig field, e.g. --set d_model=64 (repeatable)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--steps", type=positive_int,
                   help="total steps (default 1000; a resumed run continues up to its own, or up to this)")
    p.add_argument("--stop-at", type=positive_int, help="stop after this step; the schedule still spans --steps")
    p.add_argument("--batch-size", type=positive_int, default=8, help="global batch size (split across ranks)")
    p.add_argument("--window", type=positive_int, help="frames per window (default: the preset's)")
    p.add_argument("--seed", type=int, default=0, help="model initialisation seed")
    p.add_argument("--data-seed", type=int, default=0, help="data order and HST seed")
    p.add_argument("--data-frames", type=positive_int, metavar="N",
                   help="train on the first episodes, whole, up to N frames (a smaller training set): those of --data, "
                        "then of each --extra-data in turn, so an N below --data's frames leaves the extra data out")
    p.add_argument("--precision", default="auto", choices=PRECISIONS, help=PRECISION_HELP)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--warmup", type=int, default=100, help="linear warmup steps before the cosine decay")
    p.add_argument("--min-lr-ratio", type=float, default=0.1)
    p.add_argument("--weight-decay", type=float, default=0.1)
    p.add_argument("--grad-clip", type=float, default=1.0)
    p.add_argument("--no-hst", dest="hst", action="store_false", help="ablation: no hindsight relabelling")
    p.add_argument("--no-random-origin", dest="random_origin", action="store_false",
                   help="poses relative to each window's first frame (default: a random earlier frame)")
    p.add_argument("--frame-loss-weight", type=float, default=1.0)
    p.add_argument("--pose-loss-weight", type=float, default=1.0)
    p.add_argument("--action-loss-weight", type=float, default=1.0)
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
                        "the paths, --steps, --stop-at, --compile and the logging and saving intervals may be given "
                        "anew; another value of any other is refused)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run, defaults={k: p.get_default(k) for k in SETTINGS})


RESUME_OPTIONAL = ("steps", "val_every", "val_windows", "log_every", "save_every", "keep_every")
# options that are TrainConfig fields of the same name (``set`` is ``model``): one set on a resumed
# command to other than its default is checked against the checkpoint's (see trainer.check_resume_settings)
SETTINGS = ("preset", "set", "frame_input", "batch_size", "window", "seed", "data_seed", "data_frames", "precision",
            "lr", "warmup", "min_lr_ratio", "weight_decay", "grad_clip", "hst", "random_origin",
            "frame_loss_weight", "pose_loss_weight", "action_loss_weight")


def run(args) -> int:
    import torch

    from entl.train.trainer import TrainConfig, train

    if args.threads:
        torch.set_num_threads(args.threads)

    def absolute(path):  # a run must find its data and tokenizer from any working directory
        return str(Path(path).resolve()) if path else None

    # left out, these take TrainConfig's defaults on a new run and the checkpoint's on a resumed one
    given = {k: getattr(args, k) for k in RESUME_OPTIONAL if getattr(args, k) is not None}
    cfg = TrainConfig(
        data=absolute(args.data), out=args.out, tokenizer=absolute(args.tokenizer), preset=args.preset, model=dict(args.set),
        extra_data=[absolute(d) for d in args.extra_data], frame_input=args.frame_input,
        stop_at=args.stop_at, batch_size=args.batch_size, window=args.window,
        seed=args.seed, data_seed=args.data_seed, precision=args.precision, lr=args.lr,
        min_lr_ratio=args.min_lr_ratio, warmup=args.warmup, weight_decay=args.weight_decay,
        grad_clip=args.grad_clip, hst=args.hst, random_origin=args.random_origin, data_frames=args.data_frames,
        frame_loss_weight=args.frame_loss_weight,
        pose_loss_weight=args.pose_loss_weight, action_loss_weight=args.action_loss_weight,
        val_data=absolute(args.val_data), device=args.device, compile=args.compile, quiet=args.quiet, **given)
    tokens = np.load(args.tokens) if args.tokens else None
    val_tokens = np.load(args.val_tokens) if args.val_tokens else None
    if args.val_data and tokens is not None and val_tokens is None:
        raise ValueError("--val-data with --tokens needs --val-tokens")
    changed = {"model" if k == "set" else k for k in SETTINGS if getattr(args, k) != args.defaults[k]}
    train(cfg, resume=args.resume, tokens=tokens, val_tokens=val_tokens, given=set(given) | changed)
    return 0
