"""Training a tokenizer on a dataset's frames: resumable, logged, bf16 where it is fast.

The run's state lives in ``<out>.ckpt`` (config, model, optimizers, step, RNG states, the
dataset's checksum), rewritten atomically every ``ckpt_every`` steps and on Ctrl-C; running
the same command again continues from it (with another ``--steps`` the cosine is re-planned from
there, so it ends elsewhere than a straight run of that length unless the first part lay inside
the warm-up). The finished tokenizer is written to ``<out>``.
Logs go to ``<out>.logs/`` (TensorBoard events and ``metrics.jsonl``).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import threading
from dataclasses import fields, replace
from pathlib import Path

import torch
import torch.nn.functional as F

from entl.data import Dataset
from entl.data.store import check_training_split
from entl.errors import EntlError
from entl.fileio import jsonl_line, truncate_jsonl
from entl.precision import autocast, resolve_device, resolve_precision
from entl.tokenizer.checkpoint import TRAIN_FORMAT, VERSION, atomic_save, load_checked
from entl.tokenizer.config import TokenizerConfig
from entl.tokenizer.discriminator import PatchDiscriminator, generator_loss, hinge_d_loss
from entl.tokenizer.frames import check_resolution, episode_frames, read_frames, train_episodes
from entl.tokenizer.model import VQModel, to_model_input
from entl.tokenizer.tokenizer import Tokenizer
from entl.tokenizer.view import dataset_checksum

MAX_TRAIN_BYTES = 4 << 30  # frames held in memory; larger datasets train on evenly spaced episodes
KMEANS_BATCHES = 8  # k-means init sees this many batches' worth of encoder vectors


def ckpt_path(out: Path) -> Path:
    return out.with_name(out.name + ".ckpt")


def log_dir(out: Path) -> Path:
    return out.with_name(out.name + ".logs")


def lr_at(cfg: TokenizerConfig, step: int) -> float:
    """Linear warm-up, then cosine decay to ``lr * lr_min_ratio`` at ``cfg.steps``."""
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    t = min(1.0, (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup))
    return cfg.lr * (cfg.lr_min_ratio + (1 - cfg.lr_min_ratio) * 0.5 * (1 + math.cos(math.pi * t)))


def reconstruction_loss(kind: str, recon: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    recon = recon.float()
    loss = recon.new_zeros(())
    if "l1" in kind:
        loss = loss + F.l1_loss(recon, x)
    if "l2" in kind:
        loss = loss + F.mse_loss(recon, x)
    return loss


@contextlib.contextmanager
def deferred_interrupt():
    """Hold Ctrl-C until the current step is done, so the checkpoint written on interrupt
    holds a whole step (a step cut in half would make the resumed run diverge). Yields a
    list that is non-empty once Ctrl-C was pressed."""
    pressed: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield pressed
        return
    old = signal.signal(signal.SIGINT, lambda signum, frame: pressed.append(signum))
    try:
        yield pressed
    finally:
        signal.signal(signal.SIGINT, old)


class Trainer:
    """One tokenizer training run; ``run()`` trains to ``cfg.steps`` and writes ``out``.

    :param data: dataset directory (``entl collect``).
    :param out: tokenizer file to write; its checkpoint and logs sit beside it.
    :param cfg: the tokenizer config (a preset with overrides).
    :param seed: seeds weights, batch order and augmentation.
    """

    def __init__(self, data: str | os.PathLike, out: str | os.PathLike, cfg: TokenizerConfig, *, seed: int = 0,
                 device: str = "cpu", precision: str = "auto", ckpt_every: int = 250, log_every: int = 10,
                 progress: bool = True):
        self.data, self.out, self.cfg, self.seed = Path(data), Path(out), cfg, seed
        self.device = resolve_device(device)
        self.precision = resolve_precision(precision, self.device)
        self.trained_precision = None  # a resumed checkpoint's (older ones do not record it)
        self.ckpt_every, self.log_every, self.progress = ckpt_every, log_every, progress
        self.ds = Dataset(self.data)
        check_training_split(self.data)
        check_resolution(self.ds, cfg.resolution)
        self.checksum = dataset_checksum(self.data)

        torch.manual_seed(seed)
        self.model = VQModel(cfg).to(self.device)
        # fused: one pass over the parameters, not one small kernel per tensor and per op
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, betas=(0.9, 0.99),
                                     weight_decay=cfg.weight_decay, fused=True)
        self.disc = self.disc_opt = None
        if cfg.adv_weight > 0:
            self.disc = PatchDiscriminator(cfg.disc_channels).to(self.device)
            self.disc_opt = torch.optim.AdamW(self.disc.parameters(), lr=cfg.lr, betas=(0.5, 0.9), fused=True)
        self.gen = torch.Generator().manual_seed(seed)
        self.step = 0
        self._resume()

    # -- state ------------------------------------------------------------------------------
    def _state(self) -> dict:
        return {
            "format": TRAIN_FORMAT, "version": VERSION, "config": self.cfg.to_dict(), "seed": self.seed,
            "step": self.step, "dataset_checksum": self.checksum, "precision": self.precision,
            "model": self.model.state_dict(), "opt": self.opt.state_dict(),
            "disc": self.disc.state_dict() if self.disc else None,
            "disc_opt": self.disc_opt.state_dict() if self.disc_opt else None,
            "rng": {"torch": torch.get_rng_state(), "batches": self.gen.get_state(),
                    "cuda": torch.cuda.get_rng_state_all() if self.device.type == "cuda" else None},
        }

    def save_checkpoint(self) -> None:
        atomic_save(self._state(), ckpt_path(self.out))

    def _resume(self) -> None:
        path = ckpt_path(self.out)
        if not path.exists():
            return
        hint = f"delete {path} to start over, or pass another --out"
        st = load_checked(path, TRAIN_FORMAT, hint)
        try:
            saved = TokenizerConfig.from_dict(st["config"])
        except (TypeError, ValueError) as exc:
            raise EntlError(f"{path}: unreadable config ({exc}); {hint}") from None
        if replace(saved, steps=self.cfg.steps) != self.cfg:  # only --steps may change on resume
            diff = [f.name for f in fields(TokenizerConfig) if getattr(saved, f.name) != getattr(self.cfg, f.name)]
            raise EntlError(f"{path} was trained with another config (differs in {', '.join(diff)}); {hint}")
        if st["seed"] != self.seed:
            raise EntlError(f"{path} was trained with --seed {st['seed']}, not {self.seed}; {hint}")
        if st["dataset_checksum"] != self.checksum:
            raise EntlError(f"{path} was trained on another version of {self.data}; {hint}")
        # --precision auto is bf16 on one CPU and fp32 on another: the rest of the run would differ
        # (a finished run has no rest: it is saved again as it was)
        self.trained_precision = st.get("precision")
        if int(st["step"]) < self.cfg.steps and st.get("precision", self.precision) != self.precision:
            raise EntlError(f"{path} was trained in {st['precision']} and this run would continue in {self.precision}; "
                            f"resume with --precision {st['precision']}, or {hint}")
        try:
            self.model.load_state_dict(st["model"])
            self.opt.load_state_dict(st["opt"])
            if self.disc:
                self.disc.load_state_dict(st["disc"])
                self.disc_opt.load_state_dict(st["disc_opt"])
        except (KeyError, ValueError, RuntimeError, TypeError) as exc:
            raise EntlError(f"{path}: checkpoint does not fit the model ({type(exc).__name__}); {hint}") from None
        torch.set_rng_state(st["rng"]["torch"])
        if self.device.type == "cuda" and st["rng"].get("cuda") is not None:
            torch.cuda.set_rng_state_all(st["rng"]["cuda"])
        self.gen.set_state(st["rng"]["batches"])
        self.step = int(st["step"])

    # -- data -------------------------------------------------------------------------------
    def _load_frames(self) -> torch.Tensor:
        per_frame = self.cfg.resolution ** 2 * 3
        index = episode_frames(self.ds, train_episodes(self.ds, self.cfg.holdout_fraction),
                               max_frames=MAX_TRAIN_BYTES // per_frame)
        return torch.from_numpy(read_frames(self.ds, index))  # (N, H, W, 3) uint8

    def _batch(self, frames: torch.Tensor, n: int) -> torch.Tensor:
        idx = torch.randint(len(frames), (n,), generator=self.gen)
        x = to_model_input(frames[idx]).to(self.device)
        if self.cfg.hflip:
            flip = torch.rand(n, generator=self.gen) < 0.5
            x[flip.to(self.device)] = x[flip.to(self.device)].flip(-1)
        return x

    # -- training ---------------------------------------------------------------------------
    def _init_codebook(self, frames: torch.Tensor) -> None:
        """k-means on several batches of encoder outputs, so 1024+ codes start from distinct data."""
        if self.model.quantizer.is_initialised():
            return
        x = self._batch(frames, self.cfg.batch_size * KMEANS_BATCHES)
        with torch.no_grad(), autocast(self.device, self.precision):
            self.model.quantizer(self.model.encoder(x))

    def train_step(self, x: torch.Tensor) -> dict:
        cfg = self.cfg
        lr = lr_at(cfg, self.step)
        for g in self.opt.param_groups:
            g["lr"] = lr
        use_adv = self.disc is not None and self.step >= cfg.adv_start
        with autocast(self.device, self.precision):
            recon, idx, commit = self.model(x)
            rec = reconstruction_loss(cfg.rec_loss, recon, x)
            loss = rec + commit
            g_loss = generator_loss(self.disc(recon).float()) if use_adv else None
            if use_adv:
                loss = loss + cfg.adv_weight * g_loss
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
        self.opt.step()
        logs = {"loss": loss.item(), "rec": rec.item(), "commit": commit.item(), "lr": lr,
                "grad_norm": float(grad_norm),
                "batch_usage": idx.unique().numel() / cfg.vocab_size}
        with torch.no_grad():
            mse = F.mse_loss(recon.float().clamp(-1, 1), x).item() / 4  # [-1,1] -> [0,1] scale
            logs["psnr"] = 10 * math.log10(1 / max(mse, 1e-10))
        if use_adv:
            logs["g_adv"] = g_loss.item()
            for g in self.disc_opt.param_groups:
                g["lr"] = lr
            with autocast(self.device, self.precision):
                d_loss = hinge_d_loss(self.disc(x).float(), self.disc(recon.detach()).float())
            self.disc_opt.zero_grad(set_to_none=True)
            d_loss.backward()
            self.disc_opt.step()
            logs["d_loss"] = d_loss.item()
        self.step += 1
        return logs

    def run(self) -> dict:
        """Train to ``cfg.steps`` (continuing a checkpoint), write the tokenizer, return a summary."""
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        cfg = self.cfg
        logs: dict = {}
        if self.step < cfg.steps:
            frames = self._load_frames()
            self.model.train()
            self._init_codebook(frames)
            logd = log_dir(self.out)
            logd.mkdir(parents=True, exist_ok=True)
            # what a killed run logged past its checkpoint is logged again from there: drop it (the
            # JSON lines here, TensorBoard's by purge_step; 0 hides a dead run's that left no checkpoint)
            truncate_jsonl(logd / "metrics.jsonl", self.step)
            writer = SummaryWriter(str(logd), purge_step=self.step + 1 if self.step else 0)
            bar = tqdm(total=cfg.steps, initial=self.step, desc="tokenizer", unit="step",
                       disable=not self.progress, dynamic_ncols=True)
            try:
                with open(logd / "metrics.jsonl", "a") as jsonl, deferred_interrupt() as pressed:
                    while self.step < cfg.steps:
                        logs = self.train_step(self._batch(frames, cfg.batch_size))
                        bar.update(1)
                        if self.step % self.log_every == 0 or self.step == cfg.steps:
                            for k, v in logs.items():
                                writer.add_scalar(f"tokenizer/{k}", v, self.step)
                            jsonl.write(jsonl_line({"step": self.step, **logs}))
                            jsonl.flush()
                            bar.set_postfix(rec=f"{logs['rec']:.4f}", psnr=f"{logs['psnr']:.1f}",
                                            use=f"{logs['batch_usage']:.2f}")
                        if pressed:  # Ctrl-C loses nothing: re-running resumes from here
                            self.save_checkpoint()
                            raise KeyboardInterrupt
                        if self.step % self.ckpt_every == 0:
                            self.save_checkpoint()
            finally:
                bar.close()
                writer.close()
            self.save_checkpoint()
        tok = Tokenizer(self.model, device=self.device)
        tok.save(self.out, meta={"data": str(self.data), "dataset_checksum": self.checksum, "seed": self.seed,
                                 "steps": self.step, "precision": self.trained_precision or self.precision})
        return {"out": str(self.out), "steps": self.step, "hash": tok.hash, **{f"last_{k}": v for k, v in logs.items()}}


def train(data, out, cfg: TokenizerConfig, **kw) -> dict:
    """Train (or continue training) a tokenizer; see ``Trainer``."""
    return Trainer(data, out, cfg, **kw).run()
