"""Pixel encoder: what a frame's VQ tokens lose, read from its RGB into the image-token slots.

At 4×4 tokens the ``quick`` tokenizer reconstructs walls and floors but erases most of the
objects an ObjectNav agent must tell apart: on the cpu study's val tours, a classifier reads the
category in view from a frame's tokens in 24% of the frames that show one (no better than always
naming the commonest category, about 25%), from the tokenizer's latents in 54%, and a small CNN
from the 64×64 RGB in 92% (``entl tokenizer probe``). An agent that reads only the tokens can
reach an object but not know which one it is looking at, so its Stop cannot depend on the goal.

With ``ENTLConfig.pixel_encoder = C`` a small CNN (three stride-2 convolutions of C, 2C, 4C
channels, one more at the same size, average-pooled to the token grid) maps frame I_t to one
feature per image-token slot, added to that slot's token embedding. It is a function of I_t,
which every slot of frame t may already see (DESIGN §5): the information flow is unchanged.
The tokens stay the frame head's inputs and targets.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class PixelEncoder(nn.Module):
    """``encoder(rgb) -> (B, T, S, D)``: ``rgb`` (B, T, H, W, 3) uint8 → a feature per token slot.

    The output grid is ``grid × grid`` with ``grid² = S`` (a square token grid, row-major as the
    tokenizer flattens it); frames of any size are pooled down to it (64×64 → 8×8 → the grid).
    """

    def __init__(self, channels: int, d: int, image_tokens: int):
        super().__init__()
        self.grid = math.isqrt(image_tokens)
        if self.grid ** 2 != image_tokens:
            raise ValueError(f"the pixel encoder needs a square token grid; {image_tokens} tokens are not")
        c = channels
        self.net = nn.Sequential(
            nn.Conv2d(3, c, 3, 2, 1), nn.GELU(), nn.Conv2d(c, 2 * c, 3, 2, 1), nn.GELU(),
            nn.Conv2d(2 * c, 4 * c, 3, 2, 1), nn.GELU(), nn.Conv2d(4 * c, 4 * c, 3, 1, 1), nn.GELU(),
            nn.AdaptiveAvgPool2d(self.grid), nn.Conv2d(4 * c, d, 1))
        # zero at the start: training begins from the tokens-only model and lets the pixels in as
        # they help (a default-initialised layer would add features 25x the token embeddings')
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        B, T, H, W, _ = rgb.shape
        x = rgb.reshape(B * T, H, W, 3).permute(0, 3, 1, 2).to(self.net[0].weight.dtype) / 255 - 0.5
        return self.net(x).flatten(2).transpose(1, 2).reshape(B, T, self.grid ** 2, -1)
