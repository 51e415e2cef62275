"""The behaviour-cloning baselines of DESIGN §8: ``il-lstm`` (the paper's "IL RGB") and a
``decision-transformer`` with one token per frame.

Both read what ENTL reads minus the pose: each frame's VQ image tokens (from the same
tokenized view), the goal tokens ``(task, a, b)`` of ``entl.model.tokens`` and the previous
action; both predict the action label of every step (HST labels when training with HST).

* :class:`FrameEncoder` turns a frame's S image tokens into one vector: token embeddings,
  flattened (S × token_dim, so where a token sits still matters), an MLP and a LayerNorm.
* :class:`ILLSTM`: per step [frame; goal; previous action] → MLP → LSTM → action logits.
* :class:`DecisionTransformer`: per step three tokens (goal g_t, frame f_t, action a_t) in a
  causal ``nn.TransformerEncoder``; a_t is read from f_t's output (which sees g_≤t, f_≤t,
  a_<t), and an extra L2 loss predicts the frame vector of t+1 (detached) from a_t's output,
  the action-conditioned counterpart of ENTL's frame head.

Batches are the dicts of ``entl.train.data.WindowDataset``: ``image`` (B,T,S), ``goal``
(B,T,3), ``action`` (B,T), ``prev_action`` (B,T), ``action_label`` (B,T); ``pose`` is ignored.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from entl.errors import EntlError, check_choice
from entl.model import tokens as tk
from entl.model.model import POSITION_PERIODS, BinEmbedding

KINDS = ("il-lstm", "decision-transformer")
NO_ACTION = tk.NUM_ACTIONS  # "no previous action" at an episode's first frame, and the DT's placeholder


@dataclass
class BaselineConfig:
    """Architecture of one baseline; ``n_layers`` 0 means the kind's default (LSTM 2, DT 4)."""

    kind: str
    vocab_size: int
    """image-token vocabulary (the tokenizer's)"""
    image_tokens: int
    """image tokens per frame (the tokenizer's grid h × w)"""
    num_categories: int
    """ObjectNav categories of the goal embedding"""
    window: int = 16
    """frames per training window; the DT's context (and time embedding) at inference"""
    token_dim: int = 32
    """width of one image-token embedding before flattening the frame"""
    d_model: int = 128
    n_layers: int = 0
    n_heads: int = 4
    """DT attention heads"""
    mlp_ratio: int = 4
    """DT feed-forward width / d_model"""
    dropout: float = 0.0
    next_frame_loss_weight: float = 1.0
    """DT: weight of the L2 loss on the next frame's embedding (0 = plain behaviour cloning)"""

    def __post_init__(self):
        check_choice("baseline kind", self.kind, KINDS)
        if self.n_layers == 0:
            self.n_layers = 2 if self.kind == "il-lstm" else 4
        if self.kind == "decision-transformer" and self.d_model % self.n_heads:
            raise ValueError(f"d_model {self.d_model} must be divisible by n_heads {self.n_heads}")
        if min(self.vocab_size, self.image_tokens, self.num_categories, self.window, self.d_model) < 1:
            raise ValueError(f"baseline sizes must be positive: {self.to_dict()}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> BaselineConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise EntlError(f"unknown baseline config fields {unknown}; the run was made by another entl version")
        return cls(**d)


def _init(m: nn.Module) -> None:
    if isinstance(m, (nn.Linear, nn.Embedding)):
        nn.init.normal_(m.weight, std=0.02)
        if getattr(m, "bias", None) is not None:
            nn.init.zeros_(m.bias)


class FrameEncoder(nn.Module):
    """Image tokens (..., S) → one frame vector (..., d_model).

    Keeps PyTorch's default initialisation (unit-variance embeddings, fan-in scaled linears):
    the small GPT-style init of the rest would shrink the MLP output below the LayerNorm's
    epsilon, so every frame would start as the same (zero) vector — and so would the DT's
    next-frame targets.
    """

    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        self.embed = nn.Embedding(cfg.vocab_size, cfg.token_dim)
        self.mlp = nn.Sequential(nn.Linear(cfg.image_tokens * cfg.token_dim, cfg.d_model), nn.GELU(),
                                 nn.Linear(cfg.d_model, cfg.d_model))
        self.norm = nn.LayerNorm(cfg.d_model)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.norm(self.mlp(self.embed(image).flatten(-2)))  # (..., S·token_dim) → (..., D)




class GoalEmbedding(nn.Module):
    """Goal tokens (..., 3) → (..., d_model), read as ENTL reads them: PointNav (x, y) bins of
    the offset, ObjectNav a category row, no goal the task row alone."""

    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        d = cfg.d_model
        self.num_categories = cfg.num_categories
        self.task = nn.Embedding(tk.NUM_TASKS, d)
        self.x = BinEmbedding(tk.POS_BINS, d, POSITION_PERIODS, center=tk.ORIGIN_BIN)
        self.y = BinEmbedding(tk.POS_BINS, d, POSITION_PERIODS, center=tk.ORIGIN_BIN)
        self.category = nn.Embedding(cfg.num_categories, d)

    def forward(self, goal: torch.Tensor) -> torch.Tensor:
        task, a, b = goal.unbind(-1)
        pn = (task == tk.TASK_POINTNAV)[..., None]
        on = (task == tk.TASK_OBJECTNAV)[..., None]
        # clamps keep the unused branch of each torch.where inside its table
        point = self.x(a.clamp(0, tk.POS_BINS - 1)) + self.y(b.clamp(0, tk.POS_BINS - 1))
        cat = self.category(a.clamp(0, self.num_categories - 1))
        zero = torch.zeros((), dtype=point.dtype, device=point.device)
        return self.task(task) + torch.where(pn, point, zero) + torch.where(on, cat, zero)


def _init_except_frame(model: nn.Module) -> None:
    """GPT-style small init everywhere but the frame encoder (see :class:`FrameEncoder`)."""
    for name, child in model.named_children():
        if name != "frame":
            child.apply(_init)


def action_losses(logits: torch.Tensor, batch: dict) -> dict:
    """Cross-entropy (fp32) of the action logits against the labels, and the label accuracy."""
    label = batch.get("action_label", batch["action"])
    lg = logits.float().flatten(0, 1)
    return {"action": F.cross_entropy(lg, label.flatten()),
            "action_acc": (lg.argmax(-1) == label.flatten()).float().mean()}


class ILLSTM(nn.Module):
    """Behaviour cloning with an LSTM: ``model(batch, state) -> (logits (B,T,7), state)``."""

    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        self.config = cfg
        d = cfg.d_model
        self.frame = FrameEncoder(cfg)
        self.goal = GoalEmbedding(cfg)
        self.prev_action = nn.Embedding(tk.NUM_ACTIONS + 1, d)
        self.inp = nn.Sequential(nn.Linear(3 * d, d), nn.GELU())
        self.lstm = nn.LSTM(d, d, num_layers=cfg.n_layers, batch_first=True,
                            dropout=cfg.dropout if cfg.n_layers > 1 else 0.0)
        self.head = nn.Linear(d, tk.NUM_ACTIONS)
        _init_except_frame(self)

    def forward(self, batch: dict, state=None):
        x = torch.cat([self.frame(batch["image"]), self.goal(batch["goal"]),
                       self.prev_action(batch["prev_action"])], -1)
        h, state = self.lstm(self.inp(x), state)
        return self.head(h), state

    def losses(self, batch: dict) -> dict:
        logits, _ = self(batch)
        out = action_losses(logits, batch)
        out["loss"] = out["action"]
        return out


class DecisionTransformer(nn.Module):
    """A causal transformer over (goal, frame, action) tokens per step.

    ``model(batch) -> {"action": (B,T,7), "next_frame": (B,T,D), "frame": (B,T,D)}``: action
    logits read at each frame token, the predicted embedding of frame t+1 read at each action
    token, and the frame vectors themselves (the next-frame targets). T ≤ ``window``.
    """

    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        self.config = cfg
        d = cfg.d_model
        self.frame = FrameEncoder(cfg)
        self.goal = GoalEmbedding(cfg)
        self.action = nn.Embedding(tk.NUM_ACTIONS + 1, d)  # + the placeholder of a step not yet acted
        self.time = nn.Embedding(cfg.window, d)  # position in the context, not in the episode
        self.kind_embed = nn.Parameter(torch.zeros(3, d))  # goal / frame / action token
        layer = nn.TransformerEncoderLayer(d, cfg.n_heads, cfg.mlp_ratio * d, cfg.dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.n_layers, enable_nested_tensor=False)
        self.ln_f = nn.LayerNorm(d)
        self.action_head = nn.Linear(d, tk.NUM_ACTIONS)
        self.next_frame_head = nn.Linear(d, d)
        _init_except_frame(self)
        nn.init.normal_(self.kind_embed, std=0.02)

    def forward(self, batch: dict) -> dict:
        image, goal, action = batch["image"], batch["goal"], batch["action"]
        B, T = action.shape
        if T > self.config.window:
            raise ValueError(f"{T} steps exceed the decision transformer's context of {self.config.window}")
        f = self.frame(image)
        t = self.time(torch.arange(T, device=image.device))
        toks = torch.stack([self.goal(goal), f, self.action(action)], 2) + self.kind_embed  # (B, T, 3, D)
        x = (toks + t[:, None]).flatten(1, 2)  # (B, 3T, D): g_0 f_0 a_0 g_1 f_1 a_1 ...
        mask = nn.Transformer.generate_square_subsequent_mask(3 * T, device=x.device, dtype=x.dtype)
        h = self.ln_f(self.encoder(x, mask=mask, is_causal=True)).view(B, T, 3, -1)
        return {"action": self.action_head(h[:, :, 1]), "next_frame": self.next_frame_head(h[:, :, 2]), "frame": f}

    def losses(self, batch: dict) -> dict:
        out = self(batch)
        losses = action_losses(out["action"], batch)
        if out["frame"].shape[1] > 1:
            target = out["frame"][:, 1:].detach().float()
            losses["next_frame"] = F.mse_loss(out["next_frame"][:, :-1].float(), target)
        else:  # one frame: nothing to predict
            losses["next_frame"] = out["next_frame"].sum().float() * 0
        losses["loss"] = losses["action"] + self.config.next_frame_loss_weight * losses["next_frame"]
        return losses


def build_model(cfg: BaselineConfig) -> nn.Module:
    return ILLSTM(cfg) if cfg.kind == "il-lstm" else DecisionTransformer(cfg)


def configure_optimizer(model: nn.Module, lr: float, weight_decay: float, betas=(0.9, 0.95)):
    """AdamW with decay on ≥2-D weights only (as ENTL's): norms, biases and positions undecayed."""
    named = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    no_decay = ("kind_embed",)  # a learned position: as ENTL's slot embedding, undecayed
    decay = [p for n, p in named if p.dim() >= 2 and not n.endswith(no_decay)]
    keep = [p for n, p in named if not (p.dim() >= 2 and not n.endswith(no_decay))]
    return torch.optim.AdamW([{"params": decay, "weight_decay": weight_decay},
                              {"params": keep, "weight_decay": 0.0}], lr=lr, betas=betas, fused=True)
