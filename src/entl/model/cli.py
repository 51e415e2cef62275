"""``entl model info``: a preset's resolved config, parameter counts per part and FLOPs per frame."""

from __future__ import annotations

from entl.fileio import to_json
from entl.model.config import PRESETS as MODEL_PRESETS


def add_parser(sub) -> None:
    p = sub.add_parser("model", help="inspect ENTL model presets")
    msub = p.add_subparsers(dest="model_command", metavar="COMMAND", parser_class=type(p))
    msub.required = True
    info = msub.add_parser("info", help="parameter counts per part of a preset")
    info.add_argument("--preset", default="entl-tiny", help=" | ".join(MODEL_PRESETS))
    info.add_argument("--tokenizer", help="tokenizer file: take image tokens and vocabulary from it")
    info.add_argument("--image-tokens", type=int, help="override S (image tokens per frame)")
    info.add_argument("--vocab-size", type=int, help="override the image-token vocabulary")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=info_command)


def info(preset: str, tokenizer: str | None = None, **overrides) -> dict:
    """Parameter counts (``params`` = total) and the resolved config of a preset."""
    import torch

    from entl.model import ENTL, ENTLConfig
    from entl.model.config import tokenizer_overrides

    overrides = {k: v for k, v in overrides.items() if v is not None}
    if tokenizer:
        overrides = {**tokenizer_overrides(tokenizer), **overrides}
    cfg = ENTLConfig.preset(preset, **overrides)
    with torch.device("meta"):  # shapes only: entl-100m costs no memory to inspect
        model = ENTL(cfg)
    counts = model.param_counts()
    return {"preset": preset, **counts, "tokens_per_frame": model.layout.N,
            "train_flops_per_frame": model.flops_per_frame(cfg.window), "config": cfg.to_dict()}


def info_command(args) -> int:
    result = info(args.preset, args.tokenizer, image_tokens=args.image_tokens, vocab_size=args.vocab_size)
    if args.json:
        print(to_json(result))
    else:
        for k, v in result.items():
            if k != "config":
                print(f"{k:<22} {v:,}" if isinstance(v, (int, float)) else f"{k:<22} {v}")
    return 0
