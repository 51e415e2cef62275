"""``entl tokenizer train|eval|encode|recon|probe``: the command line over ``entl.tokenizer``.

Heavy imports (torch, zarr) happen inside the handlers so ``entl --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path

from entl.errors import non_negative_int, positive_int
from entl.fileio import atomic_write_text, check_output_file, to_json
from entl.precision import PRECISION_HELP, PRECISIONS
from entl.tokenizer.frames import EVAL_SPLITS

PRESET_NAMES = ("quick", "mid", "base", "paper")  # checked against config.PRESETS in a test


def add_parser(sub) -> None:
    p = sub.add_parser("tokenizer", help="train, evaluate and apply the image tokenizer")
    tsub = p.add_subparsers(dest="tokenizer_command", metavar="SUBCOMMAND", parser_class=type(p))
    tsub.required = True

    t = tsub.add_parser("train", help="train (or resume) a tokenizer on a dataset's frames")
    t.add_argument("--data", required=True, help="dataset directory (entl collect --out)")
    t.add_argument("--out", required=True, help="tokenizer file to write; FILE.ckpt and FILE.logs/ sit beside it")
    t.add_argument("--preset", default="quick", choices=PRESET_NAMES, help="model size (default: quick)")
    t.add_argument("--steps", type=int, help="total training steps (default: the preset's)")
    t.add_argument("--seed", type=int, default=0, help="weights, batch order and augmentation seed")
    t.add_argument("--batch-size", type=positive_int, help="frames per step (default: the preset's)")
    t.add_argument("--lr", type=float, help="peak learning rate (default: the preset's)")
    t.add_argument("--quantizer", choices=("vq", "fsq"), help="override the preset's quantizer")
    _device_args(t)
    t.add_argument("--ckpt-every", type=positive_int, default=250, help="steps between checkpoints")
    t.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train)

    e = tsub.add_parser("eval", help="PSNR, SSIM, codebook usage and the repeat-last baseline on held-out frames")
    _tok_data_args(e)
    e.add_argument("--json", dest="json_out", metavar="OUT", help="also write the results to this JSON file")
    e.add_argument("--split", default="auto", choices=EVAL_SPLITS,
                   help="auto: held-out episodes of a train dataset, every episode of val/shift")
    e.add_argument("--max-frames", type=non_negative_int, default=2000, help="cap on frames scored (0: all)")
    e.set_defaults(func=cmd_eval)

    c = tsub.add_parser("encode", help="write the dataset's tokenized view (a no-op if it is current)")
    _tok_data_args(c)
    c.add_argument("--batch-size", type=positive_int, help="frames per forward pass")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.add_argument("--latents", action="store_true",
                   help="also write the encoder's latents before quantization (float16; for "
                        "`entl train --frame-input latents`)")
    c.set_defaults(func=cmd_encode)

    r = tsub.add_parser("recon", help="PNG grid: originals above their reconstructions")
    _tok_data_args(r)
    r.add_argument("--out", required=True, help="PNG file to write")
    r.add_argument("--n", type=positive_int, default=8, help="frames in the grid")
    r.add_argument("--split", default="auto", choices=EVAL_SPLITS)
    r.add_argument("--objects", action="store_true",
                   help="one frame per object category, that category alone in view (does the tokenizer keep them?)")
    r.set_defaults(func=cmd_recon)

    o = tsub.add_parser("probe", help="can the object category in view be read from the tokens, the latents, "
                                      "the pixels? (a classifier trained on --data, scored on --val-data)")
    _tok_data_args(o)
    o.add_argument("--val-data", required=True, help="dataset to score on (e.g. the val tours: other houses)")
    o.add_argument("--inputs", default="tokens,latents,pixels",
                   help="comma-separated: tokens, latents (before quantization), pixels (the RGB frame)")
    o.add_argument("--epochs", type=positive_int, default=10, help="training epochs of each classifier")
    o.add_argument("--max-frames", type=non_negative_int, default=20000, help="cap on --data frames used (0: all)")
    o.add_argument("--seed", type=int, default=0)
    o.add_argument("--json", dest="json_out", metavar="OUT", help="also write the results to this JSON file")
    o.add_argument("--quiet", action="store_true", help="no progress bars")
    o.set_defaults(func=cmd_probe)


def _device_args(p) -> None:
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda, cuda:1, ...)")
    p.add_argument("--threads", type=positive_int, help="torch CPU threads (default: torch's; 1 on a busy machine)")
    p.add_argument("--precision", default="auto", choices=PRECISIONS,
                   help=PRECISION_HELP + ", for training and decoding; `auto` encodes in fp32 so that tokens do "
                        "not depend on the machine (bf16 encodes in bf16 too, which `encode` refuses for a view)")


def _tok_data_args(p) -> None:
    p.add_argument("--tokenizer", required=True, help="tokenizer file (entl tokenizer train --out)")
    p.add_argument("--data", required=True, help="dataset directory")
    _device_args(p)


def _threads(args) -> None:
    if args.threads is not None:  # at least 1: argparse checked it
        import torch

        torch.set_num_threads(args.threads)


def _load(args):
    from entl.tokenizer.tokenizer import Tokenizer

    _threads(args)
    return Tokenizer.load(args.tokenizer, device=args.device, precision=args.precision)


def cmd_train(args) -> int:
    from entl.tokenizer.config import preset
    from entl.tokenizer.trainer import train

    for name in ("steps", "batch_size"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be at least 1")
    check_output_file(args.out, "--out")  # the tokenizer is written after its training
    _threads(args)
    cfg = preset(args.preset).with_overrides(steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                                             quantizer=args.quantizer)
    summary = train(args.data, args.out, cfg, seed=args.seed, device=args.device, precision=args.precision,
                    ckpt_every=args.ckpt_every, progress=not args.quiet)
    print(to_json(summary))
    return 0


def cmd_eval(args) -> int:
    from entl.tokenizer.evaluation import evaluate

    if args.json_out:
        check_output_file(args.json_out, "--json")  # before the frames are scored, not after
    result = evaluate(_load(args), args.data, split=args.split, max_frames=args.max_frames or None)
    text = to_json(result)
    if args.json_out:
        out = Path(args.json_out)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, text + "\n")
    print(text)
    return 0


def cmd_encode(args) -> int:
    from entl.tokenizer.view import view_problem, write_views

    tok = _load(args)
    kinds = ("tokens", "latents") if args.latents else ("tokens",)
    problems = [view_problem(args.data, tok.hash, kind) for kind in kinds]
    paths = write_views(args.data, tok, kinds, batch_size=args.batch_size, progress=not args.quiet)
    for problem, path in zip(problems, paths):
        print(f"{'wrote' if problem else 'up to date'}: {path}")
    return 0


def cmd_recon(args) -> int:
    from entl.tokenizer.recon import write_recon_grid

    if Path(args.out).suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise ValueError(f"--out {args.out}: the grid is an image; give a file name ending in .png (or .jpg)")
    check_output_file(args.out, "--out")
    path, names = write_recon_grid(_load(args), args.data, args.out, n=args.n, split=args.split, objects=args.objects)
    print(path if not names else f"{path}: columns {', '.join(names)}")
    return 0


def cmd_probe(args) -> int:
    from entl.tokenizer.probe import INPUTS, format_probe, object_probe

    if args.json_out:
        check_output_file(args.json_out, "--json")  # before the classifiers train, not after
    inputs = [k.strip() for k in args.inputs.split(",") if k.strip()]
    if not inputs:
        raise ValueError(f"--inputs {args.inputs!r} names no input; give some of {', '.join(INPUTS)}")
    result = object_probe(_load(args), args.data, args.val_data, inputs=inputs, epochs=args.epochs,
                          max_frames=args.max_frames or None, seed=args.seed, progress=not args.quiet)
    if args.json_out:
        out = Path(args.json_out)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, to_json(result) + "\n")
    print(format_probe(result))
    return 0
