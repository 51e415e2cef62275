"""Streaming one frame through the encoder a slot group at a time.

The spatial mask (see :mod:`entl.model.model`) makes a frame's slot groups a chain: C reads
only C; P and G read C, P (and G); A reads C, P, A. Temporal attention is per slot. So a frame
can be encoded group by group, each group exactly once:

* C (image, p_{t-1}, a_{t-1}): everything the pose head reads, before p_t is known;
* P, G (p_t, goal): with C, everything the action head reads, before a_t is known;
* A (a_t): with C and P, everything the frame head reads.

In every spatial layer a group attends to its own keys plus the stored keys of the groups
before it in the same frame; in every temporal layer each slot attends to the cached keys of
the same slot in the last ``window - 1`` frames (without ``goal_history`` the goal slots attend
to their own key only). That is the whole-frame computation in another order, so the result
equals :meth:`ENTL.encode` over the history (to float rounding).

Only the frame head reads the A slot, and nothing but later A slots reads it. So once a_t is
chosen its A slot waits: it is encoded in the same pass as the next frame's C group (one
more row in every layer instead of a pass of its own), or at once when the frame head asks.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from entl.model.model import ENTL, Attention, rotary, rotary_angles


@dataclass
class _Segment:
    group: str        # "C", "PG" or "A"
    x: torch.Tensor   # embedded slots (1, n, D)
    frame: int        # time index of the frame


class FrameStream:
    """Per-group temporal key/value caches and the spatial keys of the frames being built.

    Per frame: :meth:`context` (C), :meth:`pose_goal` (P, G), :meth:`action` (A, deferred);
    :meth:`complete` encodes a deferred A slot now; :meth:`redo_action` the last frame's A
    slot for another action, without keeping it.

    :param model: the :class:`ENTL` (in eval mode).
    :param window: frames each frame's temporal layers see, itself included.
    """

    def __init__(self, model: ENTL, window: int):
        if window < 2:  # each frame keeps window - 1 earlier ones in the cache
            raise ValueError(f"a streamed window holds the new frame and earlier ones: at least 2 frames, got {window}")
        self.model, self.window = model, window
        L = model.layout
        self.slots = {"C": slice(0, L.pose), "PG": slice(L.pose, L.action), "A": slice(L.action, L.N)}
        # the same frame's earlier groups each group reads in space: (group, part of it); A skips G
        self.reads = {"C": [], "PG": [("C", slice(None))], "A": [("C", slice(None)), ("PG", slice(0, L.goal - L.pose))]}
        self.masks = {}
        for g, reads in self.reads.items():
            keys = torch.cat([torch.arange(L.N)[self.slots[r]][part] for r, part in reads]
                             + [torch.arange(L.N)[self.slots[g]]])
            m = model.spatial_mask[self.slots[g]][:, keys]
            self.masks[g] = None if bool(m.all()) else m
        # goal slots attending to their own frame only in time (ENTLConfig.goal_history off): how many
        self.own_goal = 0 if model.config.goal_history else L.action - L.goal
        self.cache: dict[str, list] = {g: [] for g in self.slots}  # per temporal layer (k, v): (n_slots, h, frames, hd)
        self.spatial: dict[tuple, list] = {}  # (frame, group) → (k, v) per spatial layer, for later groups
        self.deferred: _Segment | None = None  # the last frame's A slot, not yet encoded
        self.before_action: list = []  # the A cache before the last frame's A slot joined it
        self.t = 0  # frames begun

    @property
    def frames(self) -> int:
        """Frames held in the temporal cache of the context slots."""
        kv = self.cache["C"]
        return 0 if not kv else kv[0][0].shape[2]

    # -- one frame ---------------------------------------------------------------------------
    def context(self, x: torch.Tensor) -> torch.Tensor:
        """Begin frame t with its C group (1, S+4, D) → encoder outputs (1, S+4, D); the previous
        frame's deferred A slot is encoded in the same pass."""
        segs = [_Segment("C", x, self.t)]
        if self.deferred is not None:
            segs.append(self.deferred)
            self.before_action, self.deferred = self.cache["A"], None
        self.t += 1
        for key in [k for k in self.spatial if k[0] < self.t - 2]:  # keep this frame's and the last
            del self.spatial[key]
        return self._run(segs)[0]

    def pose_goal(self, x: torch.Tensor) -> torch.Tensor:
        """The current frame's P and G groups (1, 6, D) → encoder outputs (1, 6, D)."""
        return self._run([_Segment("PG", x, self.t - 1)])[0]

    def action(self, x: torch.Tensor) -> None:
        """The current frame's A group (1, 1, D), encoded with the next frame's C group."""
        self.deferred = _Segment("A", x, self.t - 1)

    def complete(self) -> torch.Tensor:
        """Encode the deferred A slot now → its encoder output (1, 1, D) (for the frame head)."""
        if self.deferred is None:
            raise RuntimeError("no deferred action slot: call action() first")
        seg, self.deferred = self.deferred, None
        self.before_action = self.cache["A"]
        return self._run([seg])[0]

    def redo_action(self, x: torch.Tensor) -> torch.Tensor:
        """Encoder output (1, 1, D) of the last frame's A slot for another action's embedding ``x``."""
        kept = self.cache["A"]
        if self.deferred is None:  # already encoded: its keys are in the cache
            self.cache["A"] = self.before_action
        try:
            return self._run([_Segment("A", x, self.t - 1)], commit=False)[0]
        finally:
            self.cache["A"] = kept

    # -- state -------------------------------------------------------------------------------
    def snapshot(self) -> tuple:
        cache = {g: list(v) for g, v in self.cache.items()}
        return cache, dict(self.spatial), self.deferred, self.before_action, self.t

    def restore(self, state: tuple) -> None:
        cache, spatial, self.deferred, self.before_action, self.t = state
        self.cache, self.spatial = {g: list(v) for g, v in cache.items()}, dict(spatial)

    # -- the pass ----------------------------------------------------------------------------
    def _run(self, segs: list[_Segment], commit: bool = True) -> list[torch.Tensor]:
        """Encode segments together: one row block per segment in every per-token op (norms,
        projections, MLPs); each attends to its own keys. Returns each segment's outputs."""
        sizes = [s.x.shape[1] for s in segs]
        bounds = [sum(sizes[:i]) for i in range(len(sizes) + 1)]
        part = [slice(a, b) for a, b in zip(bounds, bounds[1:])]
        x = torch.cat([s.x for s in segs], 1) if len(segs) > 1 else segs[0].x
        angles = None
        new_cache = {s.group: [] for s in segs}
        new_spatial = {(s.frame, s.group): [] for s in segs}
        si = ti = 0
        for block in self.model.encoder:  # Block.forward / forward_temporal, with keys from the stores
            attn = block.attn
            h = block.ln1(x)
            if block.temporal:
                q, k, v = Attention.qkv_heads(attn, h.transpose(0, 1))  # every slot its own sequence: (n, h, 1, hd)
                if angles is None:  # one rotation per segment's time, broadcast over its rows
                    half = q.shape[-1] // 2
                    cs = [rotary_angles(torch.tensor([s.frame]), half, attn.rope_base, q.dtype) for s in segs]
                    angles = tuple(torch.cat([c[i].expand(n, half) for c, n in zip(cs, sizes)])[:, None, None]
                                   for i in (0, 1))
                q, k = rotary(q, *angles), rotary(k, *angles)
                mixed = []
                for s, r in zip(segs, part):
                    ks, vs = k[r], v[r]
                    if self.cache[s.group]:
                        pk, pv = self.cache[s.group][ti]
                        ks, vs = torch.cat([pk, ks], 2), torch.cat([pv, vs], 2)
                    if s.group == "PG" and self.own_goal:  # the goal slots (PG's last rows) see only their frame
                        g = slice(r.stop - self.own_goal, r.stop)
                        mixed += [attn.mix(q[r.start:g.start], ks[:-self.own_goal], vs[:-self.own_goal]),
                                  attn.mix(q[g], k[g], v[g])]
                    else:
                        mixed.append(attn.mix(q[r], ks, vs))
                    new_cache[s.group].append((ks[:, :, -(self.window - 1):], vs[:, :, -(self.window - 1):]))
                y = (torch.cat(mixed, 0) if len(mixed) > 1 else mixed[0]).transpose(0, 1)
                ti += 1
            else:
                q, k, v = attn.qkv_heads(h)  # (1, h, n, hd)
                mixed = []
                for s, r in zip(segs, part):
                    ks, vs = k[:, :, r], v[:, :, r]
                    new_spatial[(s.frame, s.group)].append((ks, vs))
                    if self.reads[s.group]:
                        stored = [(self.spatial[(s.frame, g)][si], p) for g, p in self.reads[s.group]]
                        ks = torch.cat([kv[0][:, :, p] for kv, p in stored] + [ks], 2)
                        vs = torch.cat([kv[1][:, :, p] for kv, p in stored] + [vs], 2)
                    mixed.append(attn.mix(q[:, :, r], ks, vs, mask=self.masks[s.group]))
                y = torch.cat(mixed, 1) if len(mixed) > 1 else mixed[0]
                si += 1
            x = x + attn.proj(y)
            x = x + block.mlp(block.ln2(x))
        if commit:
            self.cache.update(new_cache)
            self.spatial.update(new_spatial)
        out = self.model.ln_enc(x)
        return [out[:, r] for r in part]
