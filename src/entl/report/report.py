"""``entl report RUN --out DIR``: evaluate a trained run the paper's way and write report.md.

Every figure comes from ``entl eval`` on fixed episode sets (re-used from ``DIR/eval/*.json``
when a previous report already computed it with the same settings, checkpoint and package
source), beside its baselines:
the random agent and the expert for navigation, dead reckoning for localization, and
repeat-last-frame (raw and tokenized) and the tokenizer's ceiling for frame prediction.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np

from entl.fileio import atomic_write_json, atomic_write_text
from entl.report import figures


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """A digest of the installed package's source: an evaluation from other code is not reused."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _load_cached(out: Path, name: str, settings: dict) -> dict | None:
    """A result saved by an earlier report with the same settings, or None."""
    path, arrays = out / "eval" / f"{name}.json", out / "eval" / f"{name}_examples.npz"
    try:
        saved = json.loads(path.read_text())
        if saved.get("_settings") != settings:
            return None
        # saved with example arrays (older reports: where the file is): without them it is not the same result
        if saved.pop("_examples", arrays.exists()):
            with np.load(arrays) as z:
                n = len({k.split("/")[0] for k in z.files})
                saved["examples"] = [{k: z[f"{i}/{k}"] for k in ("context", "truth", "pred_reseed", "pred_noreseed")}
                                     for i in range(n)]
    except Exception:  # missing, or damaged by a kill (JSON, zip, arrays): evaluated again
        return None
    return saved


def _save_result(out: Path, name: str, settings: dict, result: dict) -> dict:
    """Save ``result`` (its example arrays beside it) for a later report with the same settings to reuse."""
    path, arrays = out / "eval" / f"{name}.json", out / "eval" / f"{name}_examples.npz"
    examples = result.pop("examples", None)
    path.parent.mkdir(parents=True, exist_ok=True)
    if examples:  # the arrays first, the JSON that names them last: a kill leaves no result that looks whole
        tmp = arrays.with_name(arrays.name + ".tmp.npz")
        np.savez_compressed(tmp, **{f"{i}/{k}": v for i, ex in enumerate(examples) for k, v in ex.items()})
        os.replace(tmp, arrays)
    atomic_write_json(path, {**result, "_settings": settings, "_examples": bool(examples)})
    result["_settings"] = settings
    if examples:
        result["examples"] = examples
    return result


def evaluate_run(run: Path, out: Path, episodes: int = 30, seed: int = 0, progress: bool = True,
                 temperature: float = 0.0, workers: int = 1) -> dict:
    """All evaluations of the report, one entry per task (as ``entl eval`` writes them).

    ``temperature`` > 0: the agent's navigation actions are sampled (``pointnav``,
    ``objectnav``), and the greedy agent is reported beside it (``*_greedy``).
    ``workers`` > 1: that many evaluations at a time, each in its own process at one torch
    thread (an evaluation steps one env and one agent, so it keeps about one core busy). Each
    result is saved when it is done, so an interruption loses only the evaluations running."""
    from entl.eval.cli import run_eval

    kw = {"split": "val", "seed": seed, "progress": progress}
    loc_eps = max(5, episodes // 2)
    nav = {"temperature": temperature} if temperature > 0 else {}
    greedy = {"pointnav_greedy": ("pointnav", str(run), episodes, {}),
              "objectnav_greedy": ("objectnav", str(run), episodes, {})} if nav else {}
    plan = {  # the longest first, so that parallel workers end together
        "pointnav": ("pointnav", str(run), episodes, nav),
        **greedy,
        "objectnav": ("objectnav", str(run), episodes, nav),
        "random_pointnav": ("pointnav", "random", episodes, {}),
        "expert_pointnav": ("pointnav", "expert", episodes, {}),
        "expert_objectnav": ("objectnav", "expert", episodes, {}),
        "localization": ("localization", str(run), loc_eps, {"noise": "stochastic"}),
        "localization_head": ("localization", str(run), loc_eps, {"noise": "stochastic", "head_weight": 1.0}),
        "frames": ("frames", str(run), loc_eps, {}),
    }
    mtime = (run / "last.pt").stat().st_mtime if (run / "last.pt").exists() else 0
    results, todo = {}, {}
    for name, (task, agent, n, extra) in plan.items():
        settings = {"task": task, "agent": agent, "episodes": n, "seed": seed, "run_mtime": mtime,
                    "code": code_version(), **extra}
        results[name] = _load_cached(out, name, settings)
        if results[name] is None:
            todo[name] = (settings, (agent, task), {"episodes": n, **kw, **extra})
    if workers <= 1 or len(todo) <= 1:
        for name, (settings, args, kwargs) in todo.items():
            results[name] = _save_result(out, name, settings, run_eval(*args, **kwargs))
    else:
        _evaluate_parallel(out, todo, workers, results, progress)
    return results


def _evaluate_parallel(out: Path, todo: dict, workers: int, results: dict, progress: bool) -> None:
    """``todo``'s evaluations in ``workers`` processes; each result saved and put in ``results`` when done."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from tqdm import tqdm

    from entl.eval.cli import run_eval

    n = min(workers, len(todo))
    # spawn: the children build MiniWorld envs, and a process must never be forked with GL state in it
    with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn")) as pool, \
            tqdm(total=len(todo), desc=f"evaluate, {n} at a time", unit="task", disable=not progress,
                 dynamic_ncols=True) as bar:
        running = {pool.submit(run_eval, *args, **{**kwargs, "progress": False, "threads": 1}): name
                   for name, (_, args, kwargs) in todo.items()}
        try:
            while running:
                done, _ = wait(list(running), return_when=FIRST_COMPLETED)
                for fut in done:
                    name = running.pop(fut)
                    results[name] = _save_result(out, name, todo[name][0], fut.result())
                    bar.set_postfix_str(f"{name} done")
                    bar.update(1)
        except BaseException:  # a failed evaluation or Ctrl-C: start none of those still waiting
            for fut in running:
                fut.cancel()
            # those already running finish anyway (the pool waits for them): their results are kept
            for fut, name in running.items():
                # exception(), not result(): a worker's own failure (its KeyboardInterrupt too) is
                # returned, so the others' results are still kept; a second Ctrl-C here raises
                if not fut.cancelled() and fut.exception() is None:
                    results[name] = _save_result(out, name, todo[name][0], fut.result())
            raise


def _success(x: dict) -> str:
    """Success ± its t-interval, then its Wilson interval (honest at 0 or n of n) where recorded."""
    s = _f(x["success"], x.get("success_ci95"))
    lo_hi = x.get("success_wilson95")
    shown = lo_hi and lo_hi[0] is not None and lo_hi[0] == lo_hi[0]  # null on disk, NaN in memory: no episodes
    return s + (f" [{lo_hi[0]:.2f}, {lo_hi[1]:.2f}]" if shown else "")


def _f(x, ci=None, digits=3):
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return "–"
    s = f"{x:.{digits}f}"
    if ci is not None and ci == ci:
        s += f" ± {ci:.{digits}f}"
    return s


def write_report(run: Path, out: Path, results: dict, extra_figures: dict | None = None,
                 temperature: float = 0.0) -> Path:
    run, out = Path(run), Path(out)
    cfg = json.loads((run / "config.json").read_text()) if (run / "config.json").exists() else {}
    train = cfg.get("train", {})
    from entl.train.checkpoint import checkpoint_step

    # the steps trained, which --stop-at leaves short of the schedule's length (train.steps)
    steps = checkpoint_step(run / "last.pt") or train.get("steps", 0)
    schedule = f" (of a {train['steps']}-step schedule)" if steps and train.get("steps") not in (None, steps) else ""
    seen = steps * train.get("batch_size", 0) * (train.get("window") or cfg.get("model", {}).get("window", 0))
    data_frames = cfg.get("data_frames_used")  # what the run learnt from (--data-frames, --extra-data)
    if data_frames is None and train.get("data") and (Path(train["data"]) / "manifest.json").exists():
        data_frames = json.loads((Path(train["data"]) / "manifest.json").read_text())["frames"]
    fig = {"curves": figures.training_curves(run, out / "training_curves.png")}
    fig.update(extra_figures or {})
    if results.get("frames", {}).get("examples"):
        fig["frames"] = figures.frame_grid(results["frames"]["examples"], out / "future_frames.png")
    r = results
    lines = [f"# ENTL report: `{run}`", "",
             f"Model preset `{train.get('preset', '?')}` ({cfg.get('params', 0) / 1e6:.2f}M parameters), "
             f"{steps or '?'} steps{schedule} of batch {train.get('batch_size', '?')}; "
             f"training data {data_frames or '?'} frames of expert tours (`train` houses), {seen} window frames seen. "
             "Evaluation on unseen `val` houses; every figure is a mean ± 95% interval over episodes "
             "(success also with its 95% Wilson interval [low, high]). "
             f"Written {time.strftime('%Y-%m-%d %H:%M')}.", ""]
    lines += ["## Navigation (paper Tables 1–2)", "",
              "| agent | task | episodes | success | SPL | distance to goal at stop (m) |", "|---|---|---|---|---|---|"]
    ours = f"ENTL (ours), actions sampled at temperature {temperature:g}" if temperature > 0 else "ENTL (ours)"
    expert = "expert (privileged map, upper bound)"
    for key, label in (("pointnav", ours), ("pointnav_greedy", "ENTL, greedy actions"), ("random_pointnav", "random"),
                       ("expert_pointnav", expert), ("objectnav", ours),
                       ("objectnav_greedy", "ENTL, greedy actions"), ("expert_objectnav", expert)):
        if key in r:
            x = r[key]
            lines.append(f"| {label} | {x['task']} | {x['episodes']} | {_success(x)} | "
                         f"{_f(x['spl'], x.get('spl_ci95'))} | {_f(x['distance_to_goal'], x.get('distance_to_goal_ci95'), 2)} |")
    if "localization" in r:
        x = r["localization"]
        lines += ["", f"## Localization ({x['steps']}-step trajectories, `{x['noise']}` motion, no pose sensor)", "",
                  "| method | final position error mean (m) | std (m) |", "|---|---|---|",
                  f"| ENTL (ours) | {_f(x['error_mean'], x['error_ci95'])} | {_f(x['error_std'])} |"]
        if "localization_head" in r:
            h = r["localization_head"]
            lines.append(f"| ENTL, pose head alone | {_f(h['error_mean'], h['error_ci95'])} | {_f(h['error_std'])} |")
        dr = _f(x["dead_reckoning_error_mean"], x["dead_reckoning_error_ci95"])
        lines.append(f"| dead reckoning from commanded actions | {dr} | {_f(x['dead_reckoning_error_std'])} |")
        if "compass_error_mean" in x:
            lines.append(f"| dead reckoning with the true heading, blocked moves known (reference) | "
                         f"{_f(x['compass_error_mean'], x['compass_error_ci95'])} | {_f(x['compass_error_std'])} |")
        lines += ["",
                  "ENTL's estimate advances by each action's commanded motion, or not at all where its pose head "
                  "sees that a move was blocked; the pose head alone integrates the head's own reading of each "
                  "step. Dead reckoning integrates the commanded motion, blind to blocked moves; with the true "
                  "heading it shows what reading the heading alone from the images would be worth."]
    if "frames" in r:
        x = r["frames"]

        def cell(key):  # a mean with its interval where there is one; "–" for a key older results lack
            return _f(x.get(key), x.get(key + "_ci95"))

        def row(label, one, reseeded, open_loop):
            return f"| {label} | {cell(one)} | {cell(reseeded)} | {cell(open_loop)} |"

        lines += ["", f"## Future-frame prediction (SSIM, {x['episodes']} trajectories, context {x['context']} frames)", "",
                  "Over 5 steps the model is reseeded with the true frame at each step, or runs open loop on its own "
                  "predictions; each copy baseline is shown as each rollout has it: the frame just given (reseeded), "
                  "or the last context frame for all five (open loop).", "",
                  "| prediction | 1 step | 5 steps, reseeded (mean) | 5 steps, open loop (mean) |", "|---|---|---|---|",
                  row("ENTL", "ssim_1step", "ssim_5step_reseed", "ssim_5step_noreseed"),
                  row("repeat last frame (raw)", "repeat_last_ssim", "repeat_last_ssim_5step_reseed",
                      "repeat_last_ssim_5step"),
                  row("repeat last frame, tokenized (fair baseline)", "repeat_last_tokenized_ssim",
                      "repeat_last_tokenized_ssim_5step_reseed", "repeat_last_tokenized_ssim_5step"),
                  row("tokenizer reconstruction of the true frame (ceiling)", "tokenizer_ssim", "tokenizer_ssim_5step",
                      "tokenizer_ssim_5step"),
                  "", f"Token accuracy, 1 step: ENTL {_f(x['token_accuracy_1step'])} vs copying the last frame's tokens "
                  f"{_f(x['copy_last_token_accuracy'])}."]
    lines += ["", "## Pictures", ""]
    captions = {"curves": "Training curves: per-head loss, train and validation",
                "rollout": "PointNav rollout: top-down path and first-person frames",
                "frames": "Future frames: truth / predicted (reseeded) / predicted (open loop)",
                "video": "Agent video (first-person, PointNav)"}
    for key, caption in captions.items():
        if fig.get(key):
            lines += [f"**{caption}**", "", f"![{caption}]({Path(fig[key]).name})", ""]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    clean = {k: {kk: vv for kk, vv in v.items() if kk not in ("examples", "per_episode", "_settings")} for k, v in r.items()}
    atomic_write_json(out / "results.json", clean)
    return out / "report.md"


def rollout_media(run: Path, out: Path, seed: int = 0, temperature: float = 0.0) -> dict:
    """One PointNav val episode of the agent: the map figure and a GIF."""
    from entl.agent import Agent
    from entl.envs.tasks import episode_seed, make_env

    agent = Agent.from_checkpoint(run, temperature=temperature, seed=seed)
    env = make_env("pointnav", "val", seed=None)
    try:
        obs, info = env.reset(seed=episode_seed("val", seed, 0))
        agent.as_eval_agent("pointnav").seed_episode(episode_seed("val", seed, 0))  # the table's episode 0, as drawn
        agent.reset(obs["goal"], "pointnav")
        frames, path = [obs["rgb"]], [env.world.agent_xz()]
        while True:
            obs, _, term, trunc, info = env.step(agent.act(obs))
            frames.append(obs["rgb"])
            path.append(env.world.agent_xz())
            if term or trunc:
                break
        top, scale = env.world.render_top_view(env.world.vis_fb, render_agent=True, return_scale=True)
    finally:
        env.close()
    title = f"PointNav val episode 0: {'success' if info['success'] else 'failure'}, {len(frames) - 1} steps, SPL " \
            f"{info['success'] * info['shortest_path_length'] / max(info['path_length'], info['shortest_path_length']):.2f}"
    fig = figures.rollout_figure(top, scale, np.array(path), env.goal_xz, frames, out / "rollout.png", title)
    vid = figures.video(frames, out / "agent.gif")
    return {"rollout": fig, "video": vid}


def report(run: str | Path, out: str | Path, episodes: int = 30, seed: int = 0, progress: bool = True,
           temperature: float = 0.0, workers: int = 1) -> Path:
    run, out = Path(run), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = evaluate_run(run, out, episodes=episodes, seed=seed, progress=progress, temperature=temperature,
                           workers=workers)
    media = rollout_media(run, out, seed=seed, temperature=temperature)
    return write_report(run, out, results, media, temperature=temperature)
