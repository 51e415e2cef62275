"""Run an agent on a fixed, seeded episode set and score it.

Episode ``i`` of the set ``(split, seed)`` always resets the env with the same seed
(``entl.envs.tasks.episode_seed``), so every agent, run and machine sees the same houses,
starts and goals. An agent that samples its actions (``seed_episode(seed)``) has its draws
seeded from the same episode seed, so an episode's result does not depend on the episodes
before it.

Besides the scores, each episode's ``outcome`` says how it ended — ``success``, ``stopped``
(Stop away from the goal) or ``timeout`` (out of steps) — with its ``blocked_moves`` (moves
that left the agent where it was: a wall or an object in the way). An agent that times out
with most of its moves blocked is pressing into a wall, not exploring. With ``maps`` set, each
episode's top-down map (path, blocked moves, goal, frames along the way) is drawn there too.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from entl.envs.tasks import TASKS, episode_seed, make_env
from entl.errors import check_choice
from entl.eval.metrics import mean_ci, spl_terms, wilson_interval


def evaluate(agent, task: str, split: str = "val", episodes: int = 30, seed: int = 0, noise: str = "none",
             resolution: int = 64, progress: bool = True, max_steps: int | None = None,
             maps: str | Path | None = None) -> dict:
    """Success, SPL and distance to goal at stop of ``agent`` on ``episodes`` episodes; with
    ``maps``, one map per episode in that directory (``{task}-{split}-{i:03d}-{outcome}.png``)."""
    check_choice("task", task, TASKS)
    from tqdm import tqdm

    from entl.envs.world import MOVE_AHEAD, MOVE_BACK  # MiniWorld: loaded only to evaluate

    env = make_env(task, split=split, seed=None, resolution=resolution, noise=noise,
                   **({"max_steps": max_steps} if max_steps else {}))
    if maps is not None:
        maps = Path(maps)
        maps.mkdir(parents=True, exist_ok=True)
    rows = []
    started = time.time()
    for i in tqdm(range(episodes), desc=f"eval {getattr(agent, 'name', 'agent')} {task}/{split}",
                  unit="ep", disable=not progress, dynamic_ncols=True):
        obs, info = env.reset(seed=episode_seed(split, seed, i))
        if hasattr(agent, "seed_episode"):  # a sampling agent's draws: a function of the episode alone
            agent.seed_episode(episode_seed(split, seed, i))
        agent.reset(env, obs, info)
        steps = moves = blocked = 0
        trace = {"rgb": [obs["rgb"]], "path": [env.world.agent_xz()], "blocked": []} if maps else None
        while True:
            action, travelled = agent.act(obs, info), float(info.get("path_length", 0.0))
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            if action in (MOVE_AHEAD, MOVE_BACK):
                moves += 1
                stuck = float(info["path_length"]) == travelled  # MiniWorld leaves a blocked agent in place
                blocked += stuck
                if trace and stuck:
                    trace["blocked"].append(env.world.agent_xz())
            if trace:
                trace["rgb"].append(obs["rgb"])
                trace["path"].append(env.world.agent_xz())
            if terminated or truncated:
                break
        outcome = "success" if info["success"] else ("stopped" if terminated else "timeout")
        if trace:
            _draw_map(env, trace, maps / f"{task}-{split}-{i:03d}-{outcome}.png",
                      f"{task} {split} episode {i} (house {env.house}): {outcome} after {steps} steps, "
                      f"{blocked} of {moves} moves blocked")
        rows.append({"episode": i, "house": int(env.house), "success": bool(info["success"]),
                     "shortest_path_length": float(info["shortest_path_length"]),
                     "path_length": float(info["path_length"]),
                     "distance_to_goal": _distance(info["geodesic_distance"]), "steps": steps,
                     "outcome": outcome, "moves": moves, "blocked_moves": blocked})
    env.close()
    s = np.array([r["success"] for r in rows], float)
    terms = spl_terms(s, [r["shortest_path_length"] for r in rows], [r["path_length"] for r in rows])
    for r, t in zip(rows, terms):
        r["spl"] = float(t)
    sr, sr_ci = mean_ci(s)
    sp, sp_ci = mean_ci(terms)
    # at the stop: over the episodes that called Stop (a timeout never stopped); at the end: over
    # every episode (Habitat's "distance to goal"); each over the episodes whose position has a
    # path on the grid, the others counted
    stopped = [r for r in rows if r["outcome"] != "timeout"]
    at_stop = [r["distance_to_goal"] for r in stopped if r["distance_to_goal"] is not None]
    at_end = [r["distance_to_goal"] for r in rows if r["distance_to_goal"] is not None]
    dist, dist_ci = mean_ci(at_stop) if at_stop else (float("nan"), float("nan"))
    end, end_ci = mean_ci(at_end) if at_end else (float("nan"), float("nan"))
    return {
        "task": task, "split": split, "agent": getattr(agent, "name", str(agent)),
        "agent_source": getattr(agent, "source", None), "noise": noise,
        "seed": seed, "episodes": len(rows), "resolution": resolution, "max_steps": env.max_steps,
        "success": sr, "success_ci95": sr_ci, "success_wilson95": list(wilson_interval(int(s.sum()), len(s))),
        "spl": sp, "spl_ci95": sp_ci,
        "distance_to_goal": dist, "distance_to_goal_ci95": dist_ci,
        "no_path_at_stop": len(stopped) - len(at_stop),
        "distance_to_goal_end": end, "distance_to_goal_end_ci95": end_ci, "no_path_at_end": len(rows) - len(at_end),
        "mean_steps": float(np.mean([r["steps"] for r in rows])),
        "outcomes": {k: sum(r["outcome"] == k for r in rows) for k in OUTCOMES},
        "pinned_timeouts": sum(pinned(r) for r in rows),
        "blocked_move_fraction": sum(r["blocked_moves"] for r in rows) / max(1, sum(r["moves"] for r in rows)),
        "seconds": round(time.time() - started, 2),
        "per_episode": rows,
    }


OUTCOMES = ("success", "stopped", "timeout")
PINNED = 0.75  # a timeout with at least this share of its moves blocked was pressing into a wall


def pinned(row: dict) -> bool:
    """Whether an episode ran out of steps pressing into a wall or an object: ``PINNED`` of its
    moves or more were blocked (the rest of the timeouts turn in place or search)."""
    return row["outcome"] == "timeout" and row["blocked_moves"] >= PINNED * max(1, row["moves"])


def _draw_map(env, trace: dict, path: Path, title: str) -> None:
    """The episode on the house's top view: path, blocked moves, the goal (ObjectNav: every
    instance of the category) and frames along the way."""
    from entl.report.figures import rollout_figure

    w = env.world
    goal = env.goal_xz if env.task == "pointnav" else w.object_xz[w.object_category == env.goal_category]
    top, scale = w.render_top_view(w.vis_fb, render_agent=True, return_scale=True)
    rollout_figure(top, scale, np.array(trace["path"]), goal, trace["rgb"], path, title,
                   blocked_xz=np.array(trace["blocked"]).reshape(-1, 2))


def _distance(geodesic: float) -> float | None:
    """Geodesic distance where the episode ended (its Stop, or the step limit); None where the
    agent stands in a pocket that the inflated grid does not connect to the goal (it squeezed
    past an obstacle the grid closes)."""
    return float(geodesic) if np.isfinite(geodesic) else None


def format_table(result: dict) -> str:
    """A short human-readable table of one result."""
    def cell(k):
        v, ci = result[k], result.get(k + "_ci95")
        if v is None or v != v:  # no episode to average (e.g. none stopped: no distance at a stop)
            return "–"
        return f"{v:.3f} ± {ci:.3f}" if ci == ci and ci is not None else f"{v:.3f}"
    w = max(12, len(result["agent"]))
    head = f"{'agent':<{w}} {'task':<10} {'split':<6} {'noise':<10} {'eps':>4}  {'success':<15} {'spl':<15} dist@stop (m)"
    row = (f"{result['agent']:<{w}} {result['task']:<10} {result['split']:<6} {result['noise']:<10} "
           f"{result['episodes']:>4}  {cell('success'):<15} {cell('spl'):<15} {cell('distance_to_goal')}")
    lines = [head, row]
    if "success_wilson95" in result and result["episodes"]:
        lo, hi = result["success_wilson95"]
        lines.append(f"success {round(result['success'] * result['episodes'])} of {result['episodes']}: "
                     f"95% Wilson interval [{lo:.3f}, {hi:.3f}]")
    if "outcomes" in result:  # results written before the outcomes were recorded have none
        o = result["outcomes"]
        stuck = f" ({result['pinned_timeouts']} pinned: {PINNED:.0%} or more of their moves blocked)" \
            if "pinned_timeouts" in result and o["timeout"] else ""
        lines.append(f"failures: {o['stopped']} stopped away from the goal, {o['timeout']} ran out of steps{stuck}; "
                     f"{100 * result['blocked_move_fraction']:.0f}% of all moves were blocked")
    return "\n".join(lines)
