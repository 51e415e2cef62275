"""Streaming inference with a trained ENTL model.

:class:`StreamingPolicy` works on tokens. Each step it encodes only the new frame against the
temporal layers' key/value cache, in three passes that follow the information flow of the
heads (DESIGN §5):

1. the frame with its image tokens, previous pose and previous action → pose head → p̂_t
   (the pose head reads only slots that do not depend on p_t, the goal or a_t);
2. the frame with p_t (predicted, or the true pose with ``pose_sensor="gt"``) → action head → a_t;
3. the frame with p_t and a_t is appended to the cache; the frame head of this pass predicts
   the next frame's tokens.

The cache keeps the last ``window`` frames (the trained window): rotary time positions keep
cached keys valid as it slides, so a step costs the same at t = 10 and t = 500. Everything is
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

    :param model: a trained :class:`ENTL` (put in eval mode).
    :param window: frames kept in the cache (default: the model's trained window).
    :param temperature: 0 = greedy actions; > 0 samples from softmax(logits / temperature).
    """

    def __init__(self, model: ENTL, window: int | None = None, temperature: float = 0.0, seed: int = 0,
                 precision: str = "fp32"):
        self.model = model.eval().requires_grad_(False)
        self.window = int(window or model.config.window)
        self.temperature = float(temperature)
        self.rng = torch.Generator().manual_seed(seed)
        self.precision = precision
        self.reset(tk.no_goal())

    # -- episode ---------------------------------------------------------------------------
    def reset(self, goal_tokens) -> None:
        self.goal = torch.as_tensor(np.asarray(goal_tokens), dtype=torch.long).view(1, 1, tk.GOAL_LEN)
        self.cache = KVCache()
        self.t = 0
        self.prev_pose = torch.tensor(START_POSE).view(1, 1, 3)
        self.prev_action = torch.tensor([[START_ACTION]])
        self.history: list[dict] = []   # per step: image, pose, action, goal (for recompute)
        self.last: dict = {}

    def snapshot(self) -> tuple:
        """The streaming state, to branch a rollout and come back (:meth:`restore`)."""
        return (KVCache(list(self.cache.kv), self.cache.next_pos), self.t, self.prev_pose, self.prev_action,
                list(self.history), dict(self.last))

    def restore(self, state: tuple) -> None:
        cache, self.t, self.prev_pose, self.prev_action, history, last = state
        self.cache, self.history, self.last = KVCache(list(cache.kv), cache.next_pos), list(history), dict(last)

    def _frame(self, image, pose, action) -> dict:
        return {"image": image.view(1, 1, -1), "pose": pose.view(1, 1, 3), "action": action.view(1, 1),
                "goal": self.goal, "prev_pose": self.prev_pose, "prev_action": self.prev_action}

    def _pass(self, batch: dict, commit: bool) -> dict:
        cache = self.cache if commit else KVCache(list(self.cache.kv), self.cache.next_pos)
        with torch.inference_mode(), _autocast(self.precision):
            h = self.model.encode(self.model.embed(batch), cache)
            logits = self.model.heads(h)
        if commit and self.cache.frames > self.window:
            self.cache.trim(self.window)
        return {k: v[0, -1].float() for k, v in logits.items()}

    def predict_pose(self, image_tokens) -> torch.Tensor:
        """p̂_t (3,) tokens for the current frame from I_≤t, p_<t, a_<t (no sensor)."""
        image = torch.as_tensor(np.asarray(image_tokens), dtype=torch.long).view(-1)
        if self.t == 0:
            return torch.tensor([tk.ORIGIN_BIN, tk.ORIGIN_BIN, 0])  # the first frame is the origin
        placeholder = torch.tensor([tk.ORIGIN_BIN, tk.ORIGIN_BIN, 0])
        logits = self._pass(self._frame(image, placeholder, torch.tensor(0)), commit=False)["pose"]
        self.last["pose_logits"] = logits
        return torch.stack([logits[0].argmax(), logits[1].argmax(), logits[2, :tk.HEADING_BINS].argmax()])

    def step(self, image_tokens, pose_tokens=None, action: int | None = None) -> int:
        """Consume frame t; return a_t (or take ``action`` as given, e.g. an expert's, and commit it).

        :param pose_tokens: the true pose tokens (ground-truth sensor); default: own prediction.
        """
        image = torch.as_tensor(np.asarray(image_tokens), dtype=torch.long).view(-1)
        pose = (torch.as_tensor(np.asarray(pose_tokens), dtype=torch.long).view(3)
                if pose_tokens is not None else self.predict_pose(image))
        logits = self._pass(self._frame(image, pose, torch.tensor(0)), commit=False)["action"]
        self.last["action_logits"] = logits
        if action is None:
            action = self._choose(logits)
        self.last["before"] = KVCache(list(self.cache.kv), self.cache.next_pos)
        self.last["frame_logits"] = self._pass(self._frame(image, pose, torch.tensor(action)), commit=True)["frame"]
        self.last["image"], self.last["pose"] = image, pose
        self.history.append({"image": image, "pose": pose, "action": torch.tensor(action), "goal": self.goal.view(3),
                             "prev_pose": self.prev_pose.view(3), "prev_action": self.prev_action.view(())})
        self.prev_pose, self.prev_action = pose.view(1, 1, 3), torch.tensor([[action]])
        self.t += 1
        return int(action)

    def _choose(self, logits: torch.Tensor) -> int:
        if self.temperature <= 0:
            return int(logits.argmax())
        p = torch.softmax(logits / self.temperature, -1)
        return int(torch.multinomial(p, 1, generator=self.rng))

    def next_frame_tokens(self, action: int | None = None) -> torch.Tensor:
        """Predicted tokens (S,) of I_{t+1} after the last consumed frame, for ``action``
        (default: the action just taken)."""
        if not self.history:
            raise RuntimeError("step() a frame before predicting the next one")
        if action is None or action == int(self.history[-1]["action"]):
            logits = self.last["frame_logits"]
        else:
            saved, self.cache = self.cache, self.last["before"]
            pp, pa = self.prev_pose, self.prev_action
            h = self.history[-1]
            self.prev_pose, self.prev_action = h["prev_pose"].view(1, 1, 3), h["prev_action"].view(1, 1)
            logits = self._pass(self._frame(self.last["image"], self.last["pose"], torch.tensor(action)), commit=False)["frame"]
            self.cache, self.prev_pose, self.prev_action = saved, pp, pa
        return logits.argmax(-1)

    # -- reference -------------------------------------------------------------------------
    def recompute(self) -> dict:
        """Logits at the last step from a full forward over the cached history (no cache)."""
        hist = self.history[-self.window:]
        batch = {k: torch.stack([h[k] for h in hist])[None] for k in hist[0]}
        with torch.inference_mode(), _autocast(self.precision):
            logits = self.model.heads(self.model.encode(self.model.embed(batch)))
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
