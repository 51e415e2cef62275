"""ENTL: a divided space-time transformer over frames of tokens, with pose, action and frame heads.

Frame t is a row of N = S + 8 + GOAL_LEN tokens (slots), in four groups:

    slot  0 .. S-1      image tokens I_t                         ┐ group C ("context")
    slot  S .. S+2      previous pose p_{t-1} (x, y, θ)          │  what the pose head reads
    slot  S+3           previous action a_{t-1}                  ┘
    slot  S+4 .. S+6    pose p_t (x, y, θ)                         group P
    slot  S+7 .. S+9    goal g_t (task, a, b)                      group G
    slot  S+10          action a_t                                 group A

Spatial layers attend inside one frame under a group mask (query → keys): C → C; P → C, P;
G → C, P, G; A → C, P, A. Temporal layers attend, per slot, to the same slot of frames ≤ t
(causal, rotary time positions); with ``goal_history`` off the goal slots attend to their own
frame only, so no earlier goal reaches the action head (a goal that changed marks a
hindsight-relabelled Stop; an episode's goal never changes). A slot therefore only ever carries
what its group may see:

    C at t: I_≤t, p_<t, a_<t        → pose head   (reads C)           predicts p_t
    G at t: I_≤t, p_≤t, a_<t, g_≤t  → action head (reads C, P, G)     predicts a_t (g_t alone
                                                                      without goal_history)
    A at t: I_≤t, p_≤t, a_≤t        → frame head  (reads C, P, A)     predicts I_{t+1}

The previous pose/action enter as context slots because in divided attention an image slot
at t+1 can only reach the same slot at t; without them the pose head could never use a_<t.
The task slot of G also carries a PointNav goal in the frame of p_t (:func:`ego_goal_features`)
or the ObjectNav category, and the x slot of P the motion from p_{t-1} to p_t
(:func:`motion_features`); each image slot of C says whether its token is the one of I_{t-1}
(a move blocked by a wall changes nothing); with ``motion_encoder`` the previous-action slot
also carries what the motion encoder reads of the RGB pair (I_{t-1}, I_t)
(:mod:`entl.model.motion`), and with ``pixel_encoder`` each image slot what a CNN reads of
I_t's pixels there (:mod:`entl.model.pixels`): fixed functions of inputs the heads that read
them may see. The pose head does not see the goal: under hindsight relabelling a PointNav
stop state's goal *is* its own position, which would leak p_t. Masked keys get softmax weight
exactly 0, so the separation is bit-exact (tests perturb every input at every step to prove it).

The encoder can run a frame at a time with a key/value cache of its temporal layers
(:meth:`ENTL.encode` with a :class:`KVCache`): spatial layers only look inside a frame, and
rotary positions keep cached keys valid when the cache slides past the trained window.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F
from einops import rearrange

from entl.model import tokens as tk
from entl.model.config import ENTLConfig


class Layout:
    """Slot indices of one frame's tokens, the spatial group mask, and each head's inputs."""

    def __init__(self, S: int):
        self.S = S
        self.prev_pose = S  # first of 3
        self.prev_action = S + 3
        self.pose = S + 4
        self.goal = S + 7
        self.action = S + 7 + tk.GOAL_LEN
        self.N = self.action + 1
        self.goal_slots = slice(self.goal, self.action)
        group = torch.zeros(self.N, dtype=torch.long)  # 0 C, 1 P, 2 G, 3 A
        group[self.pose:self.goal] = 1
        group[self.goal:self.action] = 2
        group[self.action] = 3
        allowed = torch.tensor([[1, 0, 0, 0],   # C → C
                                [1, 1, 0, 0],   # P → C, P
                                [1, 1, 1, 0],   # G → C, P, G
                                [1, 1, 0, 1]],  # A → C, P, A
                               dtype=torch.bool)
        self.spatial_mask = allowed[group[:, None], group[None, :]]  # (N, N) True = may attend
        # the heads read slots [0, pose) (C: the pose head) and [0, action) (C, P, G: the action head)
        self.frame_inputs = torch.cat([torch.arange(0, self.goal), torch.tensor([self.action])])  # C, P, A
        self.action_readout = self.goal  # the task slot, among the action head's inputs


@functools.lru_cache(maxsize=8)
def _rotary_freqs(half: int, base: float, device: torch.device) -> torch.Tensor:
    return base ** (-torch.arange(half, device=device, dtype=torch.float32) / half)


def rotary_angles(pos: torch.Tensor, half: int, base: float, dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """cos and sin (L, half) of the angles pos · base^(-i/half) (RoPE), in ``dtype``."""
    ang = pos.to(torch.float32)[:, None] * _rotary_freqs(half, base, pos.device)[None]
    return ang.cos().to(dtype), ang.sin().to(dtype)


def rotary(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate channel pairs of ``x`` (B', h, L, hd) by the angles of :func:`rotary_angles`."""
    half = x.shape[-1] // 2
    x1, x2 = x[..., :half], x[..., half:]
    return torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1)


@functools.lru_cache(maxsize=16)
def _causal_mask(L: int, device: torch.device) -> torch.Tensor:
    return torch.ones(L, L, dtype=torch.bool, device=device).tril()


def _attention_matmuls(q, k, v, mask, causal: bool, dropout: float) -> torch.Tensor:
    """softmax(q kᵀ / √hd) v as two matmuls, for training on CPU: at frame and window lengths it
    runs forward + backward about twice as fast as the math SDPA kernel (which copies and
    scales q and k) and several times faster than the flash kernel (`entl bench train`).
    Masked keys get weight exactly 0, as in SDPA."""
    s = torch.matmul(q, k.transpose(-1, -2)) * q.shape[-1] ** -0.5
    if causal:
        mask = _causal_mask(q.shape[-2], q.device)
    if mask is not None:
        s = s.masked_fill(~mask, float("-inf"))
    w = torch.softmax(s, -1, dtype=torch.float32).to(v.dtype)
    if dropout:
        w = F.dropout(w, dropout)
    return torch.matmul(w, v)


class Attention(nn.Module):
    """Multi-head self-attention over (B', L, D) sequences (see :meth:`mix` for the kernels)."""

    def __init__(self, cfg: ENTLConfig, *, zero_init_out: bool = False):
        super().__init__()
        self.n_heads = cfg.n_heads
        self.qkv = nn.Linear(cfg.d_model, 3 * cfg.d_model)
        self.proj = nn.Linear(cfg.d_model, cfg.d_model)
        self.zero_init_out = zero_init_out  # temporal layers start as identity: a per-frame model
        self.dropout = cfg.dropout

    def qkv_heads(self, x: torch.Tensor):
        """(B', L, D) → q, k, v each (B', h, L, hd)."""
        b, n, _ = x.shape  # a view, not einops: this runs tens of times per streaming step
        q, k, v = self.qkv(x).view(b, n, 3, self.n_heads, -1).permute(2, 0, 3, 1, 4).unbind(0)
        return q, k, v

    def attend(self, q, k, v, *, mask=None, causal=False) -> torch.Tensor:
        """q (B', h, Lq, hd), k/v (B', h, Lk, hd) → (B', Lq, D) after the output projection."""
        return self.proj(self.mix(q, k, v, mask=mask, causal=causal))

    def mix(self, q, k, v, *, mask=None, causal=False) -> torch.Tensor:
        """The attention-weighted values, heads concatenated: (B', Lq, D), before the output projection."""
        p = self.dropout if self.training else 0.0
        if q.device.type == "cpu" and torch.is_grad_enabled():
            y = _attention_matmuls(q, k, v, mask, causal, p)
        else:  # inference (a streaming step's few tokens) and GPUs: PyTorch's fused kernels
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal, dropout_p=p)
        return y.transpose(1, 2).flatten(2)  # (B', Lq, h·hd)

    def forward(self, x, *, mask=None) -> torch.Tensor:
        q, k, v = self.qkv_heads(x)
        return self.attend(q, k, v, mask=mask)


class TemporalAttention(Attention):
    """Causal attention across time with rotary positions; keys/values can come from a cache.

    ``qkv_heads(x, pos)`` gives the rotated q, k, v of new frames at absolute times ``pos`` —
    all a streaming step needs to append to a cache.
    """

    def __init__(self, cfg: ENTLConfig):
        super().__init__(cfg, zero_init_out=True)
        self.rope_base = cfg.rope_base

    def qkv_heads(self, x, pos=None):
        q, k, v = super().qkv_heads(x)
        cos, sin = rotary_angles(pos, q.shape[-1] // 2, self.rope_base, q.dtype)
        return rotary(q, cos, sin), rotary(k, cos, sin), v

    def forward(self, x, *, pos, past=None, max_context=None):
        """x (B', L, D) new frames at times ``pos`` (L,); ``past`` = cached (k, v) of earlier frames.

        Frame i sees the frames ≤ i, at most ``max_context`` of them (itself included) when
        given — a sliding window that a trimmed cache reproduces exactly.
        Returns (output (B', L, D), (k, v) of past + new frames).
        """
        q, k, v = self.qkv_heads(x, pos)
        if past is not None:
            k = torch.cat([past[0], k], dim=2)
            v = torch.cat([past[1], v], dim=2)
        L, P = q.shape[2], k.shape[2] - q.shape[2]
        if past is None and (max_context is None or max_context >= L):
            return self.attend(q, k, v, causal=True), (k, v)
        # query i is frame P+i of the keys: it sees keys j with P+i-max_context < j ≤ P+i
        i = torch.arange(L, device=x.device)[:, None] + P
        j = torch.arange(P + L, device=x.device)[None, :]
        mask = j <= i
        if max_context is not None:
            mask &= j > i - max_context
        return self.attend(q, k, v, mask=None if bool(mask.all()) else mask), (k, v)


class MLP(nn.Module):
    def __init__(self, cfg: ENTLConfig):
        super().__init__()
        self.fc = nn.Linear(cfg.d_model, cfg.mlp_ratio * cfg.d_model)
        self.proj = nn.Linear(cfg.mlp_ratio * cfg.d_model, cfg.d_model)
        self.drop = nn.Dropout(cfg.dropout) if cfg.dropout else nn.Identity()

    def forward(self, x):
        return self.drop(self.proj(F.gelu(self.fc(x))))


class Block(nn.Module):
    """Pre-LayerNorm transformer block over (B', L, D); temporal blocks use TemporalAttention."""

    def __init__(self, cfg: ENTLConfig, *, temporal: bool = False):
        super().__init__()
        self.temporal = temporal
        self.ln1 = nn.LayerNorm(cfg.d_model)
        self.attn = TemporalAttention(cfg) if temporal else Attention(cfg)
        self.ln2 = nn.LayerNorm(cfg.d_model)
        self.mlp = MLP(cfg)

    def forward(self, x, *, mask=None, rows: slice | None = None):
        """``rows``: compute only these output positions; every position still serves as a key."""
        if rows is None:
            x = x + self.attn(self.ln1(x), mask=mask)
        else:
            q, k, v = self.attn.qkv_heads(self.ln1(x))
            x = x[:, rows] + self.attn.attend(q[:, :, rows], k, v, mask=None if mask is None else mask[rows])
        return x + self.mlp(self.ln2(x))

    def forward_temporal(self, x, *, pos, past=None, max_context=None):
        a, kv = self.attn(self.ln1(x), pos=pos, past=past, max_context=max_context)
        x = x + a
        return x + self.mlp(self.ln2(x)), kv

    def forward_own_frame(self, x):
        """The temporal block for slots that attend to their own frame only: attention over a
        single key gives it weight exactly 1, so the output is the projected value (no rotation,
        no other frame, bit-exact; attention dropout, which would drop that one weight, is not applied)."""
        d = x.shape[-1]
        v = F.linear(self.ln1(x), self.attn.qkv.weight[2 * d:], self.attn.qkv.bias[2 * d:])
        x = x + self.attn.proj(v)
        return x + self.mlp(self.ln2(x))


@dataclass
class KVCache:
    """Keys/values of every temporal layer for the frames encoded so far (streaming inference).

    ``kv[i]`` holds layer i's (k, v), each (B·N, h, frames, hd) (without ``goal_history``,
    B·(N − GOAL_LEN): the goal slots keep none). ``next_pos`` is the absolute
    time index the next frame gets. :meth:`trim` keeps the last frames only (a sliding window);
    rotary positions make the kept keys stay valid.
    """

    kv: list = field(default_factory=list)
    next_pos: int = 0

    @property
    def frames(self) -> int:
        return 0 if not self.kv else self.kv[0][0].shape[2]

    def trim(self, max_frames: int) -> None:
        self.kv = [(k[:, :, max(0, k.shape[2] - max_frames):], v[:, :, max(0, v.shape[2] - max_frames):])
                   for k, v in self.kv]


class Head(nn.Module):
    """An unmasked transformer over one frame's selected encoder outputs (B·T, n, D)."""

    def __init__(self, cfg: ENTLConfig):
        super().__init__()
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.n_head_layers))
        self.ln_f = nn.LayerNorm(cfg.d_model)

    def forward(self, x, rows: slice | None = None):
        """(B·T, n, D) → (B·T, n, D), or only the positions ``rows`` that are read out: the last
        layer then computes just those (the pose head reads 3 of S + 4, the action head 1)."""
        for b in self.blocks[:-1]:
            x = b(x)
        return self.ln_f(self.blocks[-1](x, rows=rows))


@dataclass
class ENTLOutput:
    loss: torch.Tensor | None
    """weighted sum of the per-head losses (None when the batch has no labels)"""
    losses: dict
    """cross-entropy per head: "pose", "action", "frame", and "object" where that head is on (unweighted)"""
    logits: dict
    """"pose" (B,T,3,POS_BINS) (θ beyond HEADING_BINS is -inf), "action" (B,T,7),
    "frame" (B,T,S,vocab): frame[:, t] predicts image[:, t+1]"""


NO_TOKEN = -1  # ``prev_image`` of a frame with no previous frame: equal to no token

# Periods (in bins) of the sin/cos features of pose and goal bins: 0.4 m to 200 m for x and y,
# the first four harmonics of a turn for θ.
POSITION_PERIODS = tuple(4.0 * 500.0 ** (i / 15) for i in range(16))
HEADING_PERIODS = tuple(tk.HEADING_BINS / k for k in (1, 2, 3, 4))
EGO_PERIODS = tuple(0.4 * 50.0 ** (i / 7) for i in range(8))  # metres: 0.4 m .. 20 m


def object_labels(visible: torch.Tensor) -> torch.Tensor:
    """(…, C) valid-goal flags → the object head's class: the one category in view, C for none,
    -100 (ignored) where several are (one frame in ten thousand of tours)."""
    visible = visible > 0.5
    n = visible.sum(-1)
    C = visible.shape[-1]
    return torch.where(n == 0, C, torch.where(n == 1, visible.float().argmax(-1), -100))


def ego_goal_features(pose: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """A PointNav goal in the frame of pose p_t: sin/cos features of its forward and left
    offsets, its distance and bearing (B, T, F); zeros for other goals.

    Goal and pose tokens are both relative to the sequence's first frame, so the action head
    would have to learn a subtraction and a rotation by θ_t from few examples. Computing the
    offset in the agent's frame (what a GPS+compass sensor would give, here from the agent's own
    pose input) is a fixed function of p_t and g_t, both of which the action head may see.
    """
    d = (goal[..., 1:3] - pose[..., :2]).float() * tk.POS_BIN_M  # (B, T, 2) metres, first frame axes
    th = pose[..., 2].float() * math.radians(tk.HEADING_BIN_DEG)
    c, s = th.cos(), th.sin()
    fwd, left = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
    r, bearing = torch.hypot(fwd, left), torch.atan2(left, fwd)
    freq = 2 * math.pi / torch.tensor(EGO_PERIODS, device=pose.device)
    ang = torch.stack([fwd, left], -1)[..., None] * freq  # (B, T, 2, P)
    feat = torch.cat([ang.sin().flatten(-2), ang.cos().flatten(-2),
                      torch.stack([bearing.sin(), bearing.cos(), torch.log1p(r), (r <= 0.2).float(),
                                   (r <= 0.5).float()], -1)], -1)
    return feat * (goal[..., :1] == tk.TASK_POINTNAV)


def motion_features(prev_pose: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """The motion from p_{t-1} to p_t in the frame of p_{t-1}: forward and left offsets (in
    steps of 0.25 m), sin/cos of the turn, and whether the agent stayed put (B, T, 5); zeros
    where there is no previous pose.

    A MoveAhead into an obstacle leaves the pose unchanged, and the expert then turns. Seeing
    that in the pose tokens needs two bins of two slots compared; a policy that misses it
    pushes against the wall for good. Both poses are inputs the action head may see.
    """
    d = (pose[..., :2] - prev_pose[..., :2]).float() * tk.POS_BIN_M
    th = prev_pose[..., 2].float() * math.radians(tk.HEADING_BIN_DEG)
    c, s = th.cos(), th.sin()
    fwd, left = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
    turn = (pose[..., 2] - prev_pose[..., 2]).float() * math.radians(tk.HEADING_BIN_DEG)
    stayed = ((fwd.abs() + left.abs() < 0.05) & (turn == 0)).float()
    feat = torch.stack([fwd / 0.25, left / 0.25, turn.sin(), turn.cos() - 1, stayed], -1)
    return feat * (prev_pose[..., :1] != tk.POS_BINS)


class BinEmbedding(nn.Module):
    """Embedding of an ordinal bin: a learned row per bin plus a linear map of sin/cos features
    of the bin's value. The rows alone know nothing of order, and with 2000 position bins most
    are rarely seen; the features make nearby bins alike and offsets (goal − pose, a turn) a
    smooth function the spatial layers can compute. Bin ``bins`` is the "none" row, no features.
    """

    def __init__(self, bins: int, d: int, periods: tuple[float, ...], center: int = 0):
        super().__init__()
        self.bins, self.center = bins, center
        self.table = nn.Embedding(bins + 1, d)
        self.register_buffer("freq", 2 * math.pi / torch.tensor(periods), persistent=False)
        self.proj = nn.Linear(2 * len(periods), d, bias=False)

    def forward(self, b: torch.Tensor) -> torch.Tensor:
        ang = (b - self.center).to(self.freq.dtype)[..., None] * self.freq
        feat = torch.cat([ang.sin(), ang.cos()], -1) * (b != self.bins)[..., None]
        return self.table(b) + self.proj(feat)


class ENTL(nn.Module):
    """The ENTL model. ``model(batch) -> ENTLOutput``; see the module docstring for the layout.

    Batch (integer tensors unless noted): ``image`` (B,T,S) VQ tokens; ``pose`` (B,T,3) pose
    tokens relative to an origin frame at or before the window's first (training draws it from
    the episode's frames up to there, ``entl.train.data``; the agent uses the episode start);
    ``action`` (B,T) the action taken after frame t; ``goal`` (B,T,GOAL_LEN); optional
    ``action_label`` (B,T) (HST targets; default ``action``); ``features`` (B,T,S,F) float when
    ``config.frame_features`` > 0; optional ``prev_pose`` (B,T,3) / ``prev_action`` (B,T) /
    ``prev_image`` (B,T,S) to override the one-step shift (a window's first frame, streaming;
    ``NO_TOKEN`` where there is none). With ``config.motion_encoder``: ``rgb`` (B,T,H,W,3) uint8
    frames, and optionally ``prev_rgb`` (the same shift; ignored where ``prev_action`` says
    there is no previous frame). With ``config.pixel_encoder``: ``rgb``.
    """

    def __init__(self, config: ENTLConfig):
        super().__init__()
        self.config = cfg = config
        self.layout = Layout(cfg.image_tokens)
        d = cfg.d_model
        if cfg.frame_features:
            self.frame_proj = nn.Linear(cfg.frame_features, d)
        else:
            self.image_embed = nn.Embedding(cfg.vocab_size, d)
            self.same_token = nn.Parameter(torch.zeros(d))  # added to an image token equal to I_{t-1}'s
        # one extra row per table: "no previous pose/action" at the first frame
        self.pose_x = BinEmbedding(tk.POS_BINS, d, POSITION_PERIODS, center=tk.ORIGIN_BIN)
        self.pose_y = BinEmbedding(tk.POS_BINS, d, POSITION_PERIODS, center=tk.ORIGIN_BIN)
        self.pose_theta = BinEmbedding(tk.HEADING_BINS, d, HEADING_PERIODS)
        self.action_embed = nn.Embedding(tk.NUM_ACTIONS + 1, d)
        self.task_embed = nn.Embedding(tk.NUM_TASKS, d)
        self.category_embed = nn.Embedding(cfg.num_categories, d)
        # the ObjectNav category also in the task slot, the action head's readout: its first spatial
        # layer can then look for the category in the image slots, instead of first fetching it
        self.task_category = nn.Embedding(cfg.num_categories, d)
        self.goal_pad = nn.Parameter(torch.zeros(d))
        self.ego_goal = nn.Linear(2 * len(EGO_PERIODS) * 2 + 5, d, bias=False)
        self.ego_motion = nn.Linear(5, d, bias=False)
        if cfg.motion_encoder:
            from entl.model.motion import MotionEncoder

            self.motion_encoder = MotionEncoder(cfg.motion_encoder, d)
        if cfg.pixel_encoder:
            from entl.model.pixels import PixelEncoder

            self.pixel_encoder = PixelEncoder(cfg.pixel_encoder, d, cfg.image_tokens)
        self.slot_embed = nn.Parameter(torch.zeros(self.layout.N, d))
        self.encoder = nn.ModuleList()
        for i in range(max(cfg.n_spatial, cfg.n_temporal)):  # S T S T ... alternating
            if i < cfg.n_spatial:
                self.encoder.append(Block(cfg))
            if i < cfg.n_temporal:
                self.encoder.append(Block(cfg, temporal=True))
        self.ln_enc = nn.LayerNorm(d)
        self.pose_head, self.action_head, self.frame_head = Head(cfg), Head(cfg), Head(cfg)
        self.pose_out = nn.ModuleList([nn.Linear(d, tk.POS_BINS), nn.Linear(d, tk.POS_BINS),
                                       nn.Linear(d, tk.HEADING_BINS)])
        self.action_out = nn.Linear(d, tk.NUM_ACTIONS)
        if cfg.object_loss_weight:
            # dense supervision for the image slots: at 4x4 tokens, a Stop label every dozen
            # ObjectNav frames was too little to learn what object is in view
            self.object_out = nn.Linear(d, cfg.num_categories + 1)  # the categories and "none"
        self.tied = cfg.tie_frame_embedding and not cfg.frame_features
        if self.tied:
            self.frame_bias = nn.Parameter(torch.zeros(cfg.vocab_size))
        else:
            self.frame_out = nn.Linear(d, cfg.vocab_size)
        self.register_buffer("spatial_mask", self.layout.spatial_mask, persistent=False)
        self.register_buffer("frame_inputs", self.layout.frame_inputs, persistent=False)
        self.apply(self._init)
        for m in self.modules():
            if isinstance(m, Attention) and m.zero_init_out:
                nn.init.zeros_(m.proj.weight)
        nn.init.normal_(self.slot_embed, std=0.02)

    @staticmethod
    def _init(m):
        if isinstance(m, (nn.Linear, nn.Embedding)):
            nn.init.normal_(m.weight, std=0.02)
            if getattr(m, "bias", None) is not None:
                nn.init.zeros_(m.bias)

    def load_weights(self, state: dict) -> None:
        """``load_state_dict``, also for checkpoints from before the motion, same-token and
        task-slot category features: those are zero for them, which is the model they were trained as."""
        added = {"ego_motion.weight": self.ego_motion.weight, "same_token": getattr(self, "same_token", None),
                 "task_category.weight": self.task_category.weight}
        missing, unexpected = self.load_state_dict(state, strict=False)
        if unexpected or set(missing) - set(added):
            self.load_state_dict(state)  # raises, naming what does not match
        with torch.no_grad():
            for k in missing:
                added[k].zero_()

    # ---- inputs ---------------------------------------------------------------------------

    def _pose_embed(self, p):  # (B, T, 3) → (B, T, 3, D)
        return torch.stack([self.pose_x(p[..., 0]), self.pose_y(p[..., 1]), self.pose_theta(p[..., 2])], -2)

    def check_goal(self, goal: torch.Tensor) -> None:
        """Refuse an ObjectNav goal category the model has no embedding for (``embed_goal`` clamps
        the ids, so category C and above would read as category C-1). Inference-time goals only:
        training's categories come from the data the model was sized on."""
        on = goal[..., 0] == tk.TASK_OBJECTNAV
        if on.any() and int(goal[..., 1][on].max()) >= self.config.num_categories:
            raise ValueError(f"ObjectNav goal category {int(goal[..., 1][on].max())} is out of range: the model "
                             f"knows {self.config.num_categories} categories (0-{self.config.num_categories - 1}); give a goal "
                             "among them, or train on data whose houses hold that category")

    def embed_goal(self, g):  # (B, T, 3) → (B, T, 3, D)
        task, a, b = g.unbind(-1)
        pn = (task == tk.TASK_POINTNAV)[..., None]
        on = (task == tk.TASK_OBJECTNAV)[..., None]
        pad = self.goal_pad.expand(*task.shape, -1)
        g1 = torch.where(pn, self.pose_x(a.clamp(0, tk.POS_BINS - 1)),
                         torch.where(on, self.category_embed(a.clamp(0, self.config.num_categories - 1)), pad))
        g2 = torch.where(pn, self.pose_y(b.clamp(0, tk.POS_BINS - 1)), pad)
        category = torch.where(on, self.task_category(a.clamp(0, self.config.num_categories - 1)), 0)
        return torch.stack([self.task_embed(task) + category, g1, g2], -2)

    def _goal_slots(self, pose, goal, goal_embedding=None):  # task slot: also the goal in p_t's frame
        g = self.embed_goal(goal) if goal_embedding is None else goal_embedding
        return torch.cat([g[..., :1, :] + self.ego_goal(ego_goal_features(pose, goal))[..., None, :], g[..., 1:, :]], -2)

    def embed(self, batch: dict) -> torch.Tensor:
        """Batch → frame tokens (B, T, N, D), in the slot order of :class:`Layout`."""
        pose, action = batch["pose"], batch["action"]
        B, T = action.shape
        prev_pose = batch.get("prev_pose")
        if prev_pose is None:
            start = torch.tensor([tk.POS_BINS, tk.POS_BINS, tk.HEADING_BINS], device=pose.device)
            prev_pose = torch.cat([start.expand(B, 1, 3), pose[:, :-1]], 1)
        prev_action = batch.get("prev_action")
        if prev_action is None:
            prev_action = torch.cat([torch.full_like(action[:, :1], tk.NUM_ACTIONS), action[:, :-1]], 1)
        prev_image = batch.get("prev_image")
        if prev_image is None and "image" in batch:
            prev_image = torch.cat([torch.full_like(batch["image"][:, :1], NO_TOKEN), batch["image"][:, :-1]], 1)
        return torch.cat([self.embed_context(batch, prev_pose, prev_action, prev_image),
                          self.embed_pose_goal(pose, batch["goal"], prev_pose), self.embed_action(action)], dim=2)

    # One method per slot group, so a streaming step can embed a group as soon as its inputs are known.
    def embed_context(self, batch: dict, prev_pose, prev_action, prev_image=None) -> torch.Tensor:
        """Group C: image tokens (``batch["image"]`` or ``batch["features"]``), p_{t-1}, a_{t-1} → (B, T, S+4, D).
        ``prev_image``: I_{t-1}'s tokens (``NO_TOKEN`` where there is none), to mark tokens that stayed."""
        if self.config.frame_features:
            img = self.frame_proj(batch["features"])
        else:
            img = self.image_embed(batch["image"])
            if prev_image is not None:
                img = img + (batch["image"] == prev_image)[..., None] * self.same_token
        if self.config.pixel_encoder:
            img = img + self.pixel_encoder(self._rgb(batch)).to(img.dtype)
        act = self.action_embed(prev_action)
        if self.config.motion_encoder:
            act = act + self.motion_encoder(*self._rgb_pair(batch), prev_action).to(act.dtype)
        x = torch.cat([img.to(self.slot_embed.dtype), self._pose_embed(prev_pose), act[:, :, None]], dim=2)
        return x + self.slot_embed[:self.layout.pose]

    @staticmethod
    def _rgb(batch: dict) -> torch.Tensor:
        rgb = batch.get("rgb")
        if rgb is None:
            raise ValueError("this model reads RGB frames (motion_encoder or pixel_encoder > 0): "
                             "give the batch `rgb` (B,T,H,W,3) uint8")
        return rgb

    @classmethod
    def _rgb_pair(cls, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """(I_t, I_{t-1}) RGB of every frame; I_{t-1} by default the one-step shift (zeros first)."""
        rgb = cls._rgb(batch)
        prev = batch.get("prev_rgb")
        if prev is None:
            prev = torch.cat([torch.zeros_like(rgb[:, :1]), rgb[:, :-1]], 1)
        return rgb, prev

    def embed_pose_goal(self, pose, goal, prev_pose, goal_embedding=None) -> torch.Tensor:
        """Groups P and G: p_t (with the motion from ``prev_pose``) and the goal → (B, T, 6, D).
        ``goal_embedding``: ``embed_goal(goal)`` if already computed (a streaming episode's goal
        does not change)."""
        p = self._pose_embed(pose)
        motion = self.ego_motion(motion_features(prev_pose, pose))[..., None, :]
        p = torch.cat([p[..., :1, :] + motion, p[..., 1:, :]], -2)
        x = torch.cat([p, self._goal_slots(pose, goal, goal_embedding)], dim=2)
        return x + self.slot_embed[self.layout.pose:self.layout.action]

    def embed_action(self, action) -> torch.Tensor:
        """Group A: a_t → (B, T, 1, D)."""
        return self.action_embed(action)[:, :, None] + self.slot_embed[self.layout.action:]

    # ---- encoder --------------------------------------------------------------------------

    def encode(self, x: torch.Tensor, cache: KVCache | None = None, *, max_context: int | None = None) -> torch.Tensor:
        """Frame tokens (B, T, N, D) → encoder outputs (B, T, N, D).

        Without ``cache`` the T frames are a whole sequence starting at time 0. With one, they
        follow the cached frames: their keys/values are appended and ``cache.next_pos``
        advances. To evaluate a frame without keeping it (e.g. before its action is known),
        encode it against a copy: ``model.encode(x, KVCache(list(c.kv), c.next_pos))``.

        ``max_context``: each frame's temporal layers see at most this many frames (itself
        included). With a cache, only the frames a later frame can still see are kept, so
        per-frame cost stays flat, and streaming equals ``encode(whole_history, max_context=W)``.
        Training windows no longer than ``max_context`` are unaffected by it.
        """
        B, T, N, D = x.shape
        start = cache.next_pos if cache is not None else 0
        pos = torch.arange(start, start + T, device=x.device)
        g = self.layout.goal_slots
        own = not self.config.goal_history  # the goal slots see only their frame (the cache holds the others)
        new_kv, li = [], 0
        for block in self.encoder:
            if block.temporal:
                xt = torch.cat([x[:, :, :g.start], x[:, :, g.stop:]], 2) if own else x
                h = rearrange(xt, "b t n d -> (b n) t d")
                past = cache.kv[li] if cache is not None and cache.kv else None
                h, kv = block.forward_temporal(h, pos=pos, past=past, max_context=max_context)
                new_kv.append(kv)
                li += 1
                h = rearrange(h, "(b n) t d -> b t n d", b=B)
                x = torch.cat([h[:, :, :g.start], block.forward_own_frame(x[:, :, g]), h[:, :, g.start:]], 2) if own else h
            else:
                x = block(x.reshape(B * T, N, D), mask=self.spatial_mask).view(B, T, N, D)
        if cache is not None:
            cache.kv, cache.next_pos = new_kv, start + T
            if max_context is not None:
                cache.trim(max_context - 1)  # the next frame sees these plus itself
        return self.ln_enc(x)

    # ---- heads ----------------------------------------------------------------------------

    def heads(self, h: torch.Tensor, which=("pose", "action", "frame")) -> dict:
        """Encoder outputs (B, T, N, D) → logits of the heads in ``which`` (default: all three)."""
        L = self.layout
        out = {}
        if "pose" in which:
            out["pose"] = self.pose_logits(h[:, :, :L.pose])
        if "action" in which:
            out["action"] = self.action_logits(h[:, :, :L.action])
        if "frame" in which:
            out["frame"] = self.frame_logits(h.index_select(2, self.frame_inputs))
        return out

    # One method per head, each given exactly the slots it reads (a streaming step has no others).
    def pose_logits(self, hc: torch.Tensor) -> torch.Tensor:
        """Group C outputs (B, T, S+4, D) → pose logits (B, T, 3, POS_BINS), θ beyond HEADING_BINS -inf."""
        L = self.layout
        B, T, n, D = hc.shape
        # p_t is read out of the p_{t-1} slots
        r = self.pose_head(hc.reshape(B * T, n, D), rows=slice(L.prev_pose, L.prev_pose + 3))
        px, py, pt = (o(r[:, i]) for i, o in enumerate(self.pose_out))
        pt = F.pad(pt, (0, tk.POS_BINS - tk.HEADING_BINS), value=float("-inf"))
        return torch.stack([px, py, pt], 1).view(B, T, 3, tk.POS_BINS)

    def action_logits(self, hcpg: torch.Tensor) -> torch.Tensor:
        """Groups C, P, G outputs (B, T, S+10, D) → action logits (B, T, 7)."""
        B, T, n, D = hcpg.shape
        r = self.layout.action_readout
        ha = self.action_head(hcpg.reshape(B * T, n, D), rows=slice(r, r + 1))
        return self.action_out(ha[:, 0]).view(B, T, tk.NUM_ACTIONS)

    def frame_logits(self, hcpa: torch.Tensor) -> torch.Tensor:
        """Groups C, P, A outputs (B, T, S+8, D) → logits (B, T, S, vocab) of the next frame's tokens."""
        B, T, n, D = hcpa.shape
        hf = self.frame_head(hcpa.reshape(B * T, n, D), rows=slice(0, self.layout.S))
        frame = F.linear(hf, self.image_embed.weight, self.frame_bias) if self.tied else self.frame_out(hf)
        return frame.view(B, T, self.layout.S, self.config.vocab_size)

    @torch.no_grad()
    def step(self, frame: dict, cache: KVCache, *, commit: bool = True, max_context: int | None = None,
             which=("pose", "action", "frame")) -> dict:
        """Streaming inference: logits of new frame(s) ``frame`` (B, 1, ...) after the cached ones.

        ``frame`` holds ``image`` (or ``features``), ``pose``, ``action``, ``goal`` of the new
        frame and, after the first frame, ``prev_pose``/``prev_action``/``prev_image`` (the
        previous frame's); a model that reads pixels also ``rgb`` (and after the first frame
        ``prev_rgb``).
        Only the new frame is encoded. The masks make a step usable before its pose and action
        are known: pose logits never depend on ``pose``/``action``/``goal`` of the same frame,
        action logits not on its ``action`` — so an agent calls ``step(..., commit=False)``
        with placeholders for the pose, again with the predicted pose for the action, and
        ``commit=True`` once the action is chosen (appending the frame to ``cache``).
        ``max_context`` slides the temporal context (see :meth:`encode`).
        """
        if cache.next_pos:  # not the first frame (a trimmed cache may hold none)
            need = {"prev_pose", "prev_action", "prev_image"} | ({"prev_rgb"} if self.config.motion_encoder else set())
            if missing := sorted(need - set(frame)):
                raise ValueError(f"after the first frame, step() needs {', '.join(missing)} of the previous frame")
        self.check_goal(frame["goal"])
        c = cache if commit else KVCache(list(cache.kv), cache.next_pos)
        return self.heads(self.encode(self.embed(frame), c, max_context=max_context), which)

    def forward(self, batch: dict, *, compute_loss: bool = True) -> ENTLOutput:
        h = self.encode(self.embed(batch))
        logits = self.heads(h)
        if self.config.object_loss_weight:
            logits["object"] = self.object_logits(h[:, :, :self.layout.S])
        if not compute_loss:
            return ENTLOutput(None, {}, logits)
        losses = self.losses(logits, batch)
        c = self.config
        loss = (c.pose_loss_weight * losses["pose"] + c.action_loss_weight * losses["action"]
                + c.frame_loss_weight * losses["frame"])
        if "object" in losses:
            loss = loss + c.object_loss_weight * losses["object"]
        return ENTLOutput(loss, losses, logits)

    def object_logits(self, hi: torch.Tensor) -> torch.Tensor:
        """Image-slot outputs (B, T, S, D) → (B, T, categories + 1) logits of which category is in
        view as a valid ObjectNav goal, the last "none" (the auxiliary head of ``object_loss_weight``)."""
        return self.object_out(hi.mean(2))

    @staticmethod
    def losses(logits: dict, batch: dict) -> dict:
        """Cross-entropy per head (fp32): pose (mean of x, y, θ), action, frame (t < T-1), and
        with object logits the category in view (:func:`object_labels`)."""
        pose = batch["pose"]
        pl = logits["pose"].float()
        lp = (F.cross_entropy(pl[:, :, 0].flatten(0, 1), pose[..., 0].flatten())
              + F.cross_entropy(pl[:, :, 1].flatten(0, 1), pose[..., 1].flatten())
              + F.cross_entropy(pl[:, :, 2, :tk.HEADING_BINS].flatten(0, 1), pose[..., 2].flatten())) / 3
        label = batch.get("action_label", batch["action"])
        la = F.cross_entropy(logits["action"].float().flatten(0, 1), label.flatten())
        fl = logits["frame"][:, :-1]
        if fl.shape[1]:
            lf = F.cross_entropy(fl.float().flatten(0, 2), batch["image"][:, 1:].flatten())
        else:
            lf = logits["frame"].sum().float() * 0  # one frame: nothing to predict
        out = {"pose": lp, "action": la, "frame": lf}
        if "object" in logits:
            if "visible" not in batch:
                raise ValueError("object_loss_weight > 0: give the batch `visible` (B,T,categories), "
                                 "the categories in view as valid ObjectNav goals")
            target = object_labels(batch["visible"]).flatten()
            out["object"] = F.cross_entropy(logits["object"].float().flatten(0, 1), target, ignore_index=-100)
        return out

    # ---- bookkeeping ----------------------------------------------------------------------

    def param_counts(self) -> dict:
        """Parameters per part (the tied frame output is counted once, under embeddings)."""
        parts = {"embeddings": [], "encoder": [self.encoder, self.ln_enc], "pose_head": [self.pose_head, self.pose_out],
                 "action_head": [self.action_head, self.action_out],
                 "frame_head": [self.frame_head] + ([] if self.tied else [self.frame_out])}
        for name in ("motion_encoder", "pixel_encoder"):
            if getattr(self.config, name):
                parts[name] = [getattr(self, name)]
        if self.config.object_loss_weight:
            parts["object_head"] = [self.object_out]
        counted = {id(p) for mods in parts.values() for m in mods for p in m.parameters()}
        out = {k: sum(p.numel() for m in mods for p in m.parameters()) for k, mods in parts.items()}
        out["embeddings"] = sum(p.numel() for p in self.parameters() if id(p) not in counted)
        out["params"] = sum(p.numel() for p in self.parameters())
        return out

    def flops_per_frame(self, T: int, resolution: int = 64) -> float:
        """Training FLOPs (forward + backward ≈ 3 × forward) per frame of a T-frame window.

        Matmuls: linear layers, attention scores and weighted sums (causal temporal attention
        counted at its mean context (T+1)/2; goal slots that see only their own frame need
        neither), and the output layers; plus, for a model that reads RGB frames of
        ``resolution`` pixels, its motion and pixel encoders' convolutions (:meth:`rgb_encoder_flops`).
        """
        return self._transformer_flops(T) + self.rgb_encoder_flops(resolution)

    def rgb_encoder_flops(self, resolution: int = 64) -> float:
        """Training FLOPs per frame of the motion and pixel encoders: their convolutions and
        matmuls forward and backward, as torch's FlopCounterMode counts them on one frame (not
        3 × forward: the first layers read pixels, which need no gradient); 0 for a model that
        reads no RGB."""
        if not self.config.reads_rgb:
            return 0.0
        from torch.utils.flop_counter import FlopCounterMode

        rgb = torch.zeros(1, 1, resolution, resolution, 3, dtype=torch.uint8, device=self.slot_embed.device)
        encoders = [m for m in (getattr(self, "pixel_encoder", None), getattr(self, "motion_encoder", None)) if m]
        with FlopCounterMode(display=False) as counter, torch.enable_grad():
            out = 0
            if self.config.pixel_encoder:
                out = self.pixel_encoder(rgb).sum()
            if self.config.motion_encoder:
                out = out + self.motion_encoder(rgb, rgb, torch.zeros(1, 1, dtype=torch.long, device=rgb.device)).sum()
            # torch.autograd.grad, not backward(): the model's .grad stay as they were
            torch.autograd.grad(out, [p for m in encoders for p in m.parameters() if p.requires_grad])
        return float(counter.get_total_flops())

    def _transformer_flops(self, T: int) -> float:
        c, L = self.config, self.layout
        d, N, S = c.d_model, L.N, L.S
        per_tok_layer = 2 * (4 + 2 * c.mlp_ratio) * d * d  # qkv + proj + MLP
        G = 0 if c.goal_history else L.action - L.goal  # goal slots in time: value, proj and MLP only
        enc = (c.n_spatial * N * (per_tok_layer + 4 * N * d) + c.n_temporal * (N - G) * (per_tok_layer + 4 * (T + 1) / 2 * d)
               + c.n_temporal * G * 2 * (2 + 2 * c.mlp_ratio) * d * d)
        # (tokens in, tokens read out): a head's last layer computes only the positions read out
        heads = 0.0
        for n, r in ((L.pose, 3), (L.action, 1), (len(L.frame_inputs), S)):
            heads += (c.n_head_layers - 1) * n * (per_tok_layer + 4 * n * d)
            heads += n * 2 * 3 * d * d + r * (2 * (1 + 2 * c.mlp_ratio) * d * d + 4 * n * d)
        outs = 2 * d * (2 * tk.POS_BINS + tk.HEADING_BINS + tk.NUM_ACTIONS + S * c.vocab_size)
        return 3.0 * (enc + heads + outs)

    def configure_optimizer(self, lr: float, weight_decay: float = 0.1, betas=(0.9, 0.95)):
        """AdamW with decay on ≥2-D weights only (nanoGPT); norms, biases, slots undecayed.

        The fused kernel is one pass over the parameters (4× faster than foreach on CPU).
        """
        params = [p for p in self.parameters() if p.requires_grad]
        decay = [p for p in params if p.dim() >= 2 and p is not self.slot_embed]
        keep = [p for p in params if not (p.dim() >= 2 and p is not self.slot_embed)]
        return torch.optim.AdamW([{"params": decay, "weight_decay": weight_decay},
                                  {"params": keep, "weight_decay": 0.0}], lr=lr, betas=betas, fused=True)

    @staticmethod
    def example_batch(config: ENTLConfig, B: int = 2, T: int = 6, *, seed: int = 0, resolution: int = 64) -> dict:
        """A valid random batch (with a mix of PointNav, ObjectNav and empty goals; ``rgb`` frames
        of ``resolution`` pixels for a model that reads them)."""
        g = torch.Generator().manual_seed(seed)
        S = config.image_tokens
        pose = torch.stack([torch.randint(0, tk.POS_BINS, (B, T), generator=g),
                            torch.randint(0, tk.POS_BINS, (B, T), generator=g),
                            torch.randint(0, tk.HEADING_BINS, (B, T), generator=g)], -1)
        pose[:, 0] = torch.tensor([tk.ORIGIN_BIN, tk.ORIGIN_BIN, 0])
        task = torch.randint(0, tk.NUM_TASKS, (B, T), generator=g)
        a = torch.where(task == tk.TASK_POINTNAV, torch.randint(0, tk.POS_BINS, (B, T), generator=g),
                        torch.randint(0, config.num_categories, (B, T), generator=g))
        b = torch.where(task == tk.TASK_POINTNAV, torch.randint(0, tk.POS_BINS, (B, T), generator=g), 0)
        a = torch.where(task == tk.TASK_NONE, 0, a)
        batch = {
            "image": torch.randint(0, config.vocab_size, (B, T, S), generator=g),
            "pose": pose,
            "action": torch.randint(0, tk.NUM_ACTIONS, (B, T), generator=g),
            "goal": torch.stack([task, a, b], -1),
        }
        batch["action_label"] = batch["action"].clone()
        if config.frame_features:
            batch["features"] = torch.randn(B, T, S, config.frame_features, generator=g)
        if config.reads_rgb:
            batch["rgb"] = torch.randint(0, 256, (B, T, resolution, resolution, 3), generator=g, dtype=torch.uint8)
        return batch
