"""``entl baseline train``: train a behaviour-cloning baseline (``il-lstm`` or
``decision-transformer``) on a dataset's tokenized view; ``entl eval --agent RUN`` evaluates it.

Heavy imports (torch) happen inside the handler so ``entl --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path

KIND_NAMES = ("il-lstm", "decision-transformer")  # checked against models.KINDS in a test


def add_parser(sub) -> None:
    p = sub.add_parser("baseline", help="train behaviour-cloning baselines (IL-LSTM, Decision Transformer)")
    bsub = p.add_subparsers(dest="baseline_command", metavar="SUBCOMMAND", parser_class=type(p))
    bsub.required = True
    t = bsub.add_parser("train", help="train a baseline on the same windows as ENTL")
    t.add_argument("--kind", required=True, choices=KIND_NAMES, help="which baseline")
    t.add_argument("--data", required=True, help="dataset directory (entl collect)")
    t.add_argument("--tokenizer", help="tokenizer file whose tokenized view of --data is used")
    t.add_argument("--tokens", help="image tokens as a .npy array (N, h, w) instead of --tokenizer")
    t.add_argument("--val-data", help="validation dataset directory (same tokenizer)")
    t.add_argument("--val-tokens", help="validation tokens .npy (with --tokens)")
    t.add_argument("--out", required=True, help="run directory")
    t.add_argument("--steps", type=int, default=1000, help="total steps (a resumed run continues up to this)")
    t.add_argument("--stop-at", type=int, help="stop after this step; the schedule still spans --steps")
    t.add_argument("--batch-size", type=int, default=8)
    t.add_argument("--window", type=int, default=16, help="frames per window (entl-tiny's by default)")
    t.add_argument("--lr", type=float, default=1e-4)
    t.add_argument("--warmup", type=int, default=100, help="linear warmup steps before the cosine decay")
    t.add_argument("--weight-decay", type=float, default=0.1)
    t.add_argument("--grad-clip", type=float, default=1.0)
    t.add_argument("--d-model", type=int, help="model width (default 128)")
    t.add_argument("--layers", type=int, help="LSTM / transformer layers (default 2 / 4)")
    t.add_argument("--next-frame-loss-weight", type=float,
                   help="decision-transformer: weight of the next-frame L2 loss (default 1; 0 = off)")
    t.add_argument("--seed", type=int, default=0, help="model initialisation seed")
    t.add_argument("--data-seed", type=int, default=0, help="data order and HST seed")
    t.add_argument("--precision", default="bf16", choices=["bf16", "fp32"])
    t.add_argument("--no-hst", dest="hst", action="store_false", help="no hindsight relabelling")
    t.add_argument("--no-random-origin", dest="random_origin", action="store_false",
                   help="PointNav goals relative to each window's first frame (default: a random earlier frame)")
    t.add_argument("--val-every", type=int, default=200)
    t.add_argument("--val-windows", type=int, default=64)
    t.add_argument("--log-every", type=int, default=10)
    t.add_argument("--save-every", type=int, default=100, help="steps between writes of RUN/last.pt")
    t.add_argument("--device", default="auto", help="auto | cpu | cuda")
    t.add_argument("--threads", type=int, help="torch CPU threads (on a shared machine 1 avoids spin-waiting)")
    t.add_argument("--resume", action="store_true", help="continue RUN/last.pt up to --steps")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train)


def cmd_train(args) -> int:
    import numpy as np
    import torch

    from entl.baselines.train import BaselineTrainConfig, train

    if args.threads:
        torch.set_num_threads(args.threads)
    if not args.tokenizer and not args.tokens:
        raise ValueError("give --tokenizer FILE (or --tokens FILE.npy) for the image tokens")

    def absolute(path):  # a run must find its data and tokenizer from any working directory
        return str(Path(path).resolve()) if path else None

    model = {k: v for k, v in (("d_model", args.d_model), ("n_layers", args.layers),
                               ("next_frame_loss_weight", args.next_frame_loss_weight)) if v is not None}
    cfg = BaselineTrainConfig(
        kind=args.kind, data=absolute(args.data), out=args.out, tokenizer=absolute(args.tokenizer), model=model,
        steps=args.steps, stop_at=args.stop_at, batch_size=args.batch_size, window=args.window, seed=args.seed,
        data_seed=args.data_seed, precision=args.precision, lr=args.lr, warmup=args.warmup,
        weight_decay=args.weight_decay, grad_clip=args.grad_clip, hst=args.hst, random_origin=args.random_origin,
        val_data=absolute(args.val_data), val_every=args.val_every, val_windows=args.val_windows,
        log_every=args.log_every, save_every=args.save_every, device=args.device, quiet=args.quiet)
    tokens = np.load(args.tokens) if args.tokens else None
    val_tokens = np.load(args.val_tokens) if args.val_tokens else None
    if args.val_data and tokens is not None and val_tokens is None:
        raise ValueError("--val-data with --tokens needs --val-tokens")
    m = train(cfg, resume=args.resume, tokens=tokens, val_tokens=val_tokens)
    if m:
        print(f"entl baseline train: {args.kind} step {m['step']}, loss {m['loss']:.3f}, "
              f"action accuracy {m['action_acc']:.3f}; run in {args.out}")
    return 0
