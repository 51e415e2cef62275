"""The VQ autoencoder: a convolutional encoder and decoder (VQGAN's, without attention) around
the quantizer.

Images enter as float in [-1, 1], channels first. The encoder folds ``patch x patch`` pixels
into channels (pixel unshuffle), then halves the resolution ``cfg.num_down`` times with
strided convolutions; the decoder mirrors it with nearest-neighbour upsampling and a final
pixel shuffle.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from entl.tokenizer.config import TokenizerConfig
from entl.tokenizer.quantizer import Quantizer


def norm(kind: str, c: int) -> nn.Module:
    return nn.GroupNorm(8, c, eps=1e-6) if kind == "group" else nn.Identity()


class ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, kind: str = "group"):
        super().__init__()
        self.body = nn.Sequential(norm(kind, cin), nn.SiLU(), nn.Conv2d(cin, cout, 3, padding=1),
                                  norm(kind, cout), nn.SiLU(), nn.Conv2d(cout, cout, 3, padding=1))
        self.skip = nn.Conv2d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x):
        return self.skip(x) + self.body(x)


class Encoder(nn.Module):
    def __init__(self, cfg: TokenizerConfig):
        super().__init__()
        ch, p, kind = cfg.channels, cfg.patch, cfg.norm
        layers: list[nn.Module] = [nn.PixelUnshuffle(p), nn.Conv2d(3 * p * p, ch[0], 3, padding=1)]
        prev = ch[0]
        for i, c in enumerate(ch):
            for _ in range(cfg.res_blocks):
                layers.append(ResBlock(prev, c, kind))
                prev = c
            if i < cfg.num_down:
                layers.append(nn.Conv2d(c, c, 4, stride=2, padding=1))  # halve resolution
        layers += [ResBlock(prev, prev, kind), norm(kind, prev), nn.SiLU(), nn.Conv2d(prev, cfg.latent_dim, 1)]
        self.net = nn.Sequential(*layers)

    def forward(self, x):  # (B, 3, H, W) -> (B, latent, h, w)
        return self.net(x)


class Upsample(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        self.conv = nn.Conv2d(c, c, 3, padding=1)

    def forward(self, x):
        return self.conv(F.interpolate(x, scale_factor=2.0, mode="nearest"))


class Decoder(nn.Module):
    def __init__(self, cfg: TokenizerConfig):
        super().__init__()
        ch, p, kind = cfg.channels[::-1], cfg.patch, cfg.norm  # coarsest first
        prev = ch[0]
        layers: list[nn.Module] = [nn.Conv2d(cfg.latent_dim, prev, 3, padding=1), ResBlock(prev, prev, kind)]
        for i, c in enumerate(ch):
            for _ in range(cfg.res_blocks + 1):
                layers.append(ResBlock(prev, c, kind))
                prev = c
            if i < cfg.num_down:
                layers.append(Upsample(c))
        layers += [norm(kind, prev), nn.SiLU(), nn.Conv2d(prev, 3 * p * p, 3, padding=1), nn.PixelShuffle(p)]
        self.net = nn.Sequential(*layers)

    def forward(self, z):  # (B, latent, h, w) -> (B, 3, H, W)
        return self.net(z)


class VQModel(nn.Module):
    """Encoder, quantizer, decoder; ``forward`` returns what the training loss needs."""

    def __init__(self, cfg: TokenizerConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.quantizer = Quantizer(cfg)
        self.decoder = Decoder(cfg)

    def forward(self, x):
        z = self.encoder(x)  # (B, latent, h, w)
        zq, idx, commit = self.quantizer(z)
        recon = self.decoder(zq.to(z.dtype))
        return recon, idx, commit

    def encode(self, x) -> torch.Tensor:  # (B, 3, H, W) in [-1, 1] -> (B, h, w) int64
        return self.quantizer.indices(self.encoder(x))

    def decode(self, idx) -> torch.Tensor:  # (B, h, w) -> (B, 3, H, W), unclamped
        return self.decoder(self.quantizer.lookup(idx))


def to_model_input(frames: torch.Tensor) -> torch.Tensor:
    """uint8 (B, H, W, 3) -> float (B, 3, H, W) in [-1, 1]."""
    return frames.permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0)


def to_uint8(x: torch.Tensor) -> torch.Tensor:
    """float (B, 3, H, W) in [-1, 1] -> uint8 (B, H, W, 3), rounded and clamped."""
    return x.float().add(1.0).mul_(127.5).round_().clamp_(0, 255).to(torch.uint8).permute(0, 2, 3, 1)
