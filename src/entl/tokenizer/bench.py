"""``entl bench tokenizer``: encode and decode frames/s per preset, fp32 against bf16.

Untrained weights time the same as trained ones, so presets need no training to be measured.
With ``--tokenizer FILE --data DIR`` it also measures what bf16 costs in quality on real frames:
the fraction of tokens that match the fp32 encoding, and reconstruction SSIM both ways.
"""

from __future__ import annotations

import numpy as np
import torch

from entl.bench import best_time
from entl.errors import positive_int

DEFAULT_FRAMES = {"quick": 256, "base": 64, "paper": 4}


def add_arguments(p) -> None:
    p.add_argument("--presets", default="quick,base,paper", help="comma-separated presets to time")
    p.add_argument("--frames", type=positive_int, help="frames per timed batch (default: per preset)")
    p.add_argument("--repeats", type=positive_int, default=3, help="timed repeats (the best is reported)")
    p.add_argument("--threads", type=positive_int, help="torch CPU threads (default: torch's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--tokenizer", help="also compare fp32 and bf16 quality with this trained tokenizer")
    p.add_argument("--data", help="dataset whose held-out frames the quality comparison uses")


def time_tokenizer(tok, n: int, repeats: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    r = tok.resolution
    frames = rng.integers(0, 256, (n, r, r, 3), dtype=np.uint8)
    tokens = tok.encode(frames)
    enc = best_time(lambda: tok.encode(frames, batch_size=n), repeats)
    dec = best_time(lambda: tok.decode(tokens, batch_size=n), repeats)
    return {"encode_fps": round(n / enc, 1), "decode_fps": round(n / dec, 1)}


def _untrained(name: str, device: str, precision: str):
    from entl.tokenizer.config import preset
    from entl.tokenizer.model import VQModel
    from entl.tokenizer.tokenizer import Tokenizer

    torch.manual_seed(0)
    model = VQModel(preset(name))
    q = model.quantizer
    if q.kind == "vq":  # a random codebook stands in for k-means so argmin does real work
        q.vq._codebook.embed.normal_()
        q.vq._codebook.initted.fill_(True)
    return Tokenizer(model, device=device, precision=precision)


def quality(tok_path: str, data: str, device: str) -> dict:
    from entl.data import Dataset
    from entl.tokenizer import metrics
    from entl.tokenizer.frames import episode_frames, eval_episodes, read_frames
    from entl.tokenizer.tokenizer import Tokenizer

    out = {}
    toks = {p: Tokenizer.load(tok_path, device=device, precision=p) for p in ("fp32", "bf16")}
    ds = Dataset(data)
    index = episode_frames(ds, eval_episodes(ds, toks["fp32"].cfg.holdout_fraction), 500)
    frames = read_frames(ds, index)
    codes = {p: t.encode(frames) for p, t in toks.items()}
    out["quality_frames"] = len(frames)
    out["bf16_token_agreement"] = float((codes["fp32"] == codes["bf16"]).float().mean())
    # SSIM of the reconstruction with fp32 throughout, bf16 decode only, bf16 throughout
    out["fp32_ssim"] = metrics.ssim(frames, toks["fp32"].decode(codes["fp32"]))
    out["bf16_decode_ssim"] = metrics.ssim(frames, toks["bf16"].decode(codes["fp32"]))
    out["bf16_ssim"] = metrics.ssim(frames, toks["bf16"].decode(codes["bf16"]))
    return out


def run(args) -> dict:
    from entl.tokenizer.config import preset

    if args.threads:
        torch.set_num_threads(args.threads)
    result: dict = {"device": args.device, "threads": torch.get_num_threads()}
    for name in [s.strip() for s in args.presets.split(",") if s.strip()]:
        cfg = preset(name)
        n = args.frames or DEFAULT_FRAMES.get(name, 16)
        for precision in ("fp32", "bf16"):
            timing = time_tokenizer(_untrained(name, args.device, precision), n, args.repeats)
            for k, v in timing.items():
                result[f"{name}_{precision}_{k}"] = v
        for k in ("encode_fps", "decode_fps"):
            result[f"{name}_bf16_speedup_{k[:6]}"] = round(result[f"{name}_bf16_{k}"] / result[f"{name}_fp32_{k}"], 2)
        result[f"{name}_shape"] = f"{cfg.resolution}x{cfg.resolution}->{cfg.grid}x{cfg.grid}, vocab {cfg.vocab_size}"
    if args.tokenizer:
        if not args.data:
            raise ValueError("--tokenizer needs --data: the frames to compare fp32 and bf16 on")
        result.update(quality(args.tokenizer, args.data, args.device))
    return result
