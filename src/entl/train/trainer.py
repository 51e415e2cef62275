"""Train ENTL on windows of a tokenized dataset: AdamW, warmup + cosine, bf16 autocast (where
native, ``entl.precision``), exact resume.

One process, or one per rank under ``torchrun`` (DistributedDataParallel; gloo on CPU, nccl on
GPU). The global batch is fixed: rank r of W takes samples ``[r·B/W, (r+1)·B/W)`` of each
global batch, and DDP averages gradients, so W processes follow the single-process run.
Only rank 0 writes (``RUN/config.json``, ``metrics.jsonl``, TensorBoard ``tb/``, checkpoints).

Reproducibility: ``seed`` fixes the initial weights, ``data_seed`` the window order and the HST
draws; the data stream is a pure function of its position (``entl.train.data``), so a
checkpoint holding model, optimizer, schedule, step, RNG states and data position resumes to
exactly the weights an uninterrupted run reaches — on the same machine with the same number
of torch threads (CPU reductions split by thread; ``config.json`` records the count).
"""

from __future__ import annotations

import dataclasses
import math
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from entl.data.store import check_training_split
from entl.errors import EntlError, check_choice
from entl.fileio import atomic_write_text, jsonl_line, to_json, truncate_jsonl
from entl.machine import describe
from entl.model import ENTL, ENTLConfig
from entl.precision import autocast, resolve_device, resolve_precision, warn_if_emulated
from entl.rundir import check_run_out
from entl.train.checkpoint import load_checkpoint, save_checkpoint
from entl.train.data import WindowDataset, load_tokens


@dataclass(kw_only=True)
class WindowTrainingConfig:
    """What every model trained on the windows of a tokenized dataset shares (ENTL and the
    behaviour-cloning baselines): schedule, seeds, precision, HST and logging."""

    steps: int = 1000
    """total optimizer steps (a resumed run continues up to this)"""
    stop_at: int | None = None
    """stop after this step while the schedule still spans ``steps`` (preemptible jobs, tests)"""
    batch_size: int = 8
    """global batch, split across ranks"""
    seed: int = 0
    """model initialisation seed"""
    data_seed: int = 0
    """data order and HST seed"""
    precision: str = "auto"
    """``bf16``, ``fp32`` or ``auto`` (bf16 where the device runs it natively); resolved here, so
    saved configs and checkpoints name the precision actually used"""
    lr: float = 1e-4
    min_lr_ratio: float = 0.1
    """cosine decays to lr × this"""
    warmup: int = 100
    weight_decay: float = 0.1
    grad_clip: float = 1.0
    hst: bool = True
    random_origin: bool = True
    """poses and goals relative to a random earlier frame of the episode (as a sliding agent sees them)"""
    data_frames: int | None = None
    """train on the first episodes, whole, up to this many frames (None: all of it): those of ``data``,
    then of each ``extra_data`` in turn"""
    val_data: str | None = None
    """dataset directory of validation trajectories (same tokenizer)"""
    val_every: int = 200
    val_windows: int = 64
    log_every: int = 10
    save_every: int = 100
    """steps between writes of last.pt"""
    device: str = "auto"
    quiet: bool = False

    def __post_init__(self):
        self.precision = resolve_precision(self.precision, self.device)
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError("--steps and --batch-size must be ≥ 1")
        if self.stop_at is not None and self.stop_at < 1:
            raise ValueError(f"--stop-at {self.stop_at}: give a step ≥ 1 (leave it out to train to --steps)")
        # each of these trains without an error and wrongly: a negative clip norm flips the
        # gradient, a negative ratio ends the cosine at a negative learning rate
        for name, ok, what in (("lr", self.lr > 0, "> 0"), ("grad_clip", self.grad_clip > 0, "> 0"),
                               ("min_lr_ratio", 0 <= self.min_lr_ratio <= 1, "in [0, 1]"),
                               ("warmup", self.warmup >= 0, "≥ 0"), ("weight_decay", self.weight_decay >= 0, "≥ 0")):
            if not ok:
                raise ValueError(f"--{name.replace('_', '-')} {getattr(self, name)}: give a value {what}")

    @property
    def end(self) -> int:
        """The step this invocation stops at."""
        return self.steps if self.stop_at is None else min(self.steps, self.stop_at)


# What a resumed run takes from its command rather than its checkpoint: where it reads and
# writes (a moved --extra-data too: the data identity check judges it), how long it runs, and how
# often it logs. Seeds, schedule shape, model and data order come from the checkpoint.
# ALWAYS_FROM_COMMAND are taken even where the command left them at their defaults (paths may
# move; --stop-at belongs to one invocation).
RESUMABLE = frozenset({"steps", "stop_at", "out", "device", "quiet", "val_every", "log_every", "save_every",
                       "keep_every", "data", "val_data", "tokenizer", "val_windows", "compile", "extra_data"})
ALWAYS_FROM_COMMAND = frozenset({"stop_at", "out", "device", "quiet", "data", "val_data", "tokenizer", "compile"})
# the flag that sets a config field, where it is not --field-name
FLAGS = {"model": "--set", "hst": "--no-hst"}


def check_resume_settings(saved, cfg, given, effective=getattr) -> None:
    """Refuse a resumed command whose ``given`` options (those set on its command line) other than
    :data:`RESUMABLE` differ from the checkpoint's settings ``saved``: the run keeps its own, so
    the option would be ignored without a word. ``effective(config, name)``: the value a setting
    has in effect (a window of None is the preset's), judged on the checkpoint's settings with the
    given ones in place: ``--set`` without ``--preset`` is over the run's own preset."""
    asked = dataclasses.replace(saved, **{k: getattr(cfg, k) for k in given if hasattr(saved, k)})
    for name in sorted(set(given) - RESUMABLE):
        if not hasattr(saved, name):
            continue
        old, new = effective(saved, name), effective(asked, name)
        if old != new:
            if isinstance(old, dict) and isinstance(new, dict):  # a model config: the fields that differ
                old, new = ({k: d.get(k) for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)}
                            for d in (old, new))
            flag = FLAGS.get(name, "--" + name.replace("_", "-"))
            if name == "random_origin":  # ENTL's flag turns it off, the baselines' on
                flag = "--random-origin" if new else "--no-random-origin"
            raise EntlError(f"{cfg.out} was trained with {name} = {old!r}, and this command gives {flag} ({new!r}): "
                            "a resumed run keeps its seeds, schedule, model and data; leave the option out to "
                            "continue it, or train a new --out with it")


def resumed_config(saved, cfg, given=None, effective=getattr):
    """The checkpoint's settings ``saved`` with ``cfg``'s :data:`RESUMABLE` ones.

    :param given: the names the user set (the CLI's explicit options), so that an option left
        out keeps the checkpoint's value rather than the parser's default, and one that would be
        ignored is refused (:func:`check_resume_settings`); None: all of ``cfg``'s, nothing refused.
    """
    if given is not None:
        check_resume_settings(saved, cfg, given, effective)
    names = RESUMABLE if given is None else RESUMABLE & (set(given) | ALWAYS_FROM_COMMAND)
    names = {k for k in names if hasattr(saved, k)}
    out = dataclasses.replace(saved, **{k: getattr(cfg, k) for k in names})
    if out.steps != saved.steps:
        import sys

        print(f"entl: resuming a run planned for {saved.steps} steps up to --steps {out.steps}: the learning-rate "
              "schedule is re-planned from the checkpoint's step", file=sys.stderr)
    return out


def replan_lr(opt: torch.optim.Optimizer, sched: torch.optim.lr_scheduler.LambdaLR) -> None:
    """Set each group's rate for the step a resumed run takes next from *this* run's schedule.

    The optimizer's state holds the rate the checkpoint's schedule set, and a LambdaLR's state
    does not hold its lambda: with --steps changed, the first resumed step would use the old
    plan's rate. Unchanged, this recomputes the same value.
    """
    for g, base, f in zip(opt.param_groups, sched.base_lrs, sched.lr_lambdas):
        g["lr"] = base * f(sched.last_epoch)


def data_identity(data: WindowDataset, tokenizer: str | None = None) -> dict:
    """What a checkpoint records of its training data, for :func:`check_same_data`: the window
    count (the data order is a function of it) and a digest of the image tokens (another
    tokenizer with the same grid and vocabulary gives as many windows, but other inputs); with
    the ``tokenizer`` file that made them, its hash, by which an agent of the run checks the
    tokenizer it is given (:func:`entl.rundir.check_run_tokenizer`)."""
    import hashlib

    # of the values, whatever the dtype they came in (a view's int16, a --tokens .npy's int64)
    digest = hashlib.blake2b(np.ascontiguousarray(data.tokens, dtype=np.int64).tobytes(), digest_size=16).hexdigest()
    out = {"data_windows": len(data), "data_tokens": digest}
    if tokenizer:
        from entl.tokenizer import Tokenizer

        out["tokenizer_hash"] = Tokenizer.load(tokenizer).hash
    return out


def check_same_data(state: dict, now: dict) -> dict:
    """Refuse to resume ``state`` on other data than it was trained on (``now``: this run's
    :func:`data_identity`; checks what the checkpoint records). Returns the identity the resumed
    run records: ``now``, with the checkpoint's tokenizer hash where its tokens came as ``--tokens``."""
    if "data_windows" in state and int(state["data_windows"]) != now["data_windows"]:
        raise EntlError(f"the checkpoint was trained on {int(state['data_windows'])} windows, but --data now gives "
                        f"{now['data_windows']} (the data changed); resume with the run's own data, or start a "
                        "new --out")
    if "data_tokens" in state and state["data_tokens"] != now["data_tokens"]:
        raise EntlError("the checkpoint was trained on other image tokens than --data's tokenized view gives now "
                        "(another --tokenizer or --tokens); resume with the run's own tokenizer, or start a new --out")
    return {**({"tokenizer_hash": state["tokenizer_hash"]} if "tokenizer_hash" in state else {}), **now}


@dataclass
class TrainConfig(WindowTrainingConfig):
    data: str
    """dataset directory (``entl collect``)"""
    out: str
    """run directory: config.json, metrics.jsonl, tb/, last.pt, ckpt-*.pt"""
    tokenizer: str | None = None
    """tokenizer file; its tokenized view of ``data`` gives the image tokens"""
    frame_input: str = "tokens"
    """the model's frame input: ``tokens`` (VQ token embeddings) or ``latents`` (the tokenizer
    encoder's continuous outputs before quantization, a frame encoder's per-patch features; the
    frame head still predicts tokens)"""
    extra_data: list = field(default_factory=list)
    """more dataset directories trained on with ``data`` (e.g. policy-driven episodes, ``entl
    collect --policy``), each tokenized with the same tokenizer"""
    preset: str = "entl-tiny"
    model: dict = field(default_factory=dict)
    """ENTLConfig overrides (``--set d_model=64``)"""
    window: int | None = None
    """frames per window (default: the preset's)"""
    frame_loss_weight: float = 1.0
    pose_loss_weight: float = 1.0
    action_loss_weight: float = 1.0
    keep_every: int = 1000
    """steps between kept periodic checkpoints ckpt-STEP.pt"""
    compile: bool = False
    """``torch.compile`` the training forward: fused elementwise kernels made bf16 steps on one
    2-core CPU 1.31× faster for ``entl-tiny`` and about 1.1× for ``entl-50m`` (`entl bench train
    --compile`), after one to three minutes of compilation (a C++ compiler is needed); on
    another, with AMX, the bf16 ``entl-50m`` step ran at 0.93×. Measure before a long run."""

    def __post_init__(self):
        super().__post_init__()
        check_choice("frame input", self.frame_input, ("tokens", "latents"))
        for head in ("frame", "pose", "action"):
            if getattr(self, f"{head}_loss_weight") < 0:
                raise ValueError(f"--{head}-loss-weight {getattr(self, f'{head}_loss_weight')}: give a weight ≥ 0 "
                                 "(0 leaves the head untrained)")


def _effective(cfg: TrainConfig, name: str):
    """A setting as it takes effect: a window of None is the preset's, ``--set`` overrides are
    the model config they make (``--set d_model=128`` on entl-tiny changes nothing)."""
    if name == "window":
        return Trainer.window_for(cfg)
    if name == "model":
        return ENTLConfig.preset(cfg.preset, **cfg.model).to_dict()
    return getattr(cfg, name)


def lr_factor(step: int, warmup: int, total: int, min_ratio: float) -> float:
    """Linear warmup over ``warmup`` steps, then cosine from 1 to ``min_ratio`` at ``total``."""
    if step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def _distributed() -> tuple[int, int]:
    """(rank, world size), initialising the process group when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def _rng_state() -> dict:
    s = {"torch": torch.get_rng_state(), "python": list(random.getstate()[1]),
         "python_version": random.getstate()[0], "python_gauss": random.getstate()[2]}
    if torch.cuda.is_available():  # dropout on a GPU draws from the CUDA generators
        s["cuda"] = torch.cuda.get_rng_state_all()
    return s


def _set_rng_state(s: dict) -> None:
    torch.set_rng_state(s["torch"])
    random.setstate((s["python_version"], tuple(s["python"]), s["python_gauss"]))
    if "cuda" in s and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(s["cuda"])


class Trainer:
    """Holds the model, optimizer, schedule and data of one run; :func:`train` drives it."""

    def __init__(self, cfg: TrainConfig, tokens: np.ndarray | None = None, val_tokens: np.ndarray | None = None):
        self.rank, self.world = _distributed()
        self.out = Path(cfg.out)
        self.cfg = cfg
        if cfg.batch_size % self.world:
            raise ValueError(f"--batch-size {cfg.batch_size} must be divisible by the {self.world} ranks")
        self.device = resolve_device(cfg.device)
        if str(self.device) == "cuda" and self.world > 1:
            self.device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}")
        warn_if_emulated(cfg.precision, self.device)
        check_training_split(cfg.data)
        for d in cfg.extra_data:
            check_training_split(d, "--extra-data")
        if tokens is None:
            if not cfg.tokenizer:
                raise ValueError("give --tokenizer FILE (or --tokens FILE.npy) for the image tokens")
            tokens = load_tokens(cfg.data, cfg.tokenizer)
        if cfg.extra_data and not cfg.tokenizer:
            raise ValueError("--extra-data needs --tokenizer (its tokenized view of each directory)")
        extra = [load_tokens(d, cfg.tokenizer) for d in cfg.extra_data]
        latents = cfg.frame_input == "latents"
        if latents and not cfg.tokenizer:
            raise ValueError("--frame-input latents needs --tokenizer (its latents view of each directory)")
        roots = [cfg.data, *cfg.extra_data]
        rgb = ENTLConfig.preset(cfg.preset, **cfg.model).reads_rgb  # a motion or pixel encoder
        self.data = WindowDataset.from_dirs(roots, [tokens, *extra], window=self.window_for(cfg), hst=cfg.hst,
                                            random_origin=cfg.random_origin, rgb=rgb, max_frames=cfg.data_frames,
                                            features=[load_tokens(d, cfg.tokenizer, "latents") for d in roots]
                                            if latents else None)
        self.val = None
        if cfg.val_data:
            if val_tokens is None:
                if not cfg.tokenizer:
                    raise ValueError("val_data with image tokens given directly needs val_tokens (the CLI: "
                                     "--val-data with --tokens needs --val-tokens)")
                val_tokens = load_tokens(cfg.val_data, cfg.tokenizer)
            self.val = WindowDataset.from_dirs([cfg.val_data], [val_tokens], window=self.window_for(cfg), hst=cfg.hst,
                                               random_origin=cfg.random_origin, rgb=rgb,
                                               features=[load_tokens(cfg.val_data, cfg.tokenizer, "latents")]
                                               if latents else None)
        self.model_config = self.resolve_model_config(cfg, self.data)
        self.data_identity = data_identity(self.data, cfg.tokenizer)  # once: a digest of every token
        torch.manual_seed(cfg.seed)
        random.seed(cfg.seed)
        self.model = ENTL(self.model_config).to(self.device)
        self.opt = self.model.configure_optimizer(cfg.lr, cfg.weight_decay)
        self.sched = torch.optim.lr_scheduler.LambdaLR(
            self.opt, lambda s: lr_factor(s, cfg.warmup, cfg.steps, cfg.min_lr_ratio))
        self.step = 0
        self.ddp = self.model
        if self.world > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.ddp = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        if cfg.compile:  # checkpoints keep saving self.model, the module compiled code runs
            self.ddp = torch.compile(self.ddp)

    @staticmethod
    def window_for(cfg: TrainConfig) -> int:
        return cfg.window or ENTLConfig.preset(cfg.preset, **cfg.model).window

    @staticmethod
    def resolve_model_config(cfg: TrainConfig, data: WindowDataset) -> ENTLConfig:
        vocab = int(data.tokens.max()) + 1
        over = {"image_tokens": data.image_tokens, "window": Trainer.window_for(cfg),
                "num_categories": max(1, len(getattr(data, "categories", [])) or data.visible.shape[1]),
                "frame_loss_weight": cfg.frame_loss_weight, "pose_loss_weight": cfg.pose_loss_weight,
                "action_loss_weight": cfg.action_loss_weight}
        if data.features is not None:
            over["frame_features"] = int(data.features.shape[-1])
        if cfg.tokenizer:
            from entl.model.config import tokenizer_overrides

            over.update(tokenizer_overrides(cfg.tokenizer))
        over.update(cfg.model)
        mcfg = ENTLConfig.preset(cfg.preset, **over)
        if vocab > mcfg.vocab_size:
            raise EntlError(f"image tokens go up to {vocab - 1} but the model vocabulary is {mcfg.vocab_size}")
        return mcfg

    # ---- checkpoints ----------------------------------------------------------------------

    def state(self) -> dict:
        return {"model": self.model.state_dict(), "optimizer": self.opt.state_dict(),
                "scheduler": self.sched.state_dict(), "step": self.step,
                "config": self.model_config.to_dict(), "train_config": dataclasses.asdict(self.cfg),
                "rng": _rng_state(), "data_position": self.step * self.cfg.batch_size,
                **self.data_identity}

    def load_state(self, s: dict) -> None:
        # fields the checkpoint predates take their defaults, as they do when the model is loaded
        saved, now = ENTLConfig.from_dict(s["config"]).to_dict(), self.model_config.to_dict()
        if saved != now:
            diff = {k: (v, now.get(k)) for k, v in saved.items() if now.get(k) != v}
            raise EntlError(f"checkpoint model config differs from this run's (checkpoint, now): {diff}")
        self.data_identity = check_same_data(s, self.data_identity)
        self.model.load_state_dict(s["model"])
        self.opt.load_state_dict(s["optimizer"])
        self.sched.load_state_dict(s["scheduler"])
        replan_lr(self.opt, self.sched)
        self.step = int(s["step"])
        _set_rng_state(s["rng"])

    def kept_step(self) -> bool:
        return self.step % self.cfg.keep_every == 0 or self.step == self.cfg.steps

    def save(self) -> None:
        if self.rank == 0:
            save_checkpoint(self.state(), self.out / "last.pt")
            if self.kept_step():
                save_checkpoint(self.state(), self.out / f"ckpt-{self.step:07d}.pt")

    # ---- loop -----------------------------------------------------------------------------

    def local_batch(self, step: int) -> dict:
        gb, lb = self.cfg.batch_size, self.cfg.batch_size // self.world
        first = step * gb + self.rank * lb
        batch = self.data.batch(range(first, first + lb), self.cfg.data_seed)
        return {k: v.to(self.device) for k, v in batch.items()}

    def train_step(self) -> dict:
        self.ddp.train()
        batch = self.local_batch(self.step)
        with autocast(self.device, self.cfg.precision):
            out = self.ddp(batch)
        out.loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        lr = self.opt.param_groups[0]["lr"]
        self.opt.step()
        self.sched.step()
        self.opt.zero_grad(set_to_none=True)
        self.step += 1
        names = ["loss", *out.losses]  # pose, action, frame (and object, where that head is on)
        vals = torch.stack([out.loss.detach()] + [v.detach() for v in out.losses.values()]).float()
        if self.world > 1:  # report the global-batch mean
            dist.all_reduce(vals)
            vals /= self.world
        return {**dict(zip(names, vals.tolist())), "lr": lr, "grad_norm": float(grad_norm)}

    @torch.no_grad()
    def validate(self) -> dict:
        self.model.eval()
        sums, n = {"loss": 0.0}, 0
        for batch in self.val.fixed_batches(self.cfg.val_windows, self.cfg.batch_size):
            batch = {k: v.to(self.device) for k, v in batch.items()}
            with autocast(self.device, self.cfg.precision):
                out = self.model(batch)
            b = len(batch["action"])
            sums["loss"] += float(out.loss) * b
            for k, v in out.losses.items():
                sums[k] = sums.get(k, 0.0) + float(v) * b
            n += b
        return {k: v / n for k, v in sums.items()}


def _prepare_run_dir(cfg: TrainConfig, resume: bool) -> Path:
    out = Path(cfg.out)
    check_run_out(out)
    last = out / "last.pt"
    if not resume and last.exists():
        raise FileExistsError(f"{out} already holds a run ({last}); pass --resume to continue it "
                              "or choose another --out")
    if resume and not last.exists():
        raise EntlError(f"--resume: {last} does not exist; start the run without --resume")
    return out


def train(cfg: TrainConfig, *, resume: bool = False, tokens: np.ndarray | None = None,
          val_tokens: np.ndarray | None = None, given: set[str] | None = None) -> dict:
    """Train (or with ``resume`` continue ``cfg.out/last.pt``) up to ``cfg.steps``; return the last metrics.

    ``tokens``/``val_tokens`` give image tokens (N, S) directly instead of a tokenizer's view;
    ``given``: on resume, the settings the user set (:func:`resumed_config`).
    """
    out = _prepare_run_dir(cfg, resume)
    state = None
    if resume:
        state = load_checkpoint(out / "last.pt")  # raises on damage, before anything is written
        cfg = resumed_config(TrainConfig(**state["train_config"]), cfg, given, effective=_effective)
    tr = Trainer(cfg, tokens, val_tokens)
    if state is not None:
        tr.load_state(state)
    rank0 = tr.rank == 0
    writer = None
    if rank0:
        out.mkdir(parents=True, exist_ok=True)
        resolved = {"train": dataclasses.asdict(cfg), "model": tr.model_config.to_dict(), "world_size": tr.world,
                    "threads": torch.get_num_threads(),
                    "windows": len(tr.data), "data_frames_used": tr.data.frames_used,
                    "episodes_too_short": tr.data.episodes_dropped,
                    "params": tr.model.param_counts()["params"], "machine": describe()}
        atomic_write_text(out / "config.json", to_json(resolved))
        if resume:
            truncate_jsonl(out / "metrics.jsonl", tr.step)
        else:  # a fresh run in a directory left by a run that never reached a checkpoint
            (out / "metrics.jsonl").unlink(missing_ok=True)
        from torch.utils.tensorboard import SummaryWriter

        # hides the events a killed run logged past its checkpoint (purge_step: those at or after it);
        # a fresh run hides every event of one that never reached a checkpoint
        writer = SummaryWriter(str(out / "tb"), purge_step=tr.step + 1 if resume else 0)
    end = cfg.end
    from tqdm import tqdm

    bar = tqdm(total=cfg.steps, initial=tr.step, disable=not rank0 or cfg.quiet, desc="train", unit="step",
               dynamic_ncols=True)
    metrics, frames = {}, 0
    log = open(out / "metrics.jsonl", "a") if rank0 else None
    try:
        if tr.val is not None and tr.step == 0 and rank0:  # the start of every validation curve
            _log(log, writer, {"step": 0, "split": "val", **tr.validate()})
        t0 = time.perf_counter()  # frames_per_s: the steps' own time, validation and saving left out
        while tr.step < end:
            m = tr.train_step()
            frames += cfg.batch_size * tr.data.window
            bar.update(1)
            bar.set_postfix(loss=f"{m['loss']:.3f}")
            metrics = {"step": tr.step, "split": "train", **m}
            if rank0 and (tr.step % cfg.log_every == 0 or tr.step == end):
                metrics["frames_per_s"] = frames / (time.perf_counter() - t0)
                frames, t0 = 0, time.perf_counter()
                _log(log, writer, metrics)
            paused = time.perf_counter()
            if tr.val is not None and (tr.step % cfg.val_every == 0 or tr.step == end):
                if rank0:
                    _log(log, writer, {"step": tr.step, "split": "val", **tr.validate()})
                if tr.world > 1:
                    dist.barrier()
            if tr.step % cfg.save_every == 0 or tr.kept_step() or tr.step == end:
                tr.save()
            t0 += time.perf_counter() - paused
    finally:
        bar.close()
        if log:
            log.close()
        if writer:
            writer.close()
    if tr.world > 1:
        dist.barrier()
    return metrics


def _log(f, writer, metrics: dict) -> None:
    f.write(jsonl_line(metrics))
    f.flush()
    split = metrics["split"]
    for k, v in metrics.items():
        if k not in ("step", "split"):
            writer.add_scalar(f"{split}/{k}", v, metrics["step"])
