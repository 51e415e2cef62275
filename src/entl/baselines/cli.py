"""``entl baseline train``: train a behaviour-cloning baseline (``il-lstm`` or
``decision-transformer``) on a dataset's tokenized view, or ``ppo`` in the simulator (no data);
``entl eval --agent RUN`` evaluates it.

Heavy imports (torch, Stable-Baselines3) happen inside the handler so ``entl --help`` stays fast.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from entl.errors import positive_int
from entl.precision import PRECISION_HELP, PRECISIONS

KIND_NAMES = ("il-lstm", "decision-transformer")  # checked against models.KINDS in a test
RL_KIND_NAMES = ("ppo",)  # entl.baselines.ppo.KIND: trained in the simulator, not on KIND_NAMES' windows
# options only --kind ppo reads (default None, so giving one to another kind is caught)
PPO_OPTIONS = ("task", "frames", "envs", "obs", "policy", "n_steps", "minibatches", "epochs", "noise",
               "resolution", "house_episodes", "randomize_appearance")
# options only the behaviour-cloning kinds read that name data (a ppo run given one would ignore it)
DATA_OPTIONS = ("data", "tokenizer", "tokens", "val_data", "val_tokens")
# the behaviour-cloning options that are BaselineTrainConfig fields of the same name: left out (None),
# the config's default on a new run and the checkpoint's on a resumed one; given, a resumed run refuses
# one that differs from its checkpoint's (entl.train.trainer.check_resume_settings)
BC_SETTINGS = ("batch_size", "window", "seed", "data_seed", "data_frames", "precision", "lr", "warmup",
               "weight_decay", "grad_clip", "hst", "random_origin")


def add_parser(sub) -> None:
    p = sub.add_parser("baseline", help="train the baselines (IL-LSTM, Decision Transformer, PPO)")
    bsub = p.add_subparsers(dest="baseline_command", metavar="SUBCOMMAND", parser_class=type(p))
    bsub.required = True
    t = bsub.add_parser("train", help="train a baseline (behaviour cloning on ENTL's windows, or PPO in the simulator)")
    t.add_argument("--kind", required=True, choices=KIND_NAMES + RL_KIND_NAMES, help="which baseline")
    t.add_argument("--data", help="dataset directory (entl collect); required except for --kind ppo")
    t.add_argument("--tokenizer", help="tokenizer file whose tokenized view of --data is used")
    t.add_argument("--tokens", help="image tokens as a .npy array (N, h, w) instead of --tokenizer")
    t.add_argument("--val-data", help="validation dataset directory (same tokenizer)")
    t.add_argument("--val-tokens", help="validation tokens .npy (with --tokens)")
    t.add_argument("--out", required=True, help="run directory")
    t.add_argument("--steps", type=positive_int,
                   help="total steps (default 1000; a resumed run continues up to its own, or up to this)")
    t.add_argument("--stop-at", type=positive_int, help="stop after this step; the schedule still spans --steps")
    t.add_argument("--batch-size", type=positive_int, help="(default 8)")
    t.add_argument("--window", type=positive_int, help="frames per window (default 16, entl-tiny's)")
    t.add_argument("--lr", type=float, help="learning rate (default 1e-4; ppo 2.5e-4)")
    t.add_argument("--warmup", type=int, help="linear warmup steps before the cosine decay (default 100)")
    t.add_argument("--weight-decay", type=float, help="(default 0.1)")
    t.add_argument("--grad-clip", type=float, help="(default 1.0)")
    t.add_argument("--d-model", type=positive_int, help="model width (default 128)")
    t.add_argument("--layers", type=positive_int, help="LSTM / transformer layers (default 2 / 4)")
    t.add_argument("--next-frame-loss-weight", type=float,
                   help="decision-transformer: weight of the next-frame L2 loss (default 1; 0 = off)")
    t.add_argument("--seed", type=int, help="model initialisation seed (default 0)")
    t.add_argument("--data-seed", type=int, help="data order and HST seed (default 0)")
    t.add_argument("--data-frames", type=positive_int, metavar="N",
                   help="train on the first episodes of --data, whole, up to N frames (a smaller training set)")
    t.add_argument("--precision", choices=PRECISIONS, help=PRECISION_HELP + " (default auto)")
    t.add_argument("--no-hst", dest="hst", action="store_false", default=None, help="no hindsight relabelling")
    t.add_argument("--random-origin", dest="random_origin", action=argparse.BooleanOptionalAction, default=None,
                   help="PointNav goals relative to a random earlier frame of the episode, as ENTL trains, or "
                        "(--no-random-origin) to the window's first frame (default: on for decision-transformer, "
                        "whose context slides past the episode's start; off for il-lstm, whose memory holds it)")
    t.add_argument("--val-every", type=positive_int, help="steps between validations (default 200)")
    t.add_argument("--val-windows", type=positive_int, help="validation windows (default 64)")
    t.add_argument("--log-every", type=positive_int, help="steps between metrics lines (default 10)")
    t.add_argument("--save-every", type=positive_int,
                   help="steps between writes of RUN/last.pt (default 100); ppo: frames between writes of "
                        "RUN/last.zip (default 50000)")
    t.add_argument("--device", default="auto", help="auto | cpu | cuda")
    t.add_argument("--threads", type=positive_int, help="torch CPU threads (on a shared machine 1 avoids spin-waiting)")
    t.add_argument("--resume", action="store_true",
                   help="continue RUN/last.pt up to --steps (ppo: RUN/last.zip up to --frames) with the run's own "
                        "settings: another value of one is refused")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    g = t.add_argument_group("ppo (--kind ppo: Stable-Baselines3 PPO on the train houses, no dataset)")
    g.add_argument("--task", choices=("pointnav", "objectnav"), help="task to train (default pointnav)")
    g.add_argument("--frames", type=int, help="total env steps over all workers (default 2000000)")
    g.add_argument("--envs", type=int, help="env worker processes (default 2)")
    g.add_argument("--obs", choices=("rgb", "rgbd"), help="rgb, or rgb plus a depth channel (default rgb)")
    g.add_argument("--policy", choices=("cnn", "lstm"),
                   help="cnn: feed-forward (default); lstm: recurrent, as DD-PPO's (sb3-contrib RecurrentPPO)")
    g.add_argument("--n-steps", type=int, help="rollout steps per worker (default 128)")
    g.add_argument("--minibatches", type=int, help="minibatches per epoch (default 2)")
    g.add_argument("--epochs", type=int, help="PPO epochs per rollout (default 4)")
    g.add_argument("--noise", choices=("none", "stochastic"), help="motion noise while training (default none)")
    g.add_argument("--resolution", type=int, choices=(64, 128, 256), help="frame size (default 64)")
    g.add_argument("--house-episodes", type=int,
                   help="episodes per house before a worker builds the next (default 8; 1: a new house each)")
    g.add_argument("--randomize-appearance", action="store_true", default=None,
                   help="the train houses' textures and light randomized as entl collect --randomize-appearance "
                        "draws them (the appearance of the tours an ENTL run trained on)")
    t.set_defaults(func=cmd_train)


def cmd_train(args) -> int:
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.kind in RL_KIND_NAMES:
        return _train_ppo(args)
    given = [o for o in PPO_OPTIONS if getattr(args, o) is not None]
    if given:
        raise ValueError(f"--{given[0].replace('_', '-')} is for --kind ppo; {args.kind} trains on a dataset "
                         "for --steps optimizer steps")
    return _train_bc(args)


def _train_bc(args) -> int:
    import numpy as np

    from entl.baselines.train import BaselineTrainConfig, train

    if not args.data:
        raise ValueError(f"--kind {args.kind} needs --data DIR (a dataset from `entl collect`)")
    if not args.tokenizer and not args.tokens:
        raise ValueError("give --tokenizer FILE (or --tokens FILE.npy) for the image tokens")

    def absolute(path):  # a run must find its data and tokenizer from any working directory
        return str(Path(path).resolve()) if path else None

    model = {k: v for k, v in (("d_model", args.d_model), ("n_layers", args.layers),
                               ("next_frame_loss_weight", args.next_frame_loss_weight)) if v is not None}
    given = {k: getattr(args, k) for k in ("steps", "val_every", "val_windows", "log_every", "save_every") + BC_SETTINGS
             if getattr(args, k) is not None}
    if model:
        given["model"] = model
    cfg = BaselineTrainConfig(
        kind=args.kind, data=absolute(args.data), out=args.out, tokenizer=absolute(args.tokenizer), stop_at=args.stop_at,
        val_data=absolute(args.val_data), device=args.device, quiet=args.quiet, **given)
    tokens = np.load(args.tokens) if args.tokens else None
    val_tokens = np.load(args.val_tokens) if args.val_tokens else None
    if args.val_data and tokens is not None and val_tokens is None:
        raise ValueError("--val-data with --tokens needs --val-tokens")
    m = train(cfg, resume=args.resume, tokens=tokens, val_tokens=val_tokens, given=set(given))
    if m:
        print(f"entl baseline train: {args.kind} step {m['step']}, loss {m['loss']:.3f}, "
              f"action accuracy {m['action_acc']:.3f}; run in {args.out}")
    return 0


def _train_ppo(args) -> int:
    from entl.baselines.ppo import PPOTrainConfig, read_config, train

    given = [o for o in DATA_OPTIONS if getattr(args, o) is not None]
    if given:
        flag = "--" + given[0].replace("_", "-")
        raise ValueError(f"--kind ppo trains in the simulator and reads no dataset; drop {flag}")
    unread = [o for o in BC_SETTINGS if o not in ("seed", "lr") and getattr(args, o) is not None]
    if unread:  # they would be ignored
        name, value = unread[0], getattr(args, unread[0])
        flag = "--" + ("no-" if value is False else "") + name.replace("_", "-")  # --no-hst, --no-random-origin
        raise ValueError(f"{flag} is for the behaviour-cloning kinds; --kind ppo does not read it (see the ppo "
                         "options)")
    opts = {o: getattr(args, o) for o in PPO_OPTIONS + ("lr", "save_every") if getattr(args, o) is not None}
    if args.resume and Path(args.out, "config.json").is_file():
        # a resumed run keeps its settings (as the BC kinds'); one given that differs would be ignored
        # runs from before --policy and --randomize-appearance: cnn, the houses' own appearance
        saved = {"policy": "cnn", "randomize_appearance": False, **read_config(args.out).get("train", {})}
        asked = {**opts, **({"seed": args.seed} if args.seed is not None else {})}
        for key in ("task", "obs", "policy", "envs", "n_steps", "minibatches", "epochs", "noise", "resolution", "lr",
                    "house_episodes", "randomize_appearance", "seed"):
            if key in asked and key in saved and asked[key] != saved[key]:
                raise ValueError(f"{args.out} was trained with --{key.replace('_', '-')} {saved[key]}; "
                                 f"resume it with the same value (or start a new --out)")
    cfg = PPOTrainConfig(out=args.out, seed=args.seed or 0, device=args.device, quiet=args.quiet, **opts)
    m = train(cfg, resume=args.resume)
    if m:
        sr = "n/a" if m.get("success_rate") is None else f"{m['success_rate']:.3f}"
        print(f"entl baseline train: ppo {cfg.task}/{cfg.obs} {m['frames']} frames, last rollout success {sr}, "
              f"{m['frames_per_s']:.0f} frames/s; run in {args.out}")
    else:
        print(f"entl baseline train: ppo run {args.out} has already reached --frames {cfg.frames}; nothing to do")
    return 0
