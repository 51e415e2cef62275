"""Tokenizer configuration: one dataclass that rebuilds the model, and the named presets.

A checkpoint stores ``asdict(config)``, so loading a tokenizer never needs the preset table:
changing a preset later does not change what an old file decodes to.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

from entl.errors import check_choice

QUANTIZERS = ("vq", "fsq")
REC_LOSSES = ("l1", "l2", "l1+l2")
NORMS = ("group", "none")


@dataclass(frozen=True)
class TokenizerConfig:
    """Architecture, quantizer and training settings of an image tokenizer."""

    resolution: int = 64
    """input frames are ``resolution x resolution`` RGB"""
    grid: int = 4
    """tokens per side: ``resolution / grid`` must be a power of two (the downsampling)"""
    patch: int = 4
    """space-to-depth factor at the input (pixel unshuffle), part of the downsampling: on a CPU,
    fewer pixels with more channels run far faster than full-resolution thin layers"""
    channels: tuple[int, ...] = (64, 128, 256)
    """encoder width per level, finest first: one more level than the stride-2 downsamplings"""
    res_blocks: int = 1
    """residual blocks per level (the decoder gets one more, as in VQGAN)"""
    norm: str = "group"
    """``group`` (GroupNorm, 8 groups) or ``none`` (EDSR-style blocks: cheaper on CPU)"""
    latent_dim: int = 64
    """channels of the encoder output the quantizer sees"""
    quantizer: str = "vq"
    """``vq`` (EMA codebook, k-means init, dead-code restart) or ``fsq``"""
    codebook_size: int = 1024
    """VQ codes; for FSQ the vocabulary is ``prod(fsq_levels)``"""
    codebook_dim: int = 32
    """VQ code width (a factorised low-dim codebook, ViT-VQGAN style, keeps usage high)"""
    cosine: bool = True
    """VQ: nearest code by cosine similarity of l2-normalised vectors"""
    ema_decay: float = 0.95
    """VQ: EMA decay of code means and cluster sizes"""
    dead_code_ratio: float = 0.03
    """VQ: a code whose EMA usage falls below this fraction of the mean is restarted"""
    commitment_weight: float = 0.25
    fsq_levels: tuple[int, ...] = (8, 5, 5, 5)
    """FSQ: levels per latent channel (8*5*5*5 = 1000 codes)"""
    rec_loss: str = "l1"
    """pixel reconstruction loss: ``l1``, ``l2`` or their sum"""
    adv_weight: float = 0.0
    """weight of the hinge PatchGAN loss on the generator; 0 turns the discriminator off"""
    adv_start: int = 2000
    """step at which the adversarial loss starts (the autoencoder must work first)"""
    disc_channels: int = 64
    lr: float = 1e-3
    lr_min_ratio: float = 0.1
    """cosine decay from ``lr`` to ``lr * lr_min_ratio`` over the run"""
    warmup: int = 100
    weight_decay: float = 0.0
    batch_size: int = 32
    steps: int = 1000
    holdout_fraction: float = 0.05
    """last episodes of a ``train`` dataset kept out of training, used by ``eval``"""
    hflip: bool = True
    """augment with horizontal flips (navigation views stay plausible when mirrored)"""

    def __post_init__(self):
        check_choice("quantizer", self.quantizer, QUANTIZERS)
        check_choice("rec_loss", self.rec_loss, REC_LOSSES)
        if self.resolution % self.grid:
            raise ValueError(f"resolution {self.resolution} is not a multiple of grid {self.grid}")
        down = self.resolution // self.grid
        if down < 1 or down & (down - 1):
            raise ValueError(f"resolution/grid = {down} must be a power of two; change grid or resolution")
        if self.patch < 1 or down % self.patch or self.patch & (self.patch - 1):
            raise ValueError(f"patch {self.patch} must be a power of two dividing resolution/grid = {down}")
        check_choice("norm", self.norm, NORMS)
        if len(self.channels) != self.num_down + 1:
            raise ValueError(f"channels needs {self.num_down + 1} entries for {self.resolution}->{self.grid} "
                             f"({self.num_down} downsamplings), got {len(self.channels)}")
        if any(c % 8 for c in self.channels) or self.latent_dim % 8:
            raise ValueError("channels and latent_dim must be multiples of 8 (GroupNorm uses 8 groups)")
        if self.quantizer == "vq" and self.codebook_size < 2:
            raise ValueError("codebook_size must be at least 2")

    @property
    def num_down(self) -> int:
        return int(math.log2(self.resolution // self.grid // self.patch))

    @property
    def vocab_size(self) -> int:
        return math.prod(self.fsq_levels) if self.quantizer == "fsq" else self.codebook_size

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TokenizerConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown tokenizer config keys {sorted(unknown)}")
        tuples = {f.name for f in fields(cls) if "tuple" in str(f.type)}
        return cls(**{k: tuple(v) if k in tuples else v for k, v in d.items()})

    def with_overrides(self, **kw) -> TokenizerConfig:
        return replace(self, **{k: v for k, v in kw.items() if v is not None})


# Measured on MiniWorld expert tours (train: 21k frames, val: 6k frames of unseen houses, all
# scored; `entl tokenizer eval`), repeat-last-frame baseline SSIM on the same frames 0.62:
#   quick  SSIM 0.742, PSNR 24.6 dB, usage 100%, 1000 steps in 7 min on one busy core
#   base   SSIM 0.937, PSNR 33.4 dB, usage 100%, 4000 steps in ~60 min on one busy core
# On 750 held-out frames of the cpu study's val tours (stochastic motion), each trained 1000 steps
# on its 120k train frames: quick SSIM 0.793, PSNR 26.7 dB; mid SSIM 0.852, PSNR 29.7 dB (38 min on
# a core shared with two trainings). `entl tokenizer recon --objects`: quick erases most objects,
# mid keeps the larger ones (duckie, barrel, chair), but saturated colours still come out wrong.
PRESETS: dict[str, TokenizerConfig] = {
    # CPU demo: 16 tokens per 64x64 frame, sized to train in <= 10 minutes on 2 cores. Small
    # objects blur away at this size; use `base` where frames must be read back.
    "quick": TokenizerConfig(),
    # 64 tokens per frame (8x8): more of the objects an ObjectNav agent must tell apart, at 3x the
    # tiny ENTL training cost per frame of quick's 16 tokens.
    "mid": TokenizerConfig(grid=8, channels=(64, 128)),
    # Quality: 64x64 -> 16x16 tokens (the paper's 256 tokens per frame, downsampling 4), all
    # layers at 16x16 after a 4x4 pixel unshuffle, so SSIM clears the repeat-last baseline.
    "base": TokenizerConfig(grid=16, patch=4, channels=(128,), res_blocks=3, steps=4000),
    # The paper's shape: 256x256 -> 16x16, 16384 codes; trains on a GPU, adversarial loss on.
    "paper": TokenizerConfig(resolution=256, grid=16, patch=2, channels=(128, 128, 256, 256), res_blocks=2,
                             latent_dim=256, codebook_size=16384, codebook_dim=32, steps=100_000,
                             lr=2e-4, batch_size=16, adv_weight=0.1, adv_start=20_000),
}


def preset(name: str) -> TokenizerConfig:
    check_choice("tokenizer preset", name, PRESETS)
    return PRESETS[name]


__all__ = ["TokenizerConfig", "PRESETS", "preset", "QUANTIZERS"]
