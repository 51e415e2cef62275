"""Localization: how far the agent's own pose estimate is from the truth after 50 steps.

The agent watches an expert trajectory (its frames and the expert's actions) with no pose
sensor, feeding back its own predicted pose, as it does when navigating. The error is the
distance between predicted and true positions at the last step, in the start frame. The
baseline integrates the commanded actions with their nominal sizes (0.25 m, 30°): dead
reckoning, blind to the motion noise and to blocked moves. A second reference, dead reckoning
with a perfect compass, takes each commanded step along the true heading and skips the blocked
ones: under DESIGN §1's motion profile the turns' noise is most of dead reckoning's error, so
this is about how well a localizer does that reads only the heading from its images.
"""

from __future__ import annotations

import numpy as np

from entl.model import tokens as tk

STEPS = 50


def dead_reckoning(actions: np.ndarray, truth: np.ndarray | None = None) -> np.ndarray:
    """Poses (T, 3) (forward, left m, θ°) in the start frame from commanded actions (T-1 used).

    With ``truth``, the true poses (T, 3) in the start frame (:func:`entl.model.tokens.relative_pose`),
    each move goes its commanded length along the true heading, or nowhere where the true
    position did not change (blocked): dead reckoning with a compass and a bump sensor.
    """
    from entl.envs.world import MOVE_AHEAD, MOVE_BACK, ROTATE_LEFT, ROTATE_RIGHT, STEP, TURN

    x = y = th = 0.0
    out = [(x, y, th)]
    for t, a in enumerate(actions[:-1]):
        if truth is not None:
            th = float(truth[t, 2])
        if a in (MOVE_AHEAD, MOVE_BACK):
            s = STEP if a == MOVE_AHEAD else -STEP
            if truth is not None and np.hypot(*(truth[t + 1, :2] - truth[t, :2])) < 1e-3:
                s = 0.0
            x += s * np.cos(np.radians(th))
            y += s * np.sin(np.radians(th))
        elif a == ROTATE_LEFT:
            th += TURN
        elif a == ROTATE_RIGHT:
            th -= TURN
        if truth is not None:
            th = float(truth[t + 1, 2])
        out.append((x, y, th % 360.0))
    return np.array(out)


def _std(x) -> float:
    """The sample standard deviation (as the intervals use), NaN for fewer than two."""
    return float(np.std(x, ddof=1)) if len(x) > 1 else float("nan")


def evaluate_localization(agent, split: str = "val", episodes: int = 20, seed: int = 0,
                          noise: str = "stochastic", steps: int = STEPS, progress: bool = True,
                          resolution: int | None = None) -> dict:
    """``resolution``: of the rendered tours (default: the agent's tokenizer's, 64 for an agent without one)."""
    from tqdm import tqdm

    from entl.eval.metrics import mean_ci
    from entl.eval.trajectories import expert_trajectories

    errs, dr_errs, compass_errs = [], [], []
    tok = getattr(agent, "tokenizer", None)
    trajs = expert_trajectories("localization", split, episodes, steps, seed=seed, noise=noise,
                                resolution=resolution or (tok.resolution if tok is not None else 64))
    for traj in tqdm(trajs, total=episodes, desc=f"eval localization/{split}", unit="traj", disable=not progress):
        truth = tk.relative_pose(traj["pose"])               # (T, 3) in the start frame
        agent.reset(None, start_pose=traj["pose"][0])
        for t in range(len(traj["action"])):
            agent.act(traj["rgb"][t], pose=traj["pose"][t], action=int(traj["action"][t]))
        est = agent.pose()
        errs.append(float(np.hypot(*(est[:2] - truth[-1, :2]))))
        dr = dead_reckoning(traj["action"])
        dr_errs.append(float(np.hypot(*(dr[-1, :2] - truth[-1, :2]))))
        compass = dead_reckoning(traj["action"], truth)
        compass_errs.append(float(np.hypot(*(compass[-1, :2] - truth[-1, :2]))))
    m, ci = mean_ci(errs)
    dm, dci = mean_ci(dr_errs)
    cm, cci = mean_ci(compass_errs)
    return {"task": "localization", "split": split, "noise": noise, "seed": seed, "episodes": len(errs), "steps": steps,
            "agent": getattr(agent, "name", "agent"), "agent_source": getattr(agent, "source", None),
            "error_mean": m, "error_ci95": ci, "error_std": _std(errs),
            "dead_reckoning_error_mean": dm, "dead_reckoning_error_ci95": dci,
            "dead_reckoning_error_std": _std(dr_errs),
            "compass_error_mean": cm, "compass_error_ci95": cci, "compass_error_std": _std(compass_errs),
            "per_episode": [{"error": e, "dead_reckoning_error": d, "compass_error": c}
                            for e, d, c in zip(errs, dr_errs, compass_errs)]}
