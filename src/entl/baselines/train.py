"""Train a behaviour-cloning baseline on the same windows as ENTL (``entl baseline train``).

The data side is ENTL's: ``entl.train.data.WindowDataset`` over the dataset's tokenized view,
with the same HST relabelling and the same position-indexed stream, so ``data_seed`` gives
both models the same windows in the same order. The optimisation is ENTL's too: AdamW,
linear warmup then cosine (``entl.train.trainer.lr_factor``), bf16 autocast, gradient
clipping, a model seed separate from the data seed.

A run directory holds ``config.json`` (``"kind"``, the resolved settings with absolute data and
tokenizer paths, the model config), ``metrics.jsonl`` (one JSON object per logged step:
``split`` train/val, ``loss``, ``action``, ``action_acc``, the DT's ``next_frame``) and
``last.pt``, written atomically. ``entl eval --agent RUN`` reads ``"kind"`` to load it.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from entl.baselines.models import KINDS, BaselineConfig, build_model, configure_optimizer
from entl.data.store import check_training_split
from entl.errors import EntlError, check_choice
from entl.fileio import atomic_write_json, jsonl_line, truncate_jsonl
from entl.machine import describe
from entl.precision import autocast, resolve_device, warn_if_emulated
from entl.rundir import check_run_out
from entl.train.checkpoint import load_checkpoint, save_checkpoint
from entl.train.data import WindowDataset, load_tokens
from entl.train.trainer import (
    WindowTrainingConfig,
    check_same_data,
    data_identity,
    lr_factor,
    replan_lr,
    resumed_config,
)


@dataclass
class BaselineTrainConfig(WindowTrainingConfig):
    kind: str
    """``il-lstm`` or ``decision-transformer``"""
    data: str
    """dataset directory (``entl collect``)"""
    out: str
    """run directory: config.json, metrics.jsonl, last.pt"""
    tokenizer: str | None = None
    """tokenizer file; its tokenized view of ``data`` gives the image tokens (and the agent's encoder)"""
    model: dict = field(default_factory=dict)
    """BaselineConfig overrides (``d_model``, ``n_layers``, ...)"""
    window: int = 16
    """frames per window (entl-tiny's)"""
    random_origin: bool | None = field(default=None, kw_only=True)
    """PointNav goals relative to a random earlier frame of the episode (as ENTL trains) rather than to
    the window's first frame. Default (None): by kind. ``il-lstm`` off: its goal's origin is the first
    frame its memory holds, the window's first in training and the episode's start at evaluation.
    ``decision-transformer`` on: its context slides, so at evaluation the episode's start, the goal's
    origin, is an earlier frame than its context's first once the episode outgrows the window"""

    def __post_init__(self):
        super().__post_init__()
        check_choice("baseline kind", self.kind, KINDS)
        if self.random_origin is None:
            self.random_origin = self.kind == "decision-transformer"
        if self.window < 1:
            raise ValueError("--window must be ≥ 1")


# the model settings the command line sets (--d-model, --layers, --next-frame-loss-weight)
MODEL_OPTIONS = ("d_model", "n_layers", "next_frame_loss_weight")


def _effective(cfg: BaselineTrainConfig, name: str):
    """A setting as it takes effect: the model's overrides over its kind's defaults."""
    if name != "model":
        return getattr(cfg, name)
    base = BaselineConfig(kind=cfg.kind, vocab_size=1, image_tokens=1, num_categories=1)
    return {k: cfg.model.get(k, getattr(base, k, None)) for k in sorted(set(MODEL_OPTIONS) | set(cfg.model))}


class BaselineTrainer:
    """Model, optimizer, schedule and data of one baseline run; :func:`train` drives it."""

    def __init__(self, cfg: BaselineTrainConfig, tokens: np.ndarray | None = None,
                 val_tokens: np.ndarray | None = None):
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        warn_if_emulated(cfg.precision, self.device)
        check_training_split(cfg.data)
        if tokens is None:
            if not cfg.tokenizer:
                raise ValueError("give --tokenizer FILE for the image tokens")
            tokens = load_tokens(cfg.data, cfg.tokenizer)
        kw = dict(window=cfg.window, hst=cfg.hst, random_origin=cfg.random_origin)
        self.data = WindowDataset.from_dir(cfg.data, tokens, max_frames=cfg.data_frames, **kw)
        self.data_identity = data_identity(self.data, cfg.tokenizer)
        self.val = None
        if cfg.val_data:
            if val_tokens is None:
                if not cfg.tokenizer:
                    raise ValueError("--val-data needs --tokenizer (or validation tokens)")
                val_tokens = load_tokens(cfg.val_data, cfg.tokenizer)
            self.val = WindowDataset.from_dir(cfg.val_data, val_tokens, **kw)
        self.model_config = self.resolve_model_config(cfg, self.data)
        torch.manual_seed(cfg.seed)
        self.model = build_model(self.model_config).to(self.device)
        self.opt = configure_optimizer(self.model, cfg.lr, cfg.weight_decay)
        self.sched = torch.optim.lr_scheduler.LambdaLR(
            self.opt, lambda s: lr_factor(s, cfg.warmup, cfg.steps, cfg.min_lr_ratio))
        self.step = 0

    @staticmethod
    def resolve_model_config(cfg: BaselineTrainConfig, data: WindowDataset) -> BaselineConfig:
        vocab = int(data.tokens.max()) + 1
        over = {"vocab_size": vocab, "image_tokens": data.image_tokens, "window": cfg.window,
                "num_categories": max(1, len(getattr(data, "categories", [])) or data.visible.shape[1])}
        if cfg.tokenizer:  # the agent encodes with this tokenizer: size the model for all its codes
            from entl.model.config import tokenizer_overrides

            tok = tokenizer_overrides(cfg.tokenizer)
            if tok["image_tokens"] != data.image_tokens:
                raise EntlError(f"the tokenized view has {data.image_tokens} tokens per frame but tokenizer "
                                f"{cfg.tokenizer} makes {tok['image_tokens']}; re-run `entl tokenizer encode`")
            over.update(tok)
        over.update(cfg.model)
        over["window"] = cfg.window  # the windows the data gives, whatever the overrides say
        mcfg = BaselineConfig(kind=cfg.kind, **{k: v for k, v in over.items() if k != "kind"})
        if vocab > mcfg.vocab_size:
            raise EntlError(f"image tokens go up to {vocab - 1} but the model vocabulary is {mcfg.vocab_size}")
        return mcfg

    # ---- checkpoints ----------------------------------------------------------------------

    def state(self) -> dict:
        return {"kind": self.cfg.kind, "model": self.model.state_dict(), "optimizer": self.opt.state_dict(),
                "scheduler": self.sched.state_dict(), "step": self.step, "config": self.model_config.to_dict(),
                "train_config": dataclasses.asdict(self.cfg), "rng": {"torch": torch.get_rng_state()},
                "data_position": self.step * self.cfg.batch_size, **self.data_identity}

    def load_state(self, s: dict) -> None:
        if s["config"] != self.model_config.to_dict():
            raise EntlError(f"checkpoint model config {s['config']} differs from this run's "
                            f"{self.model_config.to_dict()}; resume with the settings it was started with")
        self.data_identity = check_same_data(s, self.data_identity)
        self.model.load_state_dict(s["model"])
        self.opt.load_state_dict(s["optimizer"])
        self.sched.load_state_dict(s["scheduler"])
        replan_lr(self.opt, self.sched)
        self.step = int(s["step"])
        torch.set_rng_state(s["rng"]["torch"])

    # ---- loop -----------------------------------------------------------------------------

    def train_step(self) -> dict:
        self.model.train()
        B = self.cfg.batch_size
        batch = self.data.batch(range(self.step * B, (self.step + 1) * B), self.cfg.data_seed)
        batch = {k: v.to(self.device) for k, v in batch.items()}
        with autocast(self.device, self.cfg.precision):
            losses = self.model.losses(batch)
        losses["loss"].backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        lr = self.opt.param_groups[0]["lr"]
        self.opt.step()
        self.sched.step()
        self.opt.zero_grad(set_to_none=True)
        self.step += 1
        return {**{k: float(v.detach()) for k, v in losses.items()}, "lr": lr, "grad_norm": float(grad_norm)}

    @torch.no_grad()
    def validate(self) -> dict:
        self.model.eval()
        sums, n = {}, 0
        for batch in self.val.fixed_batches(self.cfg.val_windows, self.cfg.batch_size):
            batch = {k: v.to(self.device) for k, v in batch.items()}
            with autocast(self.device, self.cfg.precision):
                losses = self.model.losses(batch)
            b = len(batch["action"])
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + float(v) * b
            n += b
        return {k: v / n for k, v in sums.items()}


def train(cfg: BaselineTrainConfig, *, resume: bool = False, tokens: np.ndarray | None = None,
          val_tokens: np.ndarray | None = None, given: set[str] | None = None) -> dict:
    """Train (or with ``resume`` continue ``cfg.out/last.pt``) up to ``cfg.steps``; return the last metrics.

    ``tokens``/``val_tokens`` give image tokens (N, S) directly instead of a tokenizer's view;
    ``given``: on resume, the settings the user set (``entl.train.trainer.resumed_config``).
    """
    out = Path(cfg.out)
    check_run_out(out, cfg.kind)
    last = out / "last.pt"
    state = None
    if resume:
        if not last.exists():
            raise EntlError(f"--resume: {last} does not exist; start the run without --resume")
        state = load_checkpoint(last)  # raises on damage, before anything is written
        if state.get("kind") != cfg.kind:
            raise EntlError(f"{last} is a {state.get('kind') or 'ENTL'} run, not {cfg.kind}; "
                            "resume it with its own command")
        cfg = resumed_config(BaselineTrainConfig(**state["train_config"]), cfg, given, effective=_effective)
    elif last.exists():
        raise FileExistsError(f"{out} already holds a run ({last}); pass --resume to continue it "
                              "or choose another --out")
    tr = BaselineTrainer(cfg, tokens, val_tokens)
    if state is not None:
        tr.load_state(state)
    out.mkdir(parents=True, exist_ok=True)
    resolved = {"kind": cfg.kind, "train": dataclasses.asdict(cfg), "model": tr.model_config.to_dict(),
                "threads": torch.get_num_threads(), "windows": len(tr.data), "data_frames_used": tr.data.frames_used,
                "episodes_too_short": tr.data.episodes_dropped,
                "params": sum(p.numel() for p in tr.model.parameters()), "machine": describe()}
    atomic_write_json(out / "config.json", resolved)
    metrics_path = out / "metrics.jsonl"
    if resume:
        truncate_jsonl(metrics_path, tr.step)
    else:  # a fresh run in a directory left by a run that never reached a checkpoint
        metrics_path.unlink(missing_ok=True)
    from tqdm import tqdm

    bar = tqdm(total=cfg.steps, initial=tr.step, disable=cfg.quiet, desc=f"train {cfg.kind}", unit="step",
               dynamic_ncols=True)
    end = cfg.end
    metrics, frames = {}, 0
    log = open(metrics_path, "a")
    try:
        if tr.val is not None and tr.step == 0:  # the start of the validation curve
            _log(log, {"step": 0, "split": "val", **tr.validate()})
        t0 = time.perf_counter()  # frames_per_s: the steps' own time, validation and saving left out
        while tr.step < end:
            m = tr.train_step()
            frames += cfg.batch_size * cfg.window
            bar.update(1)
            bar.set_postfix(loss=f"{m['loss']:.3f}")
            metrics = {"step": tr.step, "split": "train", **m}
            if tr.step % cfg.log_every == 0 or tr.step == end:
                metrics["frames_per_s"] = frames / (time.perf_counter() - t0)
                frames, t0 = 0, time.perf_counter()
                _log(log, metrics)
            paused = time.perf_counter()
            if tr.val is not None and (tr.step % cfg.val_every == 0 or tr.step == end):
                _log(log, {"step": tr.step, "split": "val", **tr.validate()})
            if tr.step % cfg.save_every == 0 or tr.step == end:
                save_checkpoint(tr.state(), last)
            t0 += time.perf_counter() - paused
    finally:
        bar.close()
        log.close()
    return metrics


def _log(f, metrics: dict) -> None:
    f.write(jsonl_line(metrics))
    f.flush()
