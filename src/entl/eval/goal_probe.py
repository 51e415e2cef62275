"""Does an ENTL policy's Stop depend on the ObjectNav goal? ``entl eval --task goal-probe``.

ObjectNav success alone cannot tell an agent that finds its goal from one that stops at the
first object it sees. This probe asks the model directly, on the run's validation tours: at a
state where exactly one category is in view (a valid ObjectNav goal state), P(Stop) with the
goal set to that category, against P(Stop) with the goal set to a category seen nowhere in the
window. The goal token is replaced at every step of the window (an episode has one goal), the
frames, poses and actions are the tour's. A policy that reads its goal stops in the first case
and not in the second; one that ignores it gives both the same probability.

A third case asks whether the Stop reads the goal's history: the goal is the absent category at
the steps before the state and the category in view from it on, as hindsight relabelling gives
an incidental stop (a goal for that frame alone). Evaluation never changes the goal, so what a
policy stops for here and not with the goal held throughout (the change cue) is a shortcut
training offered; it is exactly 0 for a model whose goal slots see only their own frame
(``ENTLConfig.goal_history`` off).

One state per window (the first with a single category in view), windows evenly spaced over
the tours, the absent category drawn by a seeded generator: the same states for every run on
the same data. The interval of the difference is a paired Student-t interval over the states.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from entl.errors import EntlError
from entl.eval.metrics import mean_ci
from entl.model import tokens as tk


def probe_states(visible: np.ndarray, starts: np.ndarray, window: int, rng: np.random.Generator):
    """(window index, step, category in view, absent category) per window that has a state with
    one category in view and some category not in view anywhere in it."""
    out = []
    for w, s in enumerate(starts):
        vis = visible[s:s + window]
        single = np.flatnonzero(vis.sum(1) == 1)
        absent = np.flatnonzero(~vis.any(0))
        if len(single) and len(absent):
            t = int(single[0])
            out.append((w, t, int(np.flatnonzero(vis[t])[0]), int(rng.choice(absent))))
    return out


def stop_probabilities(model, batch: dict, steps, categories, before=None) -> np.ndarray:
    """P(Stop) at ``steps[i]`` of window i of ``batch`` with ObjectNav goal ``categories[i]``
    (``before``: another goal category for the steps before ``steps[i]``)."""
    import torch

    goal = torch.zeros_like(batch["goal"])
    goal[..., 0] = tk.TASK_OBJECTNAV
    goal[..., 1] = torch.as_tensor(categories).view(-1, 1)
    if before is not None:
        earlier = torch.arange(goal.shape[1])[None, :] < torch.as_tensor(steps)[:, None]
        goal[..., 1] = torch.where(earlier, torch.as_tensor(before).view(-1, 1), goal[..., 1])
    with torch.inference_mode():
        logits = model({**batch, "goal": goal}).logits["action"].float()
    p = torch.softmax(logits[torch.arange(len(steps)), torch.as_tensor(steps)], -1)[:, tk.STOP]
    return p.numpy()


def goal_probe(model, windows, *, n_windows: int = 200, seed: int = 0, batch_size: int = 16,
               progress: bool = False) -> dict:
    """The probe over ``n_windows`` evenly spaced windows of ``windows`` (a ``WindowDataset``)."""
    import torch
    from tqdm import tqdm

    pick = np.unique(np.linspace(0, len(windows) - 1, min(n_windows, len(windows))).round().astype(np.int64))
    states = probe_states(windows.visible, windows.starts[pick], windows.window, np.random.default_rng(seed))
    if not states:
        raise EntlError("no window of the validation tours has a state with one object category in view; "
                        "collect longer tours or more of them")
    model.eval()
    in_view, absent, changed = [], [], []
    for a in tqdm(range(0, len(states), batch_size), desc="goal probe", unit="batch", disable=not progress):
        chunk = states[a:a + batch_size]
        items = [windows.window_at(int(pick[w]), np.random.default_rng([seed, int(pick[w])])) for w, *_ in chunk]
        batch = {k: torch.from_numpy(np.stack([it[k] for it in items])) for k in items[0]}
        steps = [t for _, t, _, _ in chunk]
        seen, other = [c for *_, c, _ in chunk], [c for *_, c in chunk]
        in_view += list(stop_probabilities(model, batch, steps, seen))
        absent += list(stop_probabilities(model, batch, steps, other))
        changed += list(stop_probabilities(model, batch, steps, seen, before=other))
    in_view, absent, changed = np.asarray(in_view), np.asarray(absent), np.asarray(changed)
    (p_in, ci_in), (p_out, ci_out), (p_ch, ci_ch) = mean_ci(in_view), mean_ci(absent), mean_ci(changed)
    diff, diff_ci = mean_ci(in_view - absent)
    cue, cue_ci = mean_ci(changed - in_view)
    return {"task": "goal-probe", "split": "val", "seed": seed, "windows": int(len(pick)), "states": int(len(states)),
            "p_stop_goal_in_view": p_in, "p_stop_goal_in_view_ci95": ci_in,
            "p_stop_goal_absent": p_out, "p_stop_goal_absent_ci95": ci_out,
            "stop_goal_dependence": diff, "stop_goal_dependence_ci95": diff_ci,
            "p_stop_goal_changed": p_ch, "p_stop_goal_changed_ci95": ci_ch,
            "stop_change_cue": cue, "stop_change_cue_ci95": cue_ci,
            "share_more_likely_in_view": float(np.mean(in_view > absent))}


def run_goal_probe(run: str | Path, *, tokenizer: str | None = None, n_windows: int = 200, seed: int = 0,
                   progress: bool = True) -> dict:
    """The probe for a training run (its directory, or one of its checkpoints) on the validation
    tours it was trained beside."""
    from entl.agent import Agent
    from entl.agent.agent import run_config
    from entl.train.data import WindowDataset, load_tokens

    run = Path(run)
    train = run_config(run if run.is_dir() else run.parent).get("train", {})
    val = train.get("val_data")
    if not val or not Path(val).exists():
        raise EntlError(f"{run} was trained without --val-data (or {val} is gone): the goal probe reads "
                        "validation tours; train with --val-data DIR")
    agent = Agent.from_checkpoint(run, tokenizer=tokenizer)
    model, tok_path = agent.policy.model, tokenizer or train.get("tokenizer")
    cfg = model.config
    features = [load_tokens(val, tok_path, kind="latents")] if cfg.frame_features else None
    windows = WindowDataset.from_dirs([val], [load_tokens(val, tok_path)], features=features,
                                      rgb=cfg.reads_rgb, window=cfg.window, hst=True)
    result = goal_probe(model, windows, n_windows=n_windows, seed=seed, progress=progress)
    result["agent"] = agent.name
    return result


def format_probe(result: dict) -> str:
    def cell(k):
        ci = result.get(k + "_ci95")
        return f"{result[k]:.3f}" + ("" if ci is None or math.isnan(ci) else f" ± {ci:.3f}")

    return (f"goal probe ({result['states']} states with one category in view): P(Stop) with that category as "
            f"goal {cell('p_stop_goal_in_view')}, with a category not in view {cell('p_stop_goal_absent')}; "
            f"difference {cell('stop_goal_dependence')} (0: the Stop ignores the goal); with the goal changed "
            f"to the category in view at that state {cell('p_stop_goal_changed')}, change cue "
            f"{cell('stop_change_cue')} (0: the Stop does not read the goal's history)")
