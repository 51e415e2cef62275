"""Streaming inference with a trained ENTL model.

:class:`StreamingPolicy` works on tokens. Each step it encodes only new frames against the
temporal layers' key/value cache, following the information flow of the heads (DESIGN §5):
the pose head reads only slots that do not depend on p_t, the goal or a_t, so the pose of
frame t is predicted before it is known; the action head reads p_t (predicted, or the true
pose with ``pose_sensor="gt"``) but not a_t; the frame head reads a_t and predicts the next
frame's tokens.

Each frame's temporal layers see at most ``window`` frames (the trained window), so the cache
keeps ``window - 1``: rotary time positions keep cached keys valid as it slides, and a step
costs the same at t = 10 and t = 500. Everything is
checked against :meth:`StreamingPolicy.recompute`, a full forward over the same history.

:class:`Agent` adds the image tokenizer and the env-facing API (``reset``, ``act``, ``pose``,
``predict_next_frame``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from entl.errors import EntlError
from entl.model import ENTL, ENTLConfig
from entl.model import tokens as tk
from entl.model.model import KVCache

START_POSE = (tk.POS_BINS, tk.POS_BINS, tk.HEADING_BINS)  # "no previous pose" row of each table
START_ACTION = tk.NUM_ACTIONS


class StreamingPolicy:
    """Token-level streaming ENTL: ``reset(goal_tokens)``, then ``step(image_tokens) -> action``.

    A step costs two single-frame passes. The frame of step t−1 is committed to the cache only
    at step t, in the same pass that reads the pose head for frame t (its action is known by
    then, and the masks keep frame t's placeholder pose/action out of everything read):

    * pass A: [frame t−1 with p_{t−1}, a_{t−1}; frame t with placeholders] → pose head of
      frame t; frame t−1's keys/values join the cache;
    * pass B: frame t with p_t → action head → a_t.

    :param model: a trained :class:`ENTL` (put in eval mode).
    :param window: frames each frame's temporal layers see (default: the model's trained window).
    :param temperature: 0 = greedy actions; > 0 samples from softmax(logits / temperature).
    """

    def __init__(self, model: ENTL, window: int | None = None, temperature: float = 0.0, seed: int = 0,
                 precision: str = "fp32"):
        self.model = model.eval().requires_grad_(False)
        self.window = int(window or model.config.window)
        if self.window < 3:
            raise ValueError("streaming needs a window of at least 3 frames")
        self.temperature = float(temperature)
        self.rng = torch.Generator().manual_seed(seed)
        self.precision = precision
        self.reset(tk.no_goal())

    # -- episode ---------------------------------------------------------------------------
    def reset(self, goal_tokens) -> None:
        self.goal = torch.as_tensor(np.asarray(goal_tokens), dtype=torch.long).view(1, 1, tk.GOAL_LEN)
        self.cache = KVCache()          # committed frames: all but the last stepped one
        self.pending: dict | None = None  # the last stepped frame, committed at the next step
        self.t = 0
        self.history: list[dict] = []   # per step: the frame's inputs (for recompute)
        self.last: dict = {}

    def snapshot(self) -> tuple:
        """The streaming state, to branch a rollout and come back (:meth:`restore`)."""
        return (KVCache(list(self.cache.kv), self.cache.next_pos), self.pending, self.t, list(self.history),
                dict(self.last))

    def restore(self, state: tuple) -> None:
        cache, self.pending, self.t, history, last = state
        self.cache, self.history, self.last = KVCache(list(cache.kv), cache.next_pos), list(history), dict(last)

    def _frame(self, image, pose, action) -> dict:
        """Inputs of one new frame (B=1, T=1), following the last stepped frame."""
        prev = self.history[-1] if self.history else None
        return {"image": image.view(1, 1, -1), "pose": pose.view(1, 1, 3), "action": torch.as_tensor(action).view(1, 1),
                "goal": self.goal,
                "prev_pose": (prev["pose"] if prev else torch.tensor(START_POSE)).view(1, 1, 3),
                "prev_action": (prev["action"] if prev else torch.tensor(START_ACTION)).view(1, 1)}

    def _encode(self, frames: list[dict], commit_first: bool, which: tuple) -> dict:
        """Encode ``frames`` after the cache (on a copy); with ``commit_first`` the first of them
        joins the cache. Returns each head's logits for every frame, (T, ...)."""
        batch = {k: torch.cat([f[k] for f in frames], 1) for k in frames[0]}
        copy = KVCache(list(self.cache.kv), self.cache.next_pos)
        with torch.inference_mode(), _autocast(self.precision):
            h = self.model.encode(self.model.embed(batch), copy, max_context=self.window)
            logits = self.model.heads(h, which)
        if commit_first:
            n_new = len(frames)  # the copy ends with the new frames (window - 1 >= 2 kept)
            kv = []
            for li, (k, v) in enumerate(copy.kv):
                first = slice(k.shape[2] - n_new, k.shape[2] - n_new + 1)
                if self.cache.kv:
                    k = torch.cat([self.cache.kv[li][0], k[:, :, first]], 2)
                    v = torch.cat([self.cache.kv[li][1], v[:, :, first]], 2)
                else:
                    k, v = k[:, :, first], v[:, :, first]
                kv.append((k, v))
            self.cache = KVCache(kv, self.cache.next_pos + 1)
            self.cache.trim(self.window - 1)
        return {k: v[0].float() for k, v in logits.items()}

    def step(self, image_tokens, pose_tokens=None, action: int | None = None) -> int:
        """Consume frame t; return a_t (or take ``action`` as given, e.g. an expert's).

        :param pose_tokens: the true pose tokens (ground-truth sensor); default: own prediction
            (the first frame is the origin by definition).
        """
        image = torch.as_tensor(np.asarray(image_tokens), dtype=torch.long).view(-1)
        placeholder = torch.tensor([tk.ORIGIN_BIN, tk.ORIGIN_BIN, 0])
        if self.pending is not None:  # pass A: commit frame t-1, read the pose of frame t
            out = self._encode([self.pending, self._frame(image, placeholder, 0)], True, ("pose",))
            self.last["pose_logits"] = lg = out["pose"][-1]
            predicted = torch.stack([lg[0].argmax(), lg[1].argmax(), lg[2, :tk.HEADING_BINS].argmax()])
        else:
            predicted = placeholder
        pose = torch.as_tensor(np.asarray(pose_tokens), dtype=torch.long).view(3) if pose_tokens is not None else predicted
        logits = self._encode([self._frame(image, pose, 0)], False, ("action",))["action"][-1]  # pass B
        self.last["action_logits"] = logits
        if action is None:
            action = self._choose(logits)
        frame = self._frame(image, pose, int(action))
        self.history.append({k: v.reshape(v.shape[2:]) for k, v in frame.items()})
        self.pending = frame
        self.last["pose"] = pose
        self.t += 1
        return int(action)

    def _choose(self, logits: torch.Tensor) -> int:
        if self.temperature <= 0:
            return int(logits.argmax())
        p = torch.softmax(logits / self.temperature, -1)
        return int(torch.multinomial(p, 1, generator=self.rng))

    def next_frame_logits(self, action: int | None = None) -> torch.Tensor:
        """Frame-head logits (S, vocab) of I_{t+1} after the last stepped frame, for ``action``
        (default: the action taken). One extra pass, only when asked for."""
        if self.pending is None:
            raise RuntimeError("step() a frame before predicting the next one")
        frame = dict(self.pending)
        if action is not None:
            frame["action"] = torch.tensor(int(action)).view(1, 1)
        return self._encode([frame], False, ("frame",))["frame"][-1]

    def next_frame_tokens(self, action: int | None = None) -> torch.Tensor:
        """Predicted tokens (S,) of I_{t+1} (greedy) for ``action`` (default: the action taken)."""
        return self.next_frame_logits(action).argmax(-1)

    # -- reference -------------------------------------------------------------------------
    def recompute(self) -> dict:
        """Logits at the last step from one full forward over the whole history, no cache (the
        same sliding temporal window, as a banded mask): the reference streaming must equal."""
        batch = {k: torch.stack([h[k] for h in self.history])[None] for k in self.history[0]}
        with torch.inference_mode(), _autocast(self.precision):
            logits = self.model.heads(self.model.encode(self.model.embed(batch), max_context=self.window))
        return {k: v[0, -1].float() for k, v in logits.items()}


def _autocast(precision: str):
    if precision == "bf16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    from contextlib import nullcontext

    return nullcontext()


class Agent:
    """An ENTL agent in an env: RGB in, actions out, plus its pose estimate and predicted frames.

    :param policy: the token-level :class:`StreamingPolicy`.
    :param tokenizer: the image tokenizer the model was trained with.
    :param pose_sensor: ``none`` (feed back its own predicted pose; the default) or ``gt``.
    """

    def __init__(self, policy: StreamingPolicy, tokenizer, pose_sensor: str = "none", name: str = "entl"):
        if pose_sensor not in ("none", "gt"):
            raise ValueError(f"unknown pose sensor {pose_sensor!r}; valid: none, gt")
        self.policy, self.tokenizer, self.pose_sensor, self.name = policy, tokenizer, pose_sensor, name

    @classmethod
    def from_checkpoint(cls, run: str | Path, *, pose_sensor: str = "none", temperature: float = 0.0,
                        seed: int = 0, precision: str = "fp32", tokenizer: str | None = None) -> "Agent":
        """Load ``RUN/last.pt`` (a directory or the checkpoint file itself) and its tokenizer."""
        from entl.tokenizer import Tokenizer
        from entl.train.checkpoint import load_checkpoint

        run = Path(run)
        path = run / "last.pt" if run.is_dir() else run
        if not path.exists():
            raise EntlError(f"no trained ENTL run at {run} (expected {path}); train one with `entl train --out {run}`")
        state = load_checkpoint(path)
        try:
            config = ENTLConfig.from_dict(state["config"])
            model = ENTL(config)
            model.load_state_dict(state["model"])
        except Exception as exc:
            raise EntlError(f"{path} does not hold a compatible ENTL model ({type(exc).__name__}: {exc}); "
                            f"retrain it with this version of entl") from exc
        tok_path = tokenizer or state["train_config"].get("tokenizer")
        if not tok_path or not Path(tok_path).exists():
            raise EntlError(f"the tokenizer of {run} ({tok_path}) is missing; pass its path with --tokenizer")
        tok = Tokenizer.load(tok_path)
        if tok.vocab_size != config.vocab_size or math.prod(tok.grid) != config.image_tokens:
            raise EntlError(f"tokenizer {tok_path} ({tok.vocab_size} codes, grid {tok.grid}) does not match the model "
                            f"({config.vocab_size} codes, {config.image_tokens} tokens)")
        policy = StreamingPolicy(model, temperature=temperature, seed=seed, precision=precision)
        return cls(policy, tok, pose_sensor=pose_sensor, name=f"entl:{run.name}")

    # -- env-facing API ----------------------------------------------------------------------
    def reset(self, goal=None, task: str | None = None, start_pose=None) -> None:
        """Start an episode. ``goal``: PointNav offset (forward, left) m in the start frame, an
        ObjectNav category index, or None (no task: watching only). ``start_pose``: world pose,
        only read with ``pose_sensor="gt"``."""
        if goal is None:
            tokens = tk.no_goal()
        elif (task or ("objectnav" if np.ndim(goal) == 0 else "pointnav")) == "objectnav":
            tokens = tk.objectnav_goal(int(goal))
        else:
            tokens = tk.pointnav_goal(np.asarray(goal, float))
        self.policy.reset(tokens)
        self.start_pose = None if start_pose is None else np.asarray(start_pose, float)[:3]

    def encode(self, rgb: np.ndarray) -> torch.Tensor:
        return self.tokenizer.encode(np.asarray(rgb)[None])[0].reshape(-1)

    def act(self, obs, pose=None, action: int | None = None) -> int:
        """One step: ``obs`` is the env observation (or an RGB array). ``pose`` (world) is read only
        with ``pose_sensor="gt"``; ``action`` forces the action (observer mode, e.g. localization)."""
        rgb = obs["rgb"] if isinstance(obs, dict) else obs
        pose_tokens = None
        if self.pose_sensor == "gt":
            if pose is None or self.start_pose is None:
                raise ValueError("pose_sensor='gt' needs the true pose and the start pose")
            pose_tokens = tk.pose_tokens(np.asarray(pose, float)[None, :3], origin=self.start_pose)[0]
        return self.policy.step(self.encode(rgb), pose_tokens, action)

    def pose(self) -> np.ndarray:
        """The pose the agent used at its last step: (forward, left m, θ°) in the start frame."""
        return tk.tokens_to_pose(self.policy.last["pose"].numpy())

    def predict_next_frame(self, action: int | None = None) -> np.ndarray:
        """Decoded RGB (H, W, 3) uint8 of the frame after the last step, for ``action``."""
        tokens = self.policy.next_frame_tokens(action)
        return self.tokenizer.decode(tokens.view(1, *self.tokenizer.grid))[0]

    def as_eval_agent(self, task: str):
        return _EvalAdapter(self, task)


class _EvalAdapter:
    """The harness's agent protocol over :class:`Agent` (``reset(env, obs, info)``, ``act``)."""

    def __init__(self, agent: Agent, task: str):
        self.agent, self.task, self.name = agent, task, agent.name + ("+gt-pose" if agent.pose_sensor == "gt" else "")

    def reset(self, env, obs, info) -> None:
        self.agent.reset(obs["goal"], self.task, start_pose=info["pose"])

    def act(self, obs, info) -> int:
        return self.agent.act(obs, pose=info["pose"])


def run_config(run: str | Path) -> dict:
    """The resolved training config saved in ``RUN/config.json``."""
    path = Path(run) / "config.json"
    if not path.exists():
        raise EntlError(f"{run} has no config.json; is it an `entl train` run directory?")
    return json.loads(path.read_text())
