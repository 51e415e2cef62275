"""Training windows: T consecutive frames of one episode, tokenized, with HST goals and labels.

A window starting at global frame ``s`` holds image tokens, pose tokens, the actions taken,
and (with HST) relabelled goals and action labels computed over the window plus ``lookahead``
later frames of the same episode (so a state can point at a stop state up to a PointNav gap
beyond the window's end).

Poses (and PointNav goals) are relative to an *origin* frame: with ``random_origin`` (the
default) a frame drawn uniformly from the episode's start up to ``s``, else ``s`` itself. A
streaming agent's context slides along an episode whose origin is its first frame, so its
windows rarely start at the origin; training on the same kind of windows keeps every position
bin in use and the window's first frame carries its real previous pose and action
(``prev_pose``/``prev_action``/``prev_image``) instead of "none", as it does for the agent.

The data order is a pure function of ``data_seed``: sample ``k`` of the stream is window
``perm_e[k % n]`` of epoch ``e = k // n``, and its HST draws come from ``(data_seed, k)``.
A checkpoint therefore only needs the position ``k`` to resume the exact stream, and
data-parallel ranks split each global batch by position.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import torch

from entl.errors import EntlError
from entl.model import tokens as tk
from entl.model.model import NO_TOKEN
from entl.train.hst import hindsight_relabel

UNKNOWN_INSTANCE = -2  # ``target_instance`` of a dataset that did not record it (-1: no target)


class WindowDataset:
    """All length-``window`` windows inside episodes of a dataset, with tokens given directly.

    :param tokens: (N, S) or (N, h, w) image tokens aligned to global frame indices.
    :param arrays: per-frame ``action`` (N,), ``pose`` (N, ≥3), ``visible`` (N, C), optional
        ``target`` (N,) (the category the expert heads for: where it changes, a leg of the tour
        ends, and HST does not let a PointNav goal reach across it; it is the ObjectNav goal),
        optional ``target_instance`` (N,) (the object the expert heads for: where it changes, a
        leg ends too, also between two targets of one category).
    :param episode_starts/episode_ends: global frame ranges of the episodes.
    :param hst: relabel goals/labels (else: goal = none, labels = recorded actions).
    :param features: optional (N, S, F) or (N, h, w, F) frame-encoder features aligned with
        ``tokens`` (e.g. the tokenizer's latents): windows then carry them as ``features``, the
        model's frame input, while the tokens stay the frame head's targets.
    :param rgb: optional (N, H, W, 3) uint8 frames: windows then carry ``rgb`` and ``prev_rgb``
        (the frame before each, zeros before an episode's first), for a model with a motion encoder.
    :param max_frames: train on the first episodes only, whole, as many as fit in this many frames
        (a smaller training set from the same collection: ``frames_used`` says how many it holds).

    Frames with a finite ``point_goal`` (N, 2) or an ``object_goal`` (N,) ≥ 0 (policy-driven
    collections and the exploring expert's, ``entl collect --policy`` / ``--explore``) are not
    relabelled: their goal is that PointNav goal or category, their label the expert's action.
    """

    def __init__(self, tokens: np.ndarray, arrays: dict, episode_starts, episode_ends, *, window: int,
                 hst: bool = True, lookahead: int | None = None, pointnav_gap: int = 100,
                 random_origin: bool = True, features: np.ndarray | None = None, rgb: np.ndarray | None = None,
                 max_frames: int | None = None):
        tokens = np.asarray(tokens)
        self.tokens = tokens.reshape(len(tokens), -1)  # (N, S)
        self.features = None
        if features is not None:
            features = np.asarray(features)
            if len(features) != len(self.tokens):
                raise EntlError(f"features cover {len(features)} frames but the tokens {len(self.tokens)}")
            self.features = features.reshape(len(features), self.tokens.shape[1], -1)  # (N, S, F)
        if rgb is not None and len(rgb) != len(self.tokens):
            raise EntlError(f"rgb covers {len(rgb)} frames but the tokens {len(self.tokens)}")
        self.rgb = rgb
        self.action = tk.check_actions(arrays["action"])  # taken: the model's input
        # the planner's choice: the label (it differs where collection perturbed the expert)
        self.expert_action = tk.check_actions(arrays.get("expert_action", arrays["action"]))
        self.pose = np.asarray(arrays["pose"], np.float64)
        self.visible = np.asarray(arrays["visible"], bool)
        n = len(self.action)
        point_goal = arrays.get("point_goal")
        self.point_goal = None if point_goal is None else np.asarray(point_goal, np.float64).reshape(n, 2)
        object_goal = arrays.get("object_goal")
        self.object_goal = None if object_goal is None else np.asarray(object_goal, np.int64).reshape(n)
        target = arrays.get("target")
        self.target = None if target is None else np.asarray(target, np.int64)
        self.leg_start = np.zeros(n, bool)
        if target is not None:
            self.leg_start[1:] = self.target[1:] != self.target[:-1]
            instance = arrays.get("target_instance")
            if instance is not None:
                # two targets in a row may share a category: the instance tells their legs apart
                # (UNKNOWN_INSTANCE: frames of a dataset collected before tours recorded it)
                instance = np.asarray(instance, np.int64)
                known = (instance[1:] != UNKNOWN_INSTANCE) & (instance[:-1] != UNKNOWN_INSTANCE)
                self.leg_start[1:] |= known & (instance[1:] != instance[:-1])
        if len(self.tokens) != n:
            raise EntlError(f"tokens cover {len(self.tokens)} frames but the dataset has {n}; "
                            "re-run `entl tokenizer encode` for this dataset")
        self.window, self.hst, self.pointnav_gap = int(window), hst, int(pointnav_gap)
        self.random_origin = random_origin
        self.lookahead = self.pointnav_gap if lookahead is None else int(lookahead)
        starts, ends = np.asarray(episode_starts, np.int64), np.asarray(episode_ends, np.int64)
        if max_frames is not None:
            keep = np.cumsum(ends - starts) <= max_frames  # episodes in collection order: the same houses first
            if not keep.any():
                raise EntlError(f"--data-frames {max_frames} is shorter than the first episode "
                                f"({int(ends[0] - starts[0]) if len(ends) else 0} frames); give more frames")
            starts, ends = starts[keep], ends[keep]
        self.leg_start[starts[starts < n]] = False  # an episode's first frame ends no leg
        if self.target is not None:
            # A tour records the state where it sees its target under the next target: it moves
            # its queue on before recording. That state ends the leg it reached (an ObjectNav stop
            # state of the reached category), not the next one's start, where HST would call the
            # reached target an incidental sighting and label "go on" half of the time.
            reached = np.flatnonzero(self.leg_start & (np.roll(self.target, 1) >= 0))
            reached = reached[self.visible[reached, self.target[reached - 1]]]
            self.target = self.target.copy()
            self.target[reached] = self.target[reached - 1]
        self.episode_of_start, win = [], []
        for e, (a, b) in enumerate(zip(starts, ends)):
            if b - a >= self.window:
                win.append(np.arange(a, b - self.window + 1))
                self.episode_of_start.append(np.full(b - a - self.window + 1, e))
        if not win:
            longest = int((ends - starts).max()) if len(ends) else 0
            raise EntlError(f"no episode has {self.window} frames (longest: {longest}); use a smaller --window")
        # the frames trained on: an episode shorter than the window gives no window, so none of its frames
        long_enough = ends - starts >= self.window
        self.frames_used = int((ends - starts)[long_enough].sum())
        self.episodes_dropped = int((~long_enough).sum())
        if self.episodes_dropped:
            short = int((ends - starts)[~long_enough].sum())
            print(f"entl: warning: {self.episodes_dropped} episode(s) of the data are shorter than the "
                  f"{self.window}-frame window and are left out ({short} frames); a smaller --window keeps them",
                  file=sys.stderr)
        self.starts = np.concatenate(win)  # (W,) first global frame of each window
        self.episode_end = ends[np.concatenate(self.episode_of_start)]  # (W,)
        self.episode_start = starts[np.concatenate(self.episode_of_start)]  # (W,)

    @classmethod
    def from_dir(cls, root: str | os.PathLike, tokens: np.ndarray, **kw) -> WindowDataset:
        """Windows of an ``entl.data.Dataset`` directory with its (tokenized-view) tokens."""
        return cls.from_dirs([root], [tokens], **kw)

    @classmethod
    def from_dirs(cls, roots, tokens: list, features: list | None = None, rgb: bool = False, **kw) -> WindowDataset:
        """Windows of several dataset directories (e.g. expert tours and policy-driven episodes)
        as one dataset, each with its tokens (and ``features``) from the same tokenizer; with
        ``rgb``, their frames are read into memory too (12 KB a frame at 64×64)."""
        from entl.data import Dataset

        sets = [Dataset(r) for r in roots]
        for r, ds in zip(roots[1:], sets[1:]):
            if ds.categories != sets[0].categories:
                raise EntlError(f"{r} has other object categories than {roots[0]}; collect both with this entl")
        arrays = {k: np.concatenate([ds.array(k) for ds in sets])
                  for k in ("action", "expert_action", "pose", "visible", "target")}
        for name, none in (("point_goal", np.full(2, np.nan)), ("object_goal", -1),  # none: no such goal
                           ("target_instance", UNKNOWN_INSTANCE)):
            if any(ds.optional_array(name) is not None for ds in sets):
                arrays[name] = np.concatenate([
                    g if (g := ds.optional_array(name)) is not None else np.broadcast_to(none, (ds.frames, *np.shape(none)))
                    for ds in sets])
        offsets = np.cumsum([0] + [ds.frames for ds in sets])
        toks = [np.asarray(t) for t in tokens]
        toks = np.concatenate([t.reshape(len(t), -1) for t in toks]) if len(toks) > 1 else toks[0]
        if features is not None:
            features = np.concatenate(features) if len(features) > 1 else features[0]
        w = cls(toks, arrays, np.concatenate([ds.episode_starts + o for ds, o in zip(sets, offsets)]),
                np.concatenate([ds.episode_ends + o for ds, o in zip(sets, offsets)]), features=features,
                rgb=np.concatenate([ds.rgb(0, ds.frames) for ds in sets]) if rgb else None, **kw)
        w.categories = sets[0].categories
        return w

    def __len__(self) -> int:
        return len(self.starts)

    @property
    def image_tokens(self) -> int:
        return self.tokens.shape[1]

    def window_at(self, i: int, rng: np.random.Generator) -> dict:
        """Window ``i`` as numpy arrays: image (T,S), pose (T,3), action, goal (T,3), action_label."""
        s, T = int(self.starts[i]), self.window
        a = int(self.episode_start[i])
        ext = min(int(self.episode_end[i]), s + T + self.lookahead)  # HST looks past the window
        o = int(rng.integers(a, s + 1)) if self.random_origin else s  # origin frame
        pose = tk.pose_tokens(self.pose[s:ext], origin=self.pose[o])
        action = self.action[s:ext]
        expert = self.expert_action[s:ext]
        if self.point_goal is not None and np.isfinite(self.point_goal[s]).all():
            # a policy-driven episode: one goal throughout, the expert's actions towards it
            goal = np.tile(tk.pointnav_goal_world(self.point_goal[s], self.pose[o]), (ext - s, 1))
            label = expert
        elif self.object_goal is not None and self.object_goal[s] >= 0:
            goal = np.tile(tk.objectnav_goal(self.object_goal[s]), (ext - s, 1))  # the exploring expert's search
            label = expert
        elif self.hst:
            goal, label = hindsight_relabel(self.visible[s:ext], pose, expert, rng,
                                            max_gap=self.pointnav_gap, leg_start=self.leg_start[s:ext],
                                            target=None if self.target is None else self.target[s:ext])
        else:
            goal, label = np.zeros((ext - s, tk.GOAL_LEN), np.int64), expert
        if s > a:  # the frame before the window exists: its pose and action are known inputs
            prev_pose = np.concatenate([tk.pose_tokens(self.pose[s - 1:s], origin=self.pose[o]), pose[:T - 1]])
            prev_action = np.concatenate([self.action[s - 1:s], action[:T - 1]])
            prev_image = self.tokens[s - 1:s + T - 1]
        else:
            prev_pose = np.concatenate([[[tk.POS_BINS, tk.POS_BINS, tk.HEADING_BINS]], pose[:T - 1]])
            prev_action = np.concatenate([[tk.NUM_ACTIONS], action[:T - 1]])
            prev_image = np.concatenate([np.full((1, self.tokens.shape[1]), NO_TOKEN), self.tokens[s:s + T - 1]])
        out = {"image": self.tokens[s:s + T].astype(np.int64), "pose": pose[:T], "action": action[:T],
               "goal": goal[:T], "action_label": label[:T], "visible": self.visible[s:s + T].astype(np.float32),
               "prev_pose": prev_pose.astype(np.int64), "prev_action": prev_action.astype(np.int64),
               "prev_image": prev_image.astype(np.int64)}
        if self.features is not None:
            out["features"] = self.features[s:s + T].astype(np.float32)
        if self.rgb is not None:
            out["rgb"] = self.rgb[s:s + T]
            out["prev_rgb"] = (self.rgb[s - 1:s + T - 1] if s > a else
                               np.concatenate([np.zeros_like(self.rgb[s:s + 1]), self.rgb[s:s + T - 1]]))
        return out

    def batch(self, positions, data_seed: int) -> dict:
        """Samples at stream positions ``positions`` stacked into a batch of torch tensors."""
        perms = {}
        items = []
        for k in positions:
            epoch, j = divmod(int(k), len(self))
            if epoch not in perms:
                perms[epoch] = np.random.default_rng([data_seed, epoch]).permutation(len(self))
            rng = np.random.default_rng([data_seed, int(k), 1])
            items.append(self.window_at(int(perms[epoch][j]), rng))
        return {key: torch.from_numpy(np.stack([it[key] for it in items])) for key in items[0]}

    def fixed_batches(self, n_windows: int, batch_size: int, seed: int = 0):
        """Evenly spaced windows with seeded HST, in batches: the same every call (validation)."""
        idx = np.linspace(0, len(self) - 1, num=min(n_windows, len(self))).astype(np.int64)
        for a in range(0, len(idx), batch_size):
            items = [self.window_at(int(i), np.random.default_rng([seed, int(i)])) for i in idx[a:a + batch_size]]
            yield {key: torch.from_numpy(np.stack([it[key] for it in items])) for key in items[0]}


def load_tokens(dataset_dir: str | os.PathLike, tokenizer_path: str | os.PathLike, kind: str = "tokens") -> np.ndarray:
    """The tokenized view of ``dataset_dir`` for the tokenizer at ``tokenizer_path`` (N, h, w),
    or with ``kind="latents"`` its latents view (N, h, w, F)."""
    from entl.tokenizer import Tokenizer
    from entl.tokenizer.view import load_view

    tok = Tokenizer.load(tokenizer_path)
    return np.asarray(load_view(dataset_dir, tok.hash, kind))
