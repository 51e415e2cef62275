"""Streaming agents for the baselines, with the evaluation harness's protocol.

Each step encodes only the new frame with the run's tokenizer, then

* ``il-lstm`` (:class:`LSTMPolicy`) runs one LSTM step from the state it kept, so a step costs
  the same at t = 10 and t = 500 and equals a full forward over the episode's history
  (:meth:`LSTMPolicy.recompute`, checked by the tests);
* ``decision-transformer`` (:class:`DTPolicy`) runs the causal transformer over the last
  ``window`` steps (its trained context; older steps slide out), the current step's action
  token a placeholder the causal mask keeps out of the action read at its frame token.

Actions are greedy unless a temperature is given. A baseline sees ``obs`` only (the frame and
the goal), never ``info`` or the env's internals. A ``ppo`` run (an SB3 model on raw frames, no
tokenizer) loads through :func:`entl.baselines.ppo.load_ppo`, which :func:`load_baseline` calls.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import torch

from entl.baselines.models import KINDS, NO_ACTION, BaselineConfig, build_model
from entl.errors import EntlError
from entl.model import tokens as tk
from entl.rundir import agent_source, check_run_tokenizer, run_kind, run_tokenizer


class _Policy:
    """Shared parts: goal, action choice (greedy or seeded sampling), last logits."""

    def __init__(self, model, temperature: float = 0.0, seed: int = 0):
        self.model = model.eval().requires_grad_(False)
        self.window = model.config.window
        self.temperature = float(temperature)
        self.rng = torch.Generator().manual_seed(seed)
        self.reset(tk.no_goal())

    def _goal(self, goal_tokens) -> torch.Tensor:
        goal = torch.as_tensor(np.asarray(goal_tokens), dtype=torch.long).view(1, 1, tk.GOAL_LEN)
        n = self.model.config.num_categories  # the goal embedding clamps: category n would read as n - 1
        if int(goal[0, 0, 0]) == tk.TASK_OBJECTNAV and not 0 <= int(goal[0, 0, 1]) < n:
            raise ValueError(f"ObjectNav goal category {int(goal[0, 0, 1])} is out of range: the model knows "
                             f"{n} categories (0-{n - 1}); give a goal among them, or train on data whose "
                             "houses hold that category")
        return goal

    def _choose(self, logits: torch.Tensor) -> int:
        if self.temperature <= 0:
            return int(logits.argmax())
        p = torch.softmax(logits / self.temperature, -1)
        return int(torch.multinomial(p, 1, generator=self.rng))


class LSTMPolicy(_Policy):
    """Token-level streaming IL-LSTM: ``reset(goal_tokens)``, then ``step(image_tokens) -> action``."""

    def reset(self, goal_tokens) -> None:
        self.goal = self._goal(goal_tokens)
        self.state = None
        self.prev_action = NO_ACTION
        self.history: list[dict] = []  # per step: the inputs (for recompute)
        self.last: dict = {}

    def step(self, image_tokens, action: int | None = None) -> int:
        """Consume frame t; return a_t (or take ``action`` as given)."""
        frame = {"image": torch.as_tensor(np.asarray(image_tokens), dtype=torch.long).view(1, 1, -1),
                 "goal": self.goal, "prev_action": torch.tensor([[self.prev_action]])}
        with torch.inference_mode():
            logits, self.state = self.model(frame, self.state)
        self.last["action_logits"] = lg = logits[0, -1].float()
        a = self._choose(lg) if action is None else int(action)
        self.history.append(frame)
        self.prev_action = a
        return a

    def recompute(self) -> dict:
        """Logits at the last step from one forward over the whole history from a zero state."""
        batch = {k: torch.cat([h[k] for h in self.history], 1) for k in self.history[0]}
        with torch.inference_mode():
            logits, _ = self.model(batch)
        return {"action": logits[0, -1].float()}


class DTPolicy(_Policy):
    """Token-level Decision Transformer over a sliding context of the last ``window`` steps."""

    def reset(self, goal_tokens) -> None:
        self.goal = self._goal(goal_tokens)
        self.steps: deque = deque(maxlen=self.window)  # per step: image (S,), goal (3,), action ()
        self.last = {}

    def step(self, image_tokens, action: int | None = None) -> int:
        self.steps.append({"image": torch.as_tensor(np.asarray(image_tokens), dtype=torch.long).view(-1),
                           "goal": self.goal.view(-1), "action": torch.tensor(NO_ACTION)})
        batch = {k: torch.stack([s[k] for s in self.steps])[None] for k in ("image", "goal", "action")}
        with torch.inference_mode():
            out = self.model(batch)
        self.last["action_logits"] = lg = out["action"][0, -1].float()
        a = self._choose(lg) if action is None else int(action)
        self.steps[-1]["action"] = torch.tensor(a)
        return a


POLICIES = {"il-lstm": LSTMPolicy, "decision-transformer": DTPolicy}


class BaselineAgent:
    """A baseline in the harness: ``reset(env, obs, info)``, ``act(obs, info) -> action``, ``name``.

    Reads only ``obs``: ``obs["goal"]`` at reset (PointNav offset (forward, left) m, or an
    ObjectNav category) and ``obs["rgb"]`` each step.
    """

    def __init__(self, policy: _Policy, tokenizer, task: str, name: str):
        if task not in ("pointnav", "objectnav"):
            raise ValueError(f"unknown task {task!r}; valid: pointnav, objectnav")
        self.policy, self.tokenizer, self.task, self.name = policy, tokenizer, task, name

    def seed_episode(self, seed: int) -> None:
        self.policy.rng.manual_seed(seed)

    def reset(self, env, obs, info) -> None:
        goal = obs["goal"]
        tokens = tk.objectnav_goal(int(goal)) if self.task == "objectnav" else tk.pointnav_goal(np.asarray(goal, float))
        self.policy.reset(tokens)

    def encode(self, rgb: np.ndarray) -> torch.Tensor:
        return self.tokenizer.encode(np.asarray(rgb)[None])[0].reshape(-1)

    def act(self, obs, info=None) -> int:
        return self.policy.step(self.encode(obs["rgb"]))


def load_baseline(run: str | Path, task: str, *, seed: int = 0, pose_sensor: str = "none", temperature: float = 0.0,
                  tokenizer: str | None = None) -> BaselineAgent:
    """The agent of a baseline run (``RUN/last.pt`` or the checkpoint file itself) and its tokenizer."""
    if run_kind(run) == "ppo":
        from entl.baselines.ppo import load_ppo

        return load_ppo(run, task, seed=seed, pose_sensor=pose_sensor, temperature=temperature, tokenizer=tokenizer)
    from entl.tokenizer import Tokenizer
    from entl.train.checkpoint import load_checkpoint

    if pose_sensor != "none":
        raise ValueError(f"--pose-sensor {pose_sensor} is for ENTL runs; the baselines have no pose input")
    run = Path(run)
    path = run / "last.pt" if run.is_dir() else run
    if not path.exists():
        raise EntlError(f"no trained baseline at {run} (expected {path}); train one with "
                        f"`entl baseline train --kind il-lstm --out {run} ...`")
    state = load_checkpoint(path, resume=False)
    kind = state.get("kind")
    if kind not in KINDS:
        raise EntlError(f"{path} is not a baseline checkpoint (kind {kind!r}; valid: {', '.join(KINDS)}); "
                        "evaluate an ENTL run through `entl eval` with its run directory")
    try:
        config = BaselineConfig.from_dict(state["config"])
        model = build_model(config)
        model.load_state_dict(state["model"])
    except Exception as exc:
        raise EntlError(f"{path} does not hold a compatible {kind} model ({type(exc).__name__}: "
                        f"{str(exc).splitlines()[0][:160]}); retrain it with this version of entl") from exc
    tok_path = run_tokenizer(run, tokenizer, state["train_config"].get("tokenizer"))
    tok = Tokenizer.load(tok_path)
    check_run_tokenizer(run, tok_path, tok, state)
    h, w = tok.grid
    if tok.vocab_size > config.vocab_size or h * w != config.image_tokens:
        raise EntlError(f"tokenizer {tok_path} ({tok.vocab_size} codes, grid {tok.grid}) does not match the model "
                        f"({config.vocab_size} codes, {config.image_tokens} tokens); pass the run's own --tokenizer")
    policy = POLICIES[kind](model, temperature=temperature, seed=seed)
    name = f"{kind}:{(run if run.is_dir() else run.parent).name}" + (f"+T{temperature:g}" if temperature > 0 else "")
    agent = BaselineAgent(policy, tok, task, name=name)
    agent.source = agent_source(path, state["step"], tok, temperature=temperature)
    return agent
