"""The quantizer between encoder and decoder: VQ (EMA codebook) or FSQ behind one interface.

Both come from ``vector-quantize-pytorch``. The interface works on feature maps
``(B, C, h, w)`` and integer index maps ``(B, h, w)`` (int64), whatever the backend.
"""

from __future__ import annotations

import torch
from torch import nn

from entl.tokenizer.config import TokenizerConfig


class Quantizer(nn.Module):
    """``forward(z) -> (z_q, indices, loss)``; ``lookup(indices) -> z_q``."""

    def __init__(self, cfg: TokenizerConfig):
        super().__init__()
        self.kind = cfg.quantizer
        self.vocab_size = cfg.vocab_size
        if cfg.quantizer == "vq":
            from vector_quantize_pytorch import VectorQuantize

            self.vq = VectorQuantize(
                dim=cfg.latent_dim,
                codebook_size=cfg.codebook_size,
                codebook_dim=cfg.codebook_dim,
                decay=cfg.ema_decay,
                kmeans_init=True,
                kmeans_iters=10,
                # `threshold_ema_dead_code` is deprecated in vector-quantize-pytorch 1.34 in
                # favour of this ratio of the mean EMA cluster size.
                dead_code_threshold_ratio=cfg.dead_code_ratio,
                use_cosine_sim=cfg.cosine,
                commitment_weight=cfg.commitment_weight,
                accept_image_fmap=True,
            )
        else:
            from vector_quantize_pytorch import FSQ

            self.vq = FSQ(levels=list(cfg.fsq_levels), dim=cfg.latent_dim)

    def forward(self, z: torch.Tensor):
        # Distances and codebook EMA stay in fp32 even inside a bf16 autocast region: a bf16
        # argmin flips near-ties, which would make tokens depend on the precision used.
        with torch.autocast(z.device.type, enabled=False):
            z = z.float()
            if self.kind == "vq":
                zq, idx, loss = self.vq(z)
            else:
                zq, idx = self.vq(z)
                loss = z.new_zeros(())
        return zq, idx.long(), loss  # (B, C, h, w), (B, h, w), ()

    @torch.no_grad()
    def indices(self, z: torch.Tensor) -> torch.Tensor:
        """Indices only, without touching the codebook (eval-mode forward)."""
        was = self.vq.training
        self.vq.eval()
        try:
            return self.forward(z)[1]
        finally:
            self.vq.train(was)

    def lookup(self, idx: torch.Tensor) -> torch.Tensor:
        with torch.autocast(idx.device.type, enabled=False):
            if self.kind == "vq":
                return self.vq.get_output_from_indices(idx)  # (B, C, h, w)
            return self.vq.indices_to_codes(idx)  # (B, C, h, w)

    def is_initialised(self) -> bool:
        return self.kind != "vq" or bool(self.vq._codebook.initted)
