"""``ENTLConfig``: one small dataclass for every size of the model, with named presets.

The paper's model (``entl-100m``): 8 spatial + 7 temporal encoder layers, three 4-layer heads,
d = 512, 8 heads, MLP ×4, 256 image tokens from a 16384-code tokenizer: 98M parameters (the paper's 96M).
Image-token count and vocabulary normally come from the tokenizer the model is trained with
(``entl train --tokenizer``); a preset's values are what it assumes without one.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

from entl.errors import check_choice


@dataclass
class ENTLConfig:
    n_spatial: int = 8
    """encoder layers attending inside one frame"""
    n_temporal: int = 7
    """encoder layers attending across frames at the same slot (causal in time)"""
    n_head_layers: int = 4
    """transformer layers in each of the three heads (pose, action, frame)"""
    d_model: int = 512
    n_heads: int = 8
    mlp_ratio: int = 4
    image_tokens: int = 256
    """S: image tokens per frame (the tokenizer's grid h·w)"""
    vocab_size: int = 16384
    """image-token vocabulary (the tokenizer's codebook size)"""
    num_categories: int = 16
    """ObjectNav goal categories (the dataset's category list; unused ids are harmless)"""
    window: int = 50
    """frames per training window; RoPE time positions let inference run past it"""
    frame_features: int = 0
    """0: frames enter as VQ token embeddings; F > 0: as precomputed per-patch features (B,T,S,F)"""
    motion_encoder: int = 0
    """0: off; C > 0: a CNN of C channels reads each RGB pair (I_{t-1}, I_t) into the
    previous-action slot (:mod:`entl.model.motion`); the batch then carries ``rgb``"""
    pixel_encoder: int = 0
    """0: off; C > 0: a CNN of C channels reads each frame's RGB into its image-token slots, added
    to the token embeddings (:mod:`entl.model.pixels`: the objects the tokens erase); the batch
    then carries ``rgb``"""
    goal_history: bool = True
    """whether the goal slots attend to earlier frames' goals in the temporal layers. On, they
    carry a goal-conditioned memory (what the frames showed of the goal), and also the goal's
    history: hindsight relabelling changes a window's goal right after each stop state and gives
    an incidental ObjectNav stop its goal for that frame alone, so a changed goal marks a Stop,
    while an episode's goal never changes. Off, each frame's goal slots see only their own frame
    in time: no such cue, and no goal-conditioned memory (docs/experiments.md)."""
    dropout: float = 0.0
    rope_base: float = 10000.0
    tie_frame_embedding: bool = True
    """share the image-token embedding with the frame head's output layer (token inputs only)"""
    frame_loss_weight: float = 1.0
    pose_loss_weight: float = 1.0
    action_loss_weight: float = 1.0
    object_loss_weight: float = 0.0
    """an auxiliary loss (0 = off, no head): which object category frame t shows as a valid
    ObjectNav goal, or none (the data's ``visible``), read linearly from its image slots"""

    def __post_init__(self):
        if self.n_heads < 1 or self.d_model < 1:
            raise ValueError(f"d_model and n_heads must be ≥ 1, got d_model={self.d_model}, n_heads={self.n_heads}")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model={self.d_model} must be divisible by n_heads={self.n_heads}")
        if (self.d_model // self.n_heads) % 2:
            raise ValueError("head size d_model/n_heads must be even for rotary time positions")
        for name in ("n_spatial", "n_head_layers", "d_model", "image_tokens", "vocab_size",
                     "num_categories", "window"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        for name in ("motion_encoder", "pixel_encoder"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} is a channel count (0 = off), got {getattr(self, name)}")
        for name in ("frame_loss_weight", "pose_loss_weight", "action_loss_weight", "object_loss_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be ≥ 0 (0 switches that loss off)")

    @property
    def reads_rgb(self) -> bool:
        """Whether the model reads the frames' pixels besides their tokens (batches carry ``rgb``)."""
        return bool(self.motion_encoder or self.pixel_encoder)

    @property
    def head_dim(self) -> int:
        return self.d_model // self.n_heads

    @classmethod
    def preset(cls, name: str, **overrides) -> ENTLConfig:
        """A named preset (see ``PRESETS``) with fields replaced by ``overrides``."""
        check_choice("preset", name, PRESETS)
        fields = {f.name for f in dataclasses.fields(cls)}
        bad = set(overrides) - fields
        if bad:
            raise ValueError(f"unknown ENTLConfig field(s) {sorted(bad)}; valid: {sorted(fields)}")
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        for key, value in overrides.items():  # `--set d_model=abc` is refused here, not deep in the model
            kind = type(defaults[key])
            ok = isinstance(value, bool) if kind is bool else (
                isinstance(value, (int, float)) and not isinstance(value, bool) if kind is float else
                isinstance(value, kind) and not isinstance(value, bool))
            if not ok:
                what = {bool: "true or false", int: "a whole number", float: "a number"}.get(kind, "a string")
                raise ValueError(f"{key} takes {what} (e.g. --set {key}={json.dumps(defaults[key])}), got {value!r}")
        return cls(**{**PRESETS[name], **overrides})

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ENTLConfig:
        fields = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in fields})


# Small presets assume the default 64×64 tokenizer (4×4 tokens, 1024 codes); the large ones
# the paper's (16×16 tokens, 16384 codes). Training replaces both with the tokenizer's values.
PRESETS: dict[str, dict] = {
    # micro / tiny / small: three sizes a study trains on a 2-core CPU (about 0.3×, 1× and 3× the
    # tiny's training FLOPs per frame); 10m and larger are for GPUs
    "entl-micro": dict(n_spatial=2, n_temporal=2, n_head_layers=1, d_model=64, n_heads=2,
                       image_tokens=16, vocab_size=1024, window=16),
    "entl-tiny": dict(n_spatial=2, n_temporal=2, n_head_layers=1, d_model=128, n_heads=4,
                      image_tokens=16, vocab_size=1024, window=16),
    "entl-small": dict(n_spatial=3, n_temporal=3, n_head_layers=1, d_model=192, n_heads=6,
                       image_tokens=16, vocab_size=1024, window=16),
    "entl-10m": dict(n_spatial=4, n_temporal=3, n_head_layers=2, d_model=256, n_heads=4,
                     image_tokens=16, vocab_size=1024, window=32),
    "entl-50m": dict(n_spatial=6, n_temporal=5, n_head_layers=2, d_model=512, n_heads=8,
                     image_tokens=16, vocab_size=1024, window=50),
    "entl-100m": dict(n_spatial=8, n_temporal=7, n_head_layers=4, d_model=512, n_heads=8,
                      image_tokens=256, vocab_size=16384, window=50),
}


def tokenizer_overrides(path) -> dict:
    """``image_tokens`` and ``vocab_size`` of a trained tokenizer file (``entl.tokenizer``)."""
    from entl.tokenizer import Tokenizer  # built by the tokenizer stage; imported only when used

    cfg = Tokenizer.read_config(path)  # the config alone: building the quantizer takes a second
    return {"image_tokens": int(cfg.grid) ** 2, "vocab_size": int(cfg.vocab_size)}
