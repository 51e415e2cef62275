"""``Tokenizer``: the frozen, trained image tokenizer other stages use.

    tok = Tokenizer.load("tok.pt")
    tokens = tok.encode(frames)          # uint8 (N, H, W, 3) -> int64 tensor (N, h, w)
    frames2 = tok.decode(tokens)         # -> uint8 numpy (N, H, W, 3)
    z = tok.latents(frames)              # -> float32 (N, h, w, F): the encoder before quantization

``hash`` is a sha256 over the config and every tensor of the weights: it names the tokenized
views (``entl.tokenizer.view``) so a view made by other weights is never read.
"""

from __future__ import annotations

import hashlib
import json
import os
from contextlib import contextmanager, nullcontext

import numpy as np
import torch

from entl.errors import EntlError
from entl.precision import autocast, resolve_device, resolve_precision
from entl.tokenizer.checkpoint import TOKENIZER_FORMAT, VERSION, atomic_save, load_checked
from entl.tokenizer.config import TokenizerConfig
from entl.tokenizer.model import VQModel, to_model_input, to_uint8


def weights_hash(cfg: TokenizerConfig, model: torch.nn.Module) -> str:
    h = hashlib.sha256(json.dumps(cfg.to_dict(), sort_keys=True).encode())
    for name, t in sorted(model.state_dict().items()):
        t = t.detach().cpu().contiguous().reshape(-1)
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


@contextmanager
def _ieee_fp32():
    """fp32 on a GPU as on a CPU: cuDNN convolutions default to TF32, 10-bit mantissas, which would
    give a GPU's tokens other near-ties than a CPU's under the same tokenizer hash."""
    conv, mm = torch.backends.cudnn.conv, torch.backends.cuda.matmul
    saved = conv.fp32_precision, mm.fp32_precision
    conv.fp32_precision = mm.fp32_precision = "ieee"
    try:
        yield
    finally:
        conv.fp32_precision, mm.fp32_precision = saved


class Tokenizer:
    """A trained VQ tokenizer in inference mode.

    :param model: the trained ``VQModel`` (put in eval mode, gradients off).
    :param device: where encode/decode run.
    :param precision: ``fp32``, ``bf16`` or ``auto``. ``auto`` decodes in bf16 where that is
        fast (AMX CPUs, bf16 GPUs: 4x on decode, same SSIM) but always encodes in fp32: bf16
        flips ~1% of tokens at near-ties, and tokens must not depend on the machine that made
        them (a view and a streaming agent must agree). ``bf16`` uses it for both.
    """

    def __init__(self, model: VQModel, *, device: str | torch.device = "cpu", precision: str = "auto"):
        if not model.quantizer.is_initialised():
            # vector-quantize-pytorch runs k-means on the first batch it sees, even in eval mode: the
            # first encode would change the weights under the hash and the tokens of every later frame
            raise ValueError("this VQ model's codebook is not initialised yet (k-means on its first training batch): "
                             "train it (`entl tokenizer train`), or initialise the codebook before encoding with it")
        self.cfg: TokenizerConfig = model.cfg
        self.device = resolve_device(device)
        # channels-last (NHWC), the layout the frames arrive in: oneDNN's convolutions encode a single
        # frame (the streaming agent's step) about 1.25x faster so, a batch 1.05x, to the same tokens
        self.model = model.to(self.device, memory_format=torch.channels_last).eval().requires_grad_(False)
        self.precision = resolve_precision(precision, self.device)  # decoder
        self.encode_precision = "fp32" if precision == "auto" else self.precision
        self._hash: str | None = None
        self.meta: dict = {}

    # -- identity ---------------------------------------------------------------------------
    @property
    def vocab_size(self) -> int:
        return self.cfg.vocab_size

    @property
    def grid(self) -> tuple[int, int]:
        return (self.cfg.grid, self.cfg.grid)

    @property
    def resolution(self) -> int:
        return self.cfg.resolution

    @property
    def hash(self) -> str:
        if self._hash is None:  # weights are frozen, so hashing once is enough
            self._hash = weights_hash(self.cfg, self.model)
        return self._hash

    def default_batch_size(self) -> int:
        return max(1, (1 << 20) // (self.resolution * self.resolution))  # 256 frames at 64x64

    # -- encode / decode --------------------------------------------------------------------
    def encode(self, frames, batch_size: int | None = None) -> torch.Tensor:
        """uint8 frames (N, H, W, 3), numpy or torch -> int64 tokens (N, h, w) on the CPU."""
        frames = self._check_frames(frames)
        bs = batch_size or self.default_batch_size()
        out = []
        with torch.inference_mode(), self._autocast(self.encode_precision):
            for i in range(0, len(frames), bs):
                x = to_model_input(frames[i:i + bs].to(self.device))
                out.append(self.model.encode(x).cpu())
        h, w = self.grid
        return torch.cat(out) if out else torch.zeros((0, h, w), dtype=torch.int64)

    def latents(self, frames, batch_size: int | None = None) -> torch.Tensor:
        """uint8 frames (N, H, W, 3) -> float32 encoder outputs (N, h, w, F) before quantization:
        the tokenizer as a continuous frame encoder (F = ``latent_dim``), in fp32 like
        :meth:`encode`."""
        frames = self._check_frames(frames)
        bs = batch_size or self.default_batch_size()
        out = []
        with torch.inference_mode(), self._autocast(self.encode_precision):
            for i in range(0, len(frames), bs):
                z = self.model.encoder(to_model_input(frames[i:i + bs].to(self.device)))
                out.append(z.float().permute(0, 2, 3, 1).cpu())
        h, w = self.grid
        return torch.cat(out) if out else torch.zeros((0, h, w, self.latent_dim))

    def encode_with_latents(self, frames, batch_size: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`encode` and :meth:`latents` of the same frames from one encoder run."""
        frames = self._check_frames(frames)
        bs = batch_size or self.default_batch_size()
        tokens, latents = [], []
        with torch.inference_mode(), self._autocast(self.encode_precision):
            for i in range(0, len(frames), bs):
                z = self.model.encoder(to_model_input(frames[i:i + bs].to(self.device)))
                tokens.append(self.model.quantizer.indices(z).cpu())
                latents.append(z.float().permute(0, 2, 3, 1).cpu())
        h, w = self.grid
        if not tokens:
            return torch.zeros((0, h, w), dtype=torch.int64), torch.zeros((0, h, w, self.latent_dim))
        return torch.cat(tokens), torch.cat(latents)

    def code_latents(self, tokens) -> torch.Tensor:
        """Integer tokens (N, h, w) -> float32 (N, h, w, F): each token's codebook vector as the
        decoder reads it (after the quantizer's output projection), with the shape of :meth:`latents`.
        Where the codebook has its own dimension and cosine distances (the VQ presets), no loss pulls
        these towards the encoder's latents, and they lie far from them (on the cpu study's val frames:
        cosine -0.01, a quarter of the norm): a model trained on latents reads a frame known only by its
        tokens as ``latents(decode(tokens))`` instead (the streaming agent does)."""
        tokens = self._check_tokens(tokens)
        with torch.inference_mode():
            return self.model.quantizer.lookup(tokens.to(self.device)).float().permute(0, 2, 3, 1).cpu()

    @property
    def latent_dim(self) -> int:
        return self.cfg.latent_dim

    def _check_frames(self, frames) -> torch.Tensor:
        frames = torch.as_tensor(frames)
        r = self.resolution
        if frames.dtype != torch.uint8 or frames.ndim != 4 or tuple(frames.shape[1:]) != (r, r, 3):
            raise ValueError(f"expected uint8 frames (N, {r}, {r}, 3), got {frames.dtype} {tuple(frames.shape)}")
        return frames

    def _check_tokens(self, tokens) -> torch.Tensor:
        tokens = torch.as_tensor(tokens)
        if tokens.dtype.is_floating_point or tokens.dtype == torch.bool or tokens.ndim != 3 \
                or tuple(tokens.shape[1:]) != self.grid:
            raise ValueError(f"expected integer tokens (N, {self.grid[0]}, {self.grid[1]}), got "
                             f"{tokens.dtype} {tuple(tokens.shape)}")
        if tokens.numel() and (int(tokens.min()) < 0 or int(tokens.max()) >= self.vocab_size):
            raise ValueError(f"tokens must lie in [0, {self.vocab_size}), got [{int(tokens.min())}, "
                             f"{int(tokens.max())}]")
        return tokens.long()

    def decode(self, tokens, batch_size: int | None = None) -> np.ndarray:
        """Integer tokens (N, h, w), numpy or torch -> uint8 frames (N, H, W, 3) numpy."""
        tokens = self._check_tokens(tokens)
        bs = batch_size or self.default_batch_size()
        out = []
        with torch.inference_mode(), self._autocast(self.precision):
            for i in range(0, len(tokens), bs):
                x = self.model.decode(tokens[i:i + bs].to(self.device, torch.int64))
                out.append(to_uint8(x).cpu().numpy())
        r = self.resolution
        return np.concatenate(out) if out else np.zeros((0, r, r, 3), np.uint8)

    def reconstruct(self, frames, batch_size: int | None = None) -> np.ndarray:
        return self.decode(self.encode(frames, batch_size), batch_size)

    def _autocast(self, precision: str):
        if precision == "bf16":
            return autocast(self.device, precision)
        return _ieee_fp32() if self.device.type == "cuda" else nullcontext()

    # -- files ------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike, meta: dict | None = None) -> None:
        state = {k: v.cpu() for k, v in self.model.state_dict().items()}
        atomic_save({"format": TOKENIZER_FORMAT, "version": VERSION, "config": self.cfg.to_dict(),
                     "model": state, "hash": self.hash, "meta": meta or {}}, path)

    @staticmethod
    def read_config(path: str | os.PathLike) -> TokenizerConfig:
        """A tokenizer file's config alone (its grid, vocabulary, resolution), without building the
        model: what sizing another model needs."""
        obj = load_checked(path, TOKENIZER_FORMAT, "train one with `entl tokenizer train --data DIR --out FILE`")
        try:
            return TokenizerConfig.from_dict(obj["config"])
        except (KeyError, ValueError, TypeError) as exc:
            raise EntlError(f"{path}: not a tokenizer's config ({type(exc).__name__}: {exc})") from None

    @classmethod
    def load(cls, path: str | os.PathLike, *, device: str = "cpu", precision: str = "auto") -> Tokenizer:
        hint = "train one with `entl tokenizer train --data DIR --out FILE`"
        obj = load_checked(path, TOKENIZER_FORMAT, hint)
        try:
            cfg = TokenizerConfig.from_dict(obj["config"])
            model = VQModel(cfg)
            model.load_state_dict(obj["model"])
        except (KeyError, ValueError, TypeError, RuntimeError) as exc:
            raise EntlError(f"{path}: tokenizer weights do not match its config ({type(exc).__name__}: "
                            f"{str(exc).splitlines()[0][:160]}); {hint}") from None
        tok = cls(model, device=device, precision=precision)
        if obj.get("hash") and obj["hash"] != tok.hash:
            raise EntlError(f"{path}: weights do not match the hash recorded in the file (corrupt?); {hint}")
        tok.meta = obj.get("meta", {})
        return tok

    def __repr__(self) -> str:
        return (f"Tokenizer({self.resolution}x{self.resolution} -> {self.grid[0]}x{self.grid[1]}, "
                f"vocab {self.vocab_size}, {self.cfg.quantizer}, hash {self.hash[:12]})")
