"""Streaming inference with a trained ENTL model.

:class:`StreamingPolicy` works on tokens. Each step encodes only the new frame, one slot group
at a time (:mod:`entl.model.stream`), following the information flow of the heads (DESIGN §5):
the pose head reads only slots that do not depend on p_t, the goal or a_t, so the pose of
frame t is predicted before it is known; the action head reads p_t (predicted, or the true
pose with ``pose_sensor="gt"``) but not a_t; the frame head reads a_t and predicts the next
frame's tokens.

Each frame's temporal layers see at most ``window`` frames (the trained window), so the cache
keeps ``window - 1``: rotary time positions keep cached keys valid as it slides, and a step
costs the same at t = 10 and t = 500. Everything is checked against
:meth:`StreamingPolicy.recompute`, a full forward over the same history.

:class:`Agent` adds the image tokenizer and the env-facing API (``reset``, ``act``, ``pose``,
``predict_next_frame``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from entl.errors import EntlError, check_choice
from entl.model import ENTL, ENTLConfig
from entl.model import tokens as tk
from entl.model.model import NO_TOKEN
from entl.model.stream import FrameStream
from entl.precision import autocast
from entl.rundir import agent_source, check_run_tokenizer, holds, run_tokenizer

START_POSE = (tk.POS_BINS, tk.POS_BINS, tk.HEADING_BINS)  # "no previous pose" row of each table
START_ACTION = tk.NUM_ACTIONS


class StreamingPolicy:
    """Token-level streaming ENTL: ``reset(goal_tokens)``, then ``step(image_tokens) -> action``.

    A step encodes the new frame once, a slot group at a time (:class:`FrameStream`): the
    context group C (with the previous frame's action slot) → pose head → p_t; the pose and goal
    groups → action head → a_t. The action slot, which only the frame head reads, waits for the
    next step's pass; :meth:`next_frame_logits` encodes it at once when asked.

    :param model: a trained :class:`ENTL` (put in eval mode).
    :param window: frames each frame's temporal layers see (default: the model's trained window).
    :param temperature: 0 = greedy actions; > 0 samples from softmax(logits / temperature).
    :param integrate_pose: keep the own pose estimate in fractions of a bin (see
        :func:`advance_estimate`); False feeds back the pose head's argmax bins.
    :param head_weight: how much of the pose head's motion the estimate takes against the
        commanded one (:func:`advance_estimate`): 1 = the head alone, 0 = the commanded motion,
        with the head deciding whether a move was blocked.
    :param heading_weight: the same for the heading alone (default: ``head_weight``): a model
        that reads its turns from the pixels (``motion_encoder``) and its steps no better than
        their commanded length takes 1 here and 0 for the position.
    :param token_features: for a model whose frame input is features (``frame_features`` > 0):
        tokens (S,) → features (S, F) of a frame known only by its tokens (a predicted one);
        a real frame's features are passed to :meth:`step`.
    :param stop_gate: ObjectNav, models with the object head (``object_loss_weight`` > 0): Stop
        only where that head gives the goal's category at least this probability of being in
        view as a valid goal; elsewhere the best other action is taken. None: no gate.
    """

    def __init__(self, model: ENTL, window: int | None = None, temperature: float = 0.0, seed: int = 0,
                 precision: str = "fp32", integrate_pose: bool = True, head_weight: float | None = None,
                 token_features=None, heading_weight: float | None = None, stop_gate: float | None = None):
        self.model = model.eval().requires_grad_(False)
        self.token_features = token_features
        self.window = int(window or model.config.window)
        if self.window < 2:
            raise ValueError(f"streaming needs a window of at least 2 frames, got {self.window}")
        self.temperature = float(temperature)
        self.rng = torch.Generator().manual_seed(seed)
        check_choice("precision", precision, ("bf16", "fp32"))
        self.precision = precision
        self.integrate_pose = integrate_pose
        self.head_weight = HEAD_WEIGHT if head_weight is None else float(head_weight)
        self.heading_weight = self.head_weight if heading_weight is None else float(heading_weight)
        for name, w in (("head_weight", self.head_weight), ("heading_weight", self.heading_weight)):
            if not 0.0 <= w <= 1.0:
                raise ValueError(f"{name} is a weight in [0, 1], got {w}")
        if stop_gate is not None:
            if not model.config.object_loss_weight:
                raise ValueError("the Stop gate (--stop-gate) reads the object head, which this model lacks: "
                                 "train it with --set object_loss_weight=1 (the entl-pixels recipe), or drop the gate")
            if not 0.0 <= stop_gate <= 1.0:
                raise ValueError(f"stop_gate is a probability in [0, 1], got {stop_gate}")
        self.stop_gate = stop_gate
        self.reset(tk.no_goal())

    # -- episode ---------------------------------------------------------------------------
    def reset(self, goal_tokens, category: int | None = None) -> None:
        """Start an episode towards ``goal_tokens``; ``category``: the ObjectNav goal's, which
        the Stop gate (``stop_gate``) checks."""
        self.goal = torch.as_tensor(np.asarray(goal_tokens), dtype=torch.long).view(1, 1, tk.GOAL_LEN)
        self.category = category
        self.model.check_goal(self.goal)
        with torch.inference_mode():
            self.goal_embedding = self.model.embed_goal(self.goal)  # the same every step
        self.stream = FrameStream(self.model, self.window)
        self.t = 0
        self.estimate = _ORIGIN.double()  # own pose in (fractional) bins
        self.history: list[dict] = []   # per step: the frame's inputs (for recompute)
        self.out: dict = {}             # encoder outputs of the last frame's groups, (1, 1, n, D)
        self.last: dict = {}

    def snapshot(self) -> tuple:
        """The streaming state, to branch a rollout and come back (:meth:`restore`)."""
        return self.stream.snapshot(), self.t, list(self.history), dict(self.out), dict(self.last), self.estimate

    def restore(self, state: tuple) -> None:
        stream, self.t, history, out, last, self.estimate = state
        self.stream.restore(stream)
        self.history, self.out, self.last = list(history), dict(out), dict(last)

    def _cat(self, *groups: str) -> torch.Tensor:
        return torch.cat([self.out[g] for g in groups], 2)

    def step(self, image_tokens, pose_tokens=None, action: int | None = None, features=None, rgb=None) -> int:
        """Consume frame t; return a_t (or take ``action`` as given, e.g. an expert's).

        :param pose_tokens: the true pose tokens (ground-truth sensor); default: own prediction
            (the first frame is the origin by definition).
        :param features: (S, F) the frame's features, for a model that reads them (default:
            ``token_features`` of the tokens).
        :param rgb: (H, W, 3) uint8, the frame itself, for a model that reads pixels (``reads_rgb``).
        """
        image = _long(image_tokens).view(1, 1, -1)
        frame = {"image": image}
        if self.model.config.frame_features:
            if features is None:
                if self.token_features is None:
                    raise ValueError("this model reads frame features: pass features= or give the policy "
                                     "token_features")
                features = self.token_features(image.view(-1))
            frame["features"] = torch.as_tensor(features, dtype=torch.float32).view(1, 1, image.shape[-1], -1)
        if self.model.config.reads_rgb:
            if rgb is None:
                raise ValueError("this model reads RGB frames (motion_encoder or pixel_encoder > 0): pass rgb=")
            frame["rgb"] = torch.as_tensor(np.asarray(rgb)).view(1, 1, *np.shape(rgb))
        prev = self.history[-1] if self.history else None
        prev_pose = (prev["pose"] if prev else _START_POSE).view(1, 1, 3)
        prev_action = (prev["action"] if prev else _START_ACTION).view(1, 1)
        prev_image = prev["image"].view(1, 1, -1) if prev else torch.full_like(image, NO_TOKEN)
        if "rgb" in frame:
            frame["prev_rgb"] = prev["rgb"].view_as(frame["rgb"]) if prev else torch.zeros_like(frame["rgb"])
        m = self.model
        with torch.inference_mode(), autocast("cpu", self.precision):
            x = m.embed_context(frame, prev_pose, prev_action, prev_image)
            self.out = {"C": self.stream.context(x[0])[None]}
            if prev is not None:
                self.last["pose_logits"] = lg = m.pose_logits(self.out["C"])[0, -1].float()
                if self.integrate_pose:
                    self.estimate = advance_estimate(self.estimate, lg, prev["pose"], int(prev["action"]),
                                                     self.head_weight, self.heading_weight)
                else:
                    self.estimate = torch.stack([lg[0].argmax(), lg[1].argmax(),
                                                 lg[2, :tk.HEADING_BINS].argmax()]).double()
            else:
                self.estimate = _ORIGIN.double()
            if pose_tokens is not None:
                pose = _long(pose_tokens).view(3)
                self.estimate = pose.double()
            else:
                pose = estimate_tokens(self.estimate)
            x = m.embed_pose_goal(pose.view(1, 1, 3), self.goal, prev_pose, self.goal_embedding)
            self.out["PG"] = self.stream.pose_goal(x[0])[None]
            self.last["action_logits"] = logits = m.action_logits(self._cat("C", "PG"))[0, -1].float()
            if action is None:
                action = self._choose(self._gated(logits))
            act = torch.tensor(int(action)).view(1, 1)
            self.stream.action(m.embed_action(act)[0])
        self.history.append({"image": image.view(-1), "pose": pose, "action": act.view(()), "goal": self.goal.view(-1),
                             "prev_pose": prev_pose.view(3), "prev_action": prev_action.view(()),
                             "prev_image": prev_image.view(-1),
                             **{k: frame[k][0, 0] for k in ("features", "rgb", "prev_rgb") if k in frame}})
        self.last["pose"] = pose
        self.t += 1
        return int(action)

    def _gated(self, logits: torch.Tensor) -> torch.Tensor:
        """``logits`` with Stop ruled out where the object head doubts the goal is in view."""
        if self.stop_gate is None or self.category is None:
            return logits
        m = self.model
        probs = torch.softmax(m.object_logits(self.out["C"][:, :, :m.layout.S])[0, -1].float(), -1)
        self.last["object_probs"] = probs
        if probs[self.category] >= self.stop_gate:
            return logits
        return logits.index_fill(0, torch.tensor([tk.STOP]), float("-inf"))

    def _choose(self, logits: torch.Tensor) -> int:
        if self.temperature <= 0:
            return int(logits.argmax())
        p = torch.softmax(logits / self.temperature, -1)
        return int(torch.multinomial(p, 1, generator=self.rng))

    def next_frame_logits(self, action: int | None = None) -> torch.Tensor:
        """Frame-head logits (S, vocab) of I_{t+1} after the last stepped frame, for ``action``
        (default: the action taken)."""
        if not self.history:
            raise RuntimeError("step() a frame before predicting the next one")
        m, L = self.model, self.model.layout
        with torch.inference_mode(), autocast("cpu", self.precision):
            if action is not None and int(action) != int(self.history[-1]["action"]):
                a_out = self.stream.redo_action(m.embed_action(torch.tensor(int(action)).view(1, 1))[0])[None]
            else:
                if "A" not in self.out:
                    self.out["A"] = self.stream.complete()[None]
                a_out = self.out["A"]
            h = torch.cat([self.out["C"], self.out["PG"][:, :, :L.goal - L.pose], a_out], 2)  # C, P, A
            return m.frame_logits(h)[0, -1].float()

    def next_frame_tokens(self, action: int | None = None) -> torch.Tensor:
        """Predicted tokens (S,) of I_{t+1} (greedy) for ``action`` (default: the action taken)."""
        return self.next_frame_logits(action).argmax(-1)

    # -- reference -------------------------------------------------------------------------
    def recompute(self) -> dict:
        """Logits at the last step from one full forward over the whole history, no cache (the
        same sliding temporal window, as a banded mask): the reference streaming must equal."""
        batch = {k: torch.stack([h[k] for h in self.history])[None] for k in self.history[0]}
        with torch.inference_mode(), autocast("cpu", self.precision):
            logits = self.model.heads(self.model.encode(self.model.embed(batch), max_context=self.window))
        return {k: v[0, -1].float() for k, v in logits.items()}

    def recompute_step(self) -> dict:
        """The last step as an agent without the cache computes it: a forward over the whole
        history with frame t's pose and action as placeholders → pose head at t; a second
        forward with p_t in place → action head at t. The baseline `entl bench agent` times."""
        batch = {k: torch.stack([h[k] for h in self.history])[None] for k in self.history[0]}
        m, last = self.model, slice(-1, None)
        blind = {**batch, "pose": batch["pose"].clone(), "action": batch["action"].clone()}
        blind["pose"][0, -1], blind["action"][0, -1] = _ORIGIN, 0
        with torch.inference_mode(), autocast("cpu", self.precision):
            h = m.encode(m.embed(blind), max_context=self.window)[:, last]
            pose = m.pose_logits(h[:, :, :m.layout.pose])
            h = m.encode(m.embed({**batch, "action": blind["action"]}), max_context=self.window)[:, last]
            action = m.action_logits(h[:, :, :m.layout.action])
        return {"pose": pose[0, -1].float(), "action": action[0, -1].float()}


POSE_WINDOW = 4  # bins either side of the pose head's mode that its expected value spans
# bins either side of a motion hypothesis where the head's mass is counted (x/y) and where its
# correction is read (x/y, θ): a stochastic step is off by ~0.03 m (0.3 bins), a turn by 2° (0.6)
HYPOTHESIS_BINS, CORRECTION_BINS = 1, (2, 2, 3)
# the default of StreamingPolicy's head_weight: on the dev episode sets (val, seeds 1-3) the
# demo's model navigated better with 0 than with the head alone (PointNav 0.50 vs 0.42 over 60
# episodes) and localized no worse (stochastic motion, 40 trajectories: 0.385 vs 0.404 m; dead
# reckoning 0.386 m)
HEAD_WEIGHT = 0.0


def odometry_delta(action: int, heading_bins: float) -> np.ndarray:
    """The commanded motion of ``action`` from heading ``heading_bins``, in bins (x, y, θ)."""
    from entl.envs.world import MOVE_AHEAD, MOVE_BACK, ROTATE_LEFT, ROTATE_RIGHT, STEP, TURN

    th = np.radians(heading_bins * tk.HEADING_BIN_DEG)
    if action in (MOVE_AHEAD, MOVE_BACK):
        s = (STEP if action == MOVE_AHEAD else -STEP) / tk.POS_BIN_M
        return np.array([s * np.cos(th), s * np.sin(th), 0.0])
    if action in (ROTATE_LEFT, ROTATE_RIGHT):
        return np.array([0.0, 0.0, (TURN if action == ROTATE_LEFT else -TURN) / tk.HEADING_BIN_DEG])
    return np.zeros(3)


def _bins(i: int, centre: float, half: int) -> torch.Tensor:
    n = tk.HEADING_BINS if i == 2 else tk.POS_BINS
    k = torch.arange(-half, half + 1) + int(round(centre))
    return k % n if i == 2 else k.clamp(0, n - 1)


def _expected(lg: torch.Tensor, i: int, centre: float, half: int) -> float:
    """The head's expected bin over ``centre ± half`` (θ: unwrapped next to ``centre``)."""
    idx = _bins(i, centre, half)
    p = torch.softmax(lg[idx], 0)
    return round(centre) + float((p * torch.arange(-half, half + 1, dtype=p.dtype)).sum())


def _wrap(delta: float) -> float:
    n = tk.HEADING_BINS
    return (delta + n / 2) % n - n / 2  # the shorter way round


def advance_estimate(estimate: torch.Tensor, logits: torch.Tensor, prev_tokens: torch.Tensor,
                     action: int | None = None, head_weight: float = 1.0,
                     heading_weight: float | None = None) -> torch.Tensor:
    """The own pose after one more step, in fractional bins (x, y, θ) (float64, θ unwrapped).

    The pose head predicts the bin of p_t given the bin of p_{t-1}. Fed its own argmax, rounding
    compounds: a 0.25 m step at 30° moves 2.17 bins forward, which rounds to 2 every step, so
    the estimate falls 0.017 m short per step; a 30° turn (8.33 bins) rounds to 28.8°. Trained
    on true bins, whose fractional offsets are spread evenly, the head's expected value moves by
    the true motion on average. So the estimate advances by the expected bin minus the bin it
    was given, and the bin fed back is the estimate's.

    Without ``action`` (or with ``head_weight`` 1) that expected bin is taken over the mode's
    ±``POSE_WINDOW`` bins: the head alone. With the action taken at t-1, the head instead
    decides between what the action can have done — moved by its nominal size, or, for a move,
    not at all (blocked by a wall) — by its probability mass near each, and the estimate
    advances by that motion plus ``head_weight`` × the head's correction to it (``heading_weight``
    for θ, by default the same; its expected
    bin near the motion). A head reads its motion to about 0.02 m a step, against none at all
    for the commanded motion where moves are exact; where they are noisy, the head's
    correction is what the images add to dead reckoning.
    """
    lg = [logits[i, :n].double() for i, n in enumerate((tk.POS_BINS, tk.POS_BINS, tk.HEADING_BINS))]
    given = [float(v) for v in prev_tokens[:3]]
    weights = (head_weight, head_weight, head_weight if heading_weight is None else heading_weight)
    if action is None or min(weights) >= 1:
        head = []
        for i in range(3):
            d = _expected(lg[i], i, float(lg[i].argmax()), POSE_WINDOW) - given[i]
            head.append(_wrap(d) if i == 2 else d)
        return estimate + torch.tensor(head, dtype=torch.float64)
    nominal = odometry_delta(int(action), float(estimate[2]))
    motions = [nominal]
    if nominal[:2].any():
        motions.append(np.zeros(3))  # blocked

    p = [torch.softmax(lg[i], 0) for i in (0, 1)]

    def mass(m):  # the head's probability that x and y lie near the motion's end
        return np.prod([float(p[i][_bins(i, given[i] + m[i], HYPOTHESIS_BINS)].sum()) for i in (0, 1)])

    motion = max(motions, key=mass)
    out = motion.copy()
    for i in range(3):
        d = _expected(lg[i], i, given[i] + motion[i], CORRECTION_BINS[i]) - given[i]
        out[i] += weights[i] * ((_wrap(d - motion[i])) if i == 2 else d - motion[i])
    return estimate + torch.from_numpy(out)


def estimate_tokens(estimate: torch.Tensor) -> torch.Tensor:
    """Pose tokens (3,) of a fractional-bin estimate: nearest bins, θ wrapped."""
    r = estimate.round().long()
    return torch.stack([r[0].clamp(0, tk.POS_BINS - 1), r[1].clamp(0, tk.POS_BINS - 1), r[2] % tk.HEADING_BINS])


def _long(x) -> torch.Tensor:
    return x.long() if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x), dtype=torch.long)


_START_POSE, _START_ACTION = torch.tensor(START_POSE), torch.tensor(START_ACTION)
_ORIGIN = torch.tensor([tk.ORIGIN_BIN, tk.ORIGIN_BIN, 0])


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
        self.source = None  # what evaluation results record of it (from_checkpoint: its checkpoint and settings)

    @classmethod
    def from_checkpoint(cls, run: str | Path, *, pose_sensor: str = "none", temperature: float = 0.0,
                        seed: int = 0, precision: str = "fp32", tokenizer: str | None = None,
                        head_weight: float | None = None, heading_weight: float | None = None,
                        stop_gate: float | None = None) -> Agent:
        """Load ``RUN/last.pt`` (a directory or the checkpoint file itself) and its tokenizer."""
        from entl.tokenizer import Tokenizer
        from entl.train.checkpoint import load_checkpoint

        run = Path(run)
        path = run / "last.pt" if run.is_dir() else run
        if not path.exists():
            what = holds(run)
            if what is not None:  # a dataset, or a run not yet checkpointed: no advice to train into it
                raise EntlError(f"{run} holds {what}, not a trained ENTL model (no {path.name}); give the directory "
                                "of a run of `entl train`")
            raise EntlError(f"no trained ENTL run at {run} (expected {path}); train one with `entl train --out {run}`")
        state = load_checkpoint(path, resume=False)
        try:
            config = ENTLConfig.from_dict(state["config"])
            model = ENTL(config)
            model.load_weights(state["model"])
        except Exception as exc:
            raise EntlError(f"{path} does not hold a compatible ENTL model ({type(exc).__name__}: {exc}); "
                            f"retrain it with this version of entl") from exc
        tok_path = run_tokenizer(run, tokenizer, state["train_config"].get("tokenizer"))
        # fp32 decoding: the future-frame SSIM then does not depend on whether the CPU runs bf16
        # (tokens are encoded in fp32 either way)
        tok = Tokenizer.load(tok_path, precision="fp32")
        check_run_tokenizer(run, tok_path, tok, state)
        if tok.vocab_size != config.vocab_size or math.prod(tok.grid) != config.image_tokens:
            raise EntlError(f"tokenizer {tok_path} ({tok.vocab_size} codes, grid {tok.grid}) does not match the model "
                            f"({config.vocab_size} codes, {config.image_tokens} tokens)")
        if config.frame_features and tok.latent_dim != config.frame_features:
            raise EntlError(f"{run} reads {config.frame_features} features per image token but the latents of "
                            f"tokenizer {tok_path} have {tok.latent_dim}")
        # a predicted frame, known by its tokens only, enters as the encoder's latents of its decoded
        # image: the space the model was trained in. Its codebook vectors lie elsewhere (on the cpu study's
        # val frames: cosine -0.01 to the true latents, a quarter of their norm; these: cosine 0.99)
        token_features = ((lambda tokens: tok.latents(tok.decode(tokens.view(1, *tok.grid)))[0]
                           .reshape(config.image_tokens, -1)) if config.frame_features else None)
        policy = StreamingPolicy(model, temperature=temperature, seed=seed, precision=precision,
                                 head_weight=head_weight, token_features=token_features,
                                 heading_weight=heading_weight, stop_gate=stop_gate)
        name = f"entl:{run.name}" + (f"+T{temperature:g}" if temperature > 0 else "")
        if head_weight is not None and head_weight != HEAD_WEIGHT:
            name += f"+hw{head_weight:g}"
        if heading_weight is not None:
            name += f"+thw{heading_weight:g}"
        if stop_gate is not None:
            name += f"+gate{stop_gate:g}"
        agent = cls(policy, tok, pose_sensor=pose_sensor, name=name)
        agent.source = agent_source(path, state["step"], tok, temperature=temperature, precision=precision,
                                    head_weight=head_weight, heading_weight=heading_weight, stop_gate=stop_gate)
        return agent

    # -- env-facing API ----------------------------------------------------------------------
    def reset(self, goal=None, task: str | None = None, start_pose=None) -> None:
        """Start an episode. ``goal``: PointNav offset (forward, left) m in the start frame, an
        ObjectNav category index, or None (no task: watching only). ``start_pose``: world pose,
        only read with ``pose_sensor="gt"``."""
        category = None
        if goal is None:
            tokens = tk.no_goal()
        elif (task or ("objectnav" if np.ndim(goal) == 0 else "pointnav")) == "objectnav":
            category = int(goal)
            tokens = tk.objectnav_goal(category)
        else:
            tokens = tk.pointnav_goal(np.asarray(goal, float))
        self.policy.reset(tokens, category)
        self.start_pose = None if start_pose is None else np.asarray(start_pose, float)[:3]

    def encode(self, rgb: np.ndarray) -> torch.Tensor:
        return self.tokenizer.encode(np.asarray(rgb)[None])[0].reshape(-1)

    def frame_features(self, rgb: np.ndarray) -> torch.Tensor | None:
        """Features (N, S, F) of frames (N, H, W, 3) for a model that reads them, else None."""
        if not self.policy.model.config.frame_features:
            return None
        z = self.tokenizer.latents(np.asarray(rgb))
        return z.reshape(len(z), -1, z.shape[-1])

    def act(self, obs, pose=None, action: int | None = None) -> int:
        """One step: ``obs`` is the env observation (or an RGB array). ``pose`` (world) is read only
        with ``pose_sensor="gt"``; ``action`` forces the action (observer mode, e.g. localization)."""
        rgb = obs["rgb"] if isinstance(obs, dict) else obs
        pose_tokens = None
        if self.pose_sensor == "gt":
            if pose is None or self.start_pose is None:
                raise ValueError("pose_sensor='gt' needs the true pose and the start pose")
            pose_tokens = tk.pose_tokens(np.asarray(pose, float)[None, :3], origin=self.start_pose)[0]
        feats = self.frame_features(np.asarray(rgb)[None])
        return self.policy.step(self.encode(rgb), pose_tokens, action, None if feats is None else feats[0],
                                rgb=rgb if self.policy.model.config.reads_rgb else None)

    def pose(self) -> np.ndarray:
        """The agent's pose estimate at its last step: (forward, left m, θ°) in the start frame
        (the true pose's bin centres with ``pose_sensor="gt"``)."""
        e = self.policy.estimate.numpy()
        return np.array([(e[0] - tk.ORIGIN_BIN) * tk.POS_BIN_M, (e[1] - tk.ORIGIN_BIN) * tk.POS_BIN_M,
                         (e[2] * tk.HEADING_BIN_DEG) % 360.0])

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
        self.source = None if agent.source is None else {**agent.source, "pose_sensor": agent.pose_sensor}

    def seed_episode(self, seed: int) -> None:
        self.agent.policy.rng.manual_seed(seed)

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
