"""Turn a study's per-cell evaluation results into its tables: ``study.json``, ``study.md``,
``success_vs_frames.png`` and ``success_by_seed.png``.

A *cell* is one trained run of a row at (model seed, data seed) with the JSON results of its
evaluations. The pure functions here take cells as plain dicts (``row``, ``model_seed``,
``data_seed``, ``frames``, ``params``, ``results`` = {"pointnav-val": {...}, ...}) so they can
be checked on hand-made numbers; :func:`load_cells` reads them from a study directory.

Each table figure is the mean over the row's *grid* cells (model seed k with data seed k,
k = 0..K-1) with a 95% Student-t interval over those seeds (``entl.eval.metrics.mean_ci``),
so it holds the spread of initialisations and data orders together; the sensitivity table
splits them: data orders alone (model seed 0, data seeds 0..K-1) and model seeds alone (data
seed 0). A cell that was not run or not finished is "—", never a number.

Every other row is also set against the ``entl`` row seed by seed (:func:`paired_differences`):
of the rows trained on data, seed k of each was trained on data order k (every seed of every row
is scored on the same episodes, so pairing by seed shares the data order only). The paired
interval is narrower than the rows' own only where their seeds correlate; where they do not
(or anti-correlate) it is as wide or wider.
"""

from __future__ import annotations

import json
import math
import re
import time
from pathlib import Path

from entl.fileio import atomic_path, read_jsonl
from entl.machine import summary as machine_summary
from entl.study.presets import ABLATION_ROWS, BASELINE_ROWS, DATA_ROW, ENCODER_ROWS, ROWS, SCALING_ROWS, eval_options, has_ppo

MISSING = "—"

# metric -> (evaluation result "task-split", field of that result)
METRICS: dict[str, tuple[str, str]] = {
    **{f"{t}_{s}_{f}": (f"{t}-{s}", f) for t in ("pointnav", "objectnav") for s in ("val", "shift")
       for f in ("success", "spl")},
    "localization_error": ("localization-val", "error_mean"),
    "dead_reckoning_error": ("localization-val", "dead_reckoning_error_mean"),
    "compass_error": ("localization-val", "compass_error_mean"),
    "pose_head_error": ("localization-head-val", "error_mean"),
    **{k: ("frames-val", k) for k in ("ssim_1step", "ssim_5step_reseed", "ssim_5step_noreseed", "repeat_last_ssim",
                                      "repeat_last_tokenized_ssim", "tokenizer_ssim", "token_accuracy_1step",
                                      "copy_last_token_accuracy")},
}
# metric -> (numerator, denominator): per-cell ratios, summarised over seeds like the rest
RATIOS = {"localization_ratio": ("localization_error", "dead_reckoning_error"),
          "pose_head_ratio": ("pose_head_error", "dead_reckoning_error")}
# metric -> (value, floor, ceiling): the share of the way from floor to ceiling a cell's value went
# (1-step SSIM: from the tokenized repeat-last frame to the tokenizer's reconstruction of the truth)
GAPS = {"ssim_gap_closed": ("ssim_1step", "repeat_last_tokenized_ssim", "tokenizer_ssim")}
# metric -> (a, b): a - b within each cell
DIFFERENCES = {"ssim_over_raw_repeat_last": ("ssim_1step", "repeat_last_ssim")}
SENSITIVITY_METRICS = ("pointnav_val_success", "pointnav_val_spl", "objectnav_val_success", "objectnav_val_spl",
                       "localization_error", "pose_head_error", "ssim_1step")
METRIC_LABELS = {"pointnav_val_success": "PointNav val success", "pointnav_val_spl": "PointNav val SPL",
                 "objectnav_val_success": "ObjectNav val success", "objectnav_val_spl": "ObjectNav val SPL",
                 "localization_error": "localization error (m)", "pose_head_error": "pose head error (m)",
                 "ssim_1step": "SSIM 1 step"}
# ENTL variants beside ENTL in Tables 1-2 when run: the two built to navigate and localize better (their
# `shift` figures appear nowhere else), one on fewer frames (against PPO)
NAV_VARIANTS = ("entl-motion", "entl-pixels", DATA_ROW)


def _number(x) -> float | None:
    if x is None:
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(v) else v


def summarize(values) -> dict | None:
    """Mean, 95% interval half-width (None below 2 values), sample std, n and the values
    themselves; None when there is no value (missing cells are dropped, never zero-filled)."""
    from entl.eval.metrics import mean_ci

    vals = [v for v in (_number(x) for x in values) if v is not None]
    if not vals:
        return None
    mean, half = mean_ci(vals)
    n = len(vals)
    std = math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1)) if n > 1 else None
    return {"mean": mean, "ci95": None if math.isnan(half) else half, "std": std, "n": n, "values": vals}


# metric -> (evaluation result, outcome): the share of its episodes that ended so (failures only)
# ("pinned": the timeouts pressing into a wall, ``entl.eval.harness.pinned``)
OUTCOME_METRICS = {f"{t}_{s}_{o}": (f"{t}-{s}", o) for t in ("pointnav", "objectnav") for s in ("val", "shift")
                   for o in ("stopped", "timeout", "pinned")}


def _outcome(episode: dict) -> str:
    """An episode's end; results written before outcomes were recorded had every episode that
    neither succeeded nor used all its steps stop (the envs' 500-step limit)."""
    from entl.envs.tasks import MAX_STEPS

    if "outcome" in episode:
        return episode["outcome"]
    return "success" if episode["success"] else ("timeout" if episode["steps"] >= MAX_STEPS else "stopped")


def cell_metrics(results: dict) -> dict:
    """{metric: value or None} of one cell's evaluation results."""
    out = {m: _number(results.get(key, {}).get(field)) for m, (key, field) in METRICS.items()}
    for m, (num, den) in RATIOS.items():
        out[m] = out[num] / out[den] if out[num] is not None and out[den] else None
    for m, (value, floor, ceiling) in GAPS.items():
        v, lo, hi = out[value], out[floor], out[ceiling]
        # no gap to close (a ceiling at or below the floor): no share of it, rather than a sign flip
        out[m] = (v - lo) / (hi - lo) if None not in (v, lo, hi) and hi - lo > 1e-9 else None
    for m, (a, b) in DIFFERENCES.items():
        out[m] = out[a] - out[b] if out[a] is not None and out[b] is not None else None
    from entl.eval.harness import pinned

    for m, (key, outcome) in OUTCOME_METRICS.items():
        eps = results.get(key, {}).get("per_episode") or []
        if outcome == "pinned":  # results written before blocked moves were counted have none
            eps = eps if all("blocked_moves" in e for e in eps) else []
            out[m] = sum(pinned(e | {"outcome": _outcome(e)}) for e in eps) / len(eps) if eps else None
        else:
            out[m] = sum(_outcome(e) == outcome for e in eps) / len(eps) if eps else None
    return out


def episode_outcomes(results: dict) -> dict:
    """{"task_split": [(house, success 0/1), ...]} of a cell's navigation results: every seed and row
    is scored on the same fixed episodes, so these pair episode by episode (``claims.episode_test``)."""
    out = {}
    for t in ("pointnav", "objectnav"):
        for s in ("val", "shift"):
            eps = results.get(f"{t}-{s}", {}).get("per_episode")
            if eps:
                out[f"{t}_{s}"] = [(e.get("house"), int(bool(e["success"]))) for e in eps]
    return out


def training_frames(config: dict, ppo_frames: int | None = None) -> int | None:
    """Frames a run trained on: steps × batch × window (window frames seen) for ENTL and the
    behaviour-cloning baselines; env steps for PPO (``ppo_frames``, the last logged count, else
    the requested ``frames``)."""
    if not config:
        return None
    if config.get("kind") == "ppo":
        return int(ppo_frames if ppo_frames is not None else config.get("frames") or 0) or None
    train = config.get("train", {})
    window = train.get("window") or config.get("model", {}).get("window")
    if not (train.get("steps") and train.get("batch_size") and window):
        return None
    return int(train["steps"]) * int(train["batch_size"]) * int(window)


def _grid(cells, row):
    return sorted((c for c in cells if c["row"] == row and c["model_seed"] == c["data_seed"]),
                  key=lambda c: c["model_seed"])


def aggregate_rows(cells: list[dict], rows) -> dict:
    """Per row: n grid seeds, frames, params, every metric summarised over its grid cells, and
    the per-seed values."""
    out = {}
    def clock(c):  # below the steps' own time: a training killed before it recorded its time, left out
        t, steps = c.get("train_seconds"), c.get("step_seconds")
        return None if t is not None and steps and t < CLOCK_SHORT * steps else t

    for row in rows:
        grid = _grid(cells, row)
        per_seed = [{"seed": c["model_seed"], "frames": c.get("frames"), "metrics": cell_metrics(c.get("results", {})),
                     "episodes": episode_outcomes(c.get("results", {}))} for c in grid]
        frames = summarize([c.get("frames") for c in grid])
        params = summarize([c.get("params") for c in grid])
        data_frames = summarize([c.get("data_frames") for c in grid])
        out[row] = {
            "label": ROWS[row].label if row in ROWS else row, "kind": ROWS[row].kind if row in ROWS else None,
            "n_seeds": len(grid), "frames": frames["mean"] if frames else None,
            "params": params["mean"] if params else None,
            "data_frames": data_frames["mean"] if data_frames else None,
            "train_seconds": summarize([clock(c) for c in grid]),
            "step_seconds": summarize([c.get("step_seconds") for c in grid]),
            "metrics": {m: summarize([s["metrics"][m] for s in per_seed])
                        for m in (*METRICS, *RATIOS, *GAPS, *DIFFERENCES, *OUTCOME_METRICS)},
            "per_seed": per_seed,
        }
    return out


def paired_differences(results: dict, reference: str = "entl", metrics=SENSITIVITY_METRICS) -> dict:
    """Per row other than ``reference``: each metric's difference row − reference, seed by seed,
    summarised over the seeds where both have the metric (``seeds`` lists them)."""
    ref = {s["seed"]: s["metrics"] for s in results.get(reference, {}).get("per_seed", [])}
    out = {}
    for row, r in results.items():
        if row == reference or not ref:
            continue
        mine = {s["seed"]: s["metrics"] for s in r["per_seed"]}
        out[row] = {}
        for m in metrics:
            seeds = [k for k in sorted(mine) if k in ref and mine[k].get(m) is not None and ref[k].get(m) is not None]
            out[row][m] = summarize([mine[k][m] - ref[k][m] for k in seeds])
            if out[row][m]:
                out[row][m]["seeds"] = seeds
    return out


def sensitivity(cells: list[dict], row: str = "entl", metrics=SENSITIVITY_METRICS) -> dict:
    """The spread of ``row`` across data orders alone (model seed 0), model seeds alone (data
    seed 0) and both together (the grid), per metric."""
    mine = [c for c in cells if c["row"] == row]
    groups = {
        "data_orders": sorted((c for c in mine if c["model_seed"] == 0), key=lambda c: c["data_seed"]),
        "model_seeds": sorted((c for c in mine if c["data_seed"] == 0), key=lambda c: c["model_seed"]),
        "both": _grid(cells, row),
    }
    out = {"row": row}
    for name, group in groups.items():
        vals = [cell_metrics(c.get("results", {})) for c in group]
        out[name] = {"cells": [[c["model_seed"], c["data_seed"]] for c in group],
                     "metrics": {m: summarize([v[m] for v in vals]) for m in metrics}}
    return out


def fmt(summary: dict | None, digits: int = 3, spread: str = "ci95") -> str:
    """``mean ± interval``; the mean alone for one value; "—" for none."""
    if not summary:
        return MISSING
    s = f"{summary['mean']:.{digits}f}"
    if summary.get(spread) is not None:
        s += f" ± {summary[spread]:.{digits}f}"
    return s


def _frames(x) -> str:
    return MISSING if x is None else f"{int(round(x)):,}"


def _table(head: list[str], lines: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head), *("| " + " | ".join(r) + " |" for r in lines)]


def build_study(cells: list[dict], *, rows, seeds: int, preset: dict | None = None, wall_seconds: float | None = None,
                notes: dict | None = None) -> dict:
    """Everything ``study.json`` holds."""
    results = aggregate_rows(cells, rows)
    return {"preset": preset or {}, "seeds": seeds, "rows": list(rows), "results": results,
            "paired": paired_differences(results) if "entl" in rows else None,
            "sensitivity": sensitivity(cells) if "entl" in rows else None,
            "wall_seconds": wall_seconds, "notes": notes or {}, "written": time.strftime("%Y-%m-%d %H:%M")}


def render_markdown(study: dict, plots: bool = True) -> str:
    res, preset = study["results"], study.get("preset", {})
    model = preset.get("model", "?")

    def label(row):
        if row == "entl":
            return f"ENTL `{model}` (ours)"
        return ROWS[row].label if row in ROWS else row

    def cells(row, metrics, digits=3):
        r = res.get(row)
        out = []
        for m in metrics:
            summary = r["metrics"].get(m) if r else None
            text = fmt(summary, digits)
            if summary and summary["n"] < r["n_seeds"]:  # some seeds not evaluated yet: say over how many
                text += f" (n = {summary['n']})"
            out.append(text)
        return out

    def head(row):
        r = res.get(row)
        name = label(row) + ("" if row in study["rows"] else " (not run)")
        return [name, _frames(r["frames"]) if r else MISSING, str(r["n_seeds"]) if r else "0"]

    ppo_note = ""
    if has_ppo(study["rows"]):
        # the frames the rows learn from (the collection's, not the preset's target), where recorded
        ppo, data = study.get("notes", {}).get("ppo_frames"), (res.get("entl") or {}).get("data_frames") \
            or preset.get("train_frames")
        window = (res.get("entl") or {}).get("frames")
        budget = f"{ppo:,} env steps" if ppo else "its env steps"
        if ppo and data:  # the paper's yardstick: frames of experience (ENTL's training set, PPO's env steps)
            budget += f", {ppo / data:.1f}× the {int(data):,} frames of the training set the other rows learn from"
            if window:
                budget += f" ({ppo / window:.2f}× the window frames the `entl` row trained on)"
            subset = (res.get(DATA_ROW) or {}).get("data_frames")
            if subset:
                budget += f", and {ppo / subset:.1f}× the {int(subset):,} frames `{DATA_ROW}` learns from"
        ppo_note = f" PPO trains in the simulator for {budget}, PointNav only, so its ObjectNav cells are empty."
    lines = [f"# ENTL study: preset `{preset.get('name', '?')}`, {study['seeds']} seed{'s' * (study['seeds'] != 1)}", "",
             f"Written {study.get('written', '?')}. Each figure is the mean over seeds k = 0..{study['seeds'] - 1} "
             "(model seed k trained on data order k) ± the half-width of a 95% Student-t interval over those seeds; "
             f"a cell with one finished seed shows its value alone, (n = k) marks a figure over fewer seeds than the row "
             f"has, and {MISSING} marks a cell not run (or not finished). "
             f"Evaluation: fixed episode sets (eval seed 0) in unseen `val` and `shift` houses, "
             f"{preset.get('episodes', '?')} navigation episodes per task and split"
             + (f", actions sampled at temperature {preset['temperature']:g}" if preset.get("temperature")
                else ", greedy actions")
             + "; training used the `train` houses. "
             "*frames* = frames each run trained on (steps × batch × window, the window frames seen; env steps for PPO)."
             + ppo_note, ""]
    from entl.study.claims import render_claims

    lines += render_claims(study)
    nav_rows = ("entl", *(r for r in NAV_VARIANTS if r in study["rows"]), *BASELINE_ROWS)
    for title, task in (("Table 1: PointNav", "pointnav"), ("Table 2: ObjectNav", "objectnav")):
        ms = [f"{task}_{s}_{f}" for s in ("val", "shift") for f in ("success", "spl")]
        lines += [f"## {title}", ""]
        lines += _table(["method", "frames", "seeds", "val success", "val SPL", "shift success", "shift SPL"],
                        [head(r) + cells(r, ms) for r in nav_rows])
        lines.append("")
    lines += ["## How the episodes fail", "",
              "Share of the episodes that ended with Stop away from the goal / that ran out of steps "
              "(500), and in brackets the share that ran out of steps pinned against a wall or an object "
              "(75% or more of their moves blocked); the rest succeeded. An agent that runs out of steps "
              "is mostly stuck: pressing into a wall or turning in place (`entl eval --maps` draws them).", ""]

    def failures(row, task, split):
        r = res.get(row)
        ms = [r["metrics"].get(f"{task}_{split}_{o}") if r else None for o in ("stopped", "timeout", "pinned")]
        if None in ms[:2]:
            return MISSING
        text = f"{ms[0]['mean']:.2f} / {ms[1]['mean']:.2f}"
        if ms[2]:  # cells evaluated before blocked moves were counted have no pinned share: say over how many
            text += f" ({ms[2]['mean']:.2f}" + (f", n = {ms[2]['n']})" if ms[2]["n"] < ms[1]["n"] else ")")
        return text + (f" (n = {ms[1]['n']})" if ms[1]["n"] < r["n_seeds"] else "")

    lines += _table(["method", "PointNav val", "PointNav shift", "ObjectNav val", "ObjectNav shift"],
                    [[label(r), *[failures(r, t, s) for t in ("pointnav", "objectnav") for s in ("val", "shift")]]
                     for r in nav_rows if r in study["rows"]])
    lines.append("")
    abl = ["pointnav_val_success", "pointnav_val_spl", "objectnav_val_success", "localization_error",
           "pose_head_error", "ssim_1step"]
    abl_head = ["PointNav val success", "PointNav val SPL", "ObjectNav val success", "localization error (m)",
                "pose head error (m)", "SSIM 1 step"]
    lines += ["## Table 3: loss ablations", ""]
    lines += _table(["variant", "frames", "seeds", *abl_head], [head(r) + cells(r, abl) for r in ("entl", *ABLATION_ROWS)])
    lines += ["", "## Table 4: scaling", ""]
    # by size, the preset's own model as the `entl` row, only the sizes this study planned
    scale = ["entl" if r == model else r for r in SCALING_ROWS if r == model or r in study["rows"]]
    scale = scale if "entl" in scale else ["entl", *scale]

    def params(row):
        r = res.get(row)
        return MISSING if not r or r["params"] is None else f"{r['params'] / 1e6:.2f}M"

    lines += _table(["model", "parameters", "frames", "seeds", *abl_head],
                    [[head(r)[0], params(r), *head(r)[1:], *cells(r, abl)] for r in scale])
    lines += ["", "## Table 5: encoder (frame-encoder features vs VQ tokens)", "",
              "The paper feeds CLIP features; nothing pretrained can be fetched here, so the frame encoder is the "
              "tokenizer's own encoder, its continuous latents before quantization (`entl train --frame-input "
              "latents`). `entl-motion` keeps the tokens and adds the motion encoder, which reads each pair of "
              "consecutive RGB frames (warped by the commanded turn) into the previous action's slot; "
              "`entl-pixels` keeps them too and adds a small CNN that reads each frame's pixels into its "
              "image-token slots (the objects the tokens erase) and a head that says which object is in "
              "view. Every row predicts the next frame's VQ tokens.", ""]
    lines += _table(["frame input", "frames", "seeds", *abl_head],
                    [head(r) + cells(r, abl) for r in ("entl", *ENCODER_ROWS)])
    lines.append("")
    entl_rows = [r for r in study["rows"] if ROWS.get(r) and ROWS[r].kind == "entl"] or ["entl"]
    lines += ["## Localization vs dead reckoning (50 steps, stochastic motion, no pose sensor; `val`)", ""]
    lines += ["The agent's own estimate is the one it navigates with: by default the commanded motion, the pose "
              "head telling where a move was blocked (on these open-floor trajectories that is dead reckoning); "
              "`entl-motion`'s takes the pose head's heading. The pose head alone is the model's localization.", ""]
    lines += _table(["variant", "seeds", "agent's estimate, final error (m)", "agent / dead reckoning",
                     "pose head alone (m)", "pose head / dead reckoning",
                     "dead reckoning from commanded actions (m)", "dead reckoning with the true heading (m)"],
                    [[label(r), head(r)[2], *cells(r, ["localization_error", "localization_ratio", "pose_head_error",
                                                       "pose_head_ratio", "dead_reckoning_error", "compass_error"])]
                     for r in entl_rows])
    lines += ["", "## Future frames: SSIM vs the baselines (`val`)", ""]
    fm = ["ssim_1step", "ssim_5step_reseed", "ssim_5step_noreseed", "repeat_last_ssim", "repeat_last_tokenized_ssim",
          "tokenizer_ssim"]
    lines += _table(["variant", "seeds", "ENTL 1 step", "ENTL 5 steps reseeded", "ENTL 5 steps open loop",
                     "repeat last, 1 step (raw)", "repeat last, 1 step (tokenized)", "tokenizer ceiling, 1 step"],
                    [[label(r), head(r)[2], *cells(r, fm)] for r in entl_rows])
    lines += ["", "## Paired differences from the `entl` row", ""]
    paired = {r: d for r, d in (study.get("paired") or {}).items() if r in study["rows"]}
    if not paired:
        lines += [f"{MISSING} (the `entl` row and another row are needed)"]
    else:
        def diff(row, m):
            d = paired[row].get(m)
            text = fmt(d) if not d else (f"{d['mean']:+.3f}" + (f" ± {d['ci95']:.3f}" if d["ci95"] is not None else ""))
            return text + (f" (n = {d['n']})" if d and d["n"] < res["entl"]["n_seeds"] else "")

        lines += ["Each row minus the `entl` row, seed by seed (of the rows trained on data, seed k of each on "
                  "data order k; every seed of every row is scored on the same episodes), mean ± 95% interval "
                  "over the seeds both have: an interval that excludes 0 is a difference these seeds resolve. "
                  "Pairing narrows the interval only where the two rows' seeds correlate. For localization "
                  "error, negative is better.", ""]
        lines += _table(["row", *(METRIC_LABELS.get(m, m) for m in SENSITIVITY_METRICS)],
                        [[label(r), *(diff(r, m) for m in SENSITIVITY_METRICS)] for r in paired])
    lines += ["", "## Sensitivity: data orders alone vs model seeds alone (`entl` row)", ""]
    sens = study.get("sensitivity")
    if not sens:
        lines += [f"{MISSING} (the `entl` row was not run)"]
    else:
        def group(name, m):
            s = sens[name]["metrics"].get(m)
            return f"{fmt(s)} (std {s['std']:.3f}, n {s['n']})" if s and s.get("std") is not None else fmt(s)

        lines += ["Mean ± 95% interval (sample std, n runs) of the same recipe when only the data order changes "
                  "(model seed 0, data seeds 0..K-1), only the initialisation changes (data seed 0, model seeds "
                  "0..K-1), or both (seed k × k, the tables above). The three share the run at seed 0 × 0.", ""]
        lines += _table(["metric", "data orders alone", "model seeds alone", "both"],
                        [[METRIC_LABELS.get(m, m), group("data_orders", m), group("model_seeds", m), group("both", m)]
                         for m in SENSITIVITY_METRICS])
    wall, notes = study.get("wall_seconds"), study.get("notes", {})
    runs = f"{notes['invocations']} invocation(s)" if notes.get("invocations") else "all invocations"
    at_once = f", up to {notes['jobs']} cells at a time (`--jobs`)" if notes.get("jobs", 1) > 1 else ""
    lines += ["", "## Wall time", "",
              f"Study: {MISSING if wall is None else f'{wall / 3600:.2f} h ({wall:.0f} s)'} over {runs}{at_once} "
              "(collection, tokenizer, training and evaluation).", ""]
    lines += _provenance(notes)
    def timed(r, key="train_seconds"):  # a seed trained outside the study (the same argv, by hand) has no time
        t = res[r].get(key)
        return fmt(t, 1) + (f" (n = {t['n']})" if t and t["n"] < res[r]["n_seeds"] else "")

    lines += ["Per seed: the training steps' own time, summed from each run's step log (what the recipe "
              "costs), and the study's clock around each training, which also counts start-up, validation, "
              "checkpoints and the steps redone after an interruption. A seed whose clock is below its steps' "
              "own time lost the time of a training killed before it could record it, and is left out of the "
              "clock (n = k).", ""]
    lines += _table(["row", "seeds", "training steps (s per seed)", "study clock (s per seed)"],
                    [[label(r), str(res[r]["n_seeds"]), timed(r, "step_seconds"), timed(r)] for r in study["rows"]])
    if plots:
        lines += ["", "![PointNav val success vs training frames](success_vs_frames.png)", "",
                  "![Navigation success per row: each seed and the mean with its 95% interval]"
                  "(success_by_seed.png)", ""]
    return "\n".join(lines) + "\n"


def machines_by_invocation(sessions: list[dict]) -> list[dict]:
    """The machines a study's invocations ran on, in order of first use: ``{"machine": one-line
    summary, "invocations": [1-based indices], "seconds": their wall time}`` (an invocation by code
    that did not record its machine counts under ``not recorded``)."""
    out: dict[str, dict] = {}
    for i, s in enumerate(sessions, 1):
        m = out.setdefault(machine_summary(s.get("machine")), {"invocations": [], "seconds": 0.0})
        m["invocations"].append(i)
        m["seconds"] = round(m["seconds"] + s.get("seconds", 0), 1)
    return [{"machine": k, **v} for k, v in out.items()]


def _provenance(notes: dict) -> list[str]:
    """Lines for a study that ran on several machines or commits: what differed between its cells."""
    out = []
    machines = notes.get("machines") or []
    if machines:
        out.append(("Machine: " if len(machines) == 1 else "Machines: ") + "; ".join(
            f"{m['machine']} (invocation{'s' if len(m['invocations']) > 1 else ''} "
            f"{', '.join(map(str, m['invocations']))}: {m['seconds'] / 3600:.2f} h)" for m in machines)
            + (". Cells that ran on different CPUs are not timed alike." if len(machines) > 1 else "."))
    precisions = notes.get("precisions") or {}
    if len(precisions) > 1:
        # the cells of the less common precisions, by row: a difference between rows may be theirs
        by_row, common = notes.get("precision_rows") or {}, max(precisions, key=precisions.get)
        which = {p: " (" + ", ".join(f"`{r}` ×{n}" for r, n in by_row[p].items()) + ")"
                 for p in precisions if p != common and by_row.get(p)}
        out.append("Precision: " + ", ".join(f"{p} in {n} cell(s){which.get(p, '')}" for p, n in sorted(precisions.items()))
                   + " (a machine without native bf16 trains in fp32; each cell's `config.json` says which).")
    if len(notes.get("code") or []) > 1:
        out.append("Code: the invocations ran the commits " + ", ".join(f"`{c[:7]}`" for c in notes["code"])
                   + " (`timings.json` says which ran when).")
    if notes.get("data_differs"):
        out.append("Data: the data collected again by invocation(s) " + ", ".join(map(str, notes["data_differs"]))
                   + " differ from those the study's first cells trained on (`timings.json` names the shards).")
    return [" ".join(out), ""] if out else []


def _save(fig, path, legend: bool = False) -> Path:
    """Write ``fig`` to ``path`` whole or not at all (a reader never sees half a PNG). ``legend``:
    keep a figure legend's room at the right."""
    import matplotlib.pyplot as plt

    fig.tight_layout(rect=(0, 0, 0.87, 1) if legend else None)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return Path(path)


def experience_frames(r: dict) -> float | None:
    """The paper's yardstick, frames of experience: the distinct training-set frames a row learns
    from (its ``data_frames``), or PPO's env steps."""
    return r["frames"] if r.get("kind") == "ppo" else r.get("data_frames")


DODGE_DECADES = 0.02  # sideways step between points that share a frame count, in decades of the log axis
MARKERS = "osD^vP*Xhp<>8"  # beside the 10 colours: up to 13 rows, none drawn like another


def dodged(xs: list) -> list:
    """x positions on a log axis at which points that share an x stand side by side instead of on
    top of each other: the k points at x go to x · 10^(DODGE_DECADES · (j − (k−1)/2)), j = 0..k−1."""
    at: dict = {}
    for i, x in enumerate(xs):
        at.setdefault(x, []).append(i)
    out = list(xs)
    for x, idx in at.items():
        for j, i in enumerate(idx):
            out[i] = x * 10 ** (DODGE_DECADES * (j - (len(idx) - 1) / 2))
    return out


def plot_success_vs_frames(study: dict, path) -> Path:
    """PointNav (val) success, one point per row with its 95% error bar, against the frames each
    row trained on (left: window frames seen, env steps for PPO) and against its frames of
    experience (right: the training set's distinct frames, env steps for PPO). Most rows train
    on the same frames: points at one count are spread sideways (:func:`dodged`) so that each
    stays visible, and each row has its own colour and marker, named once in a shared legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12.5, 4.4), sharey=True)
    panels = ((lambda r: r["frames"], "training frames (window frames seen; env steps for PPO)"),
              (experience_frames, "frames of experience (training-set frames; env steps for PPO)"))
    shown = [row for row, r in study["results"].items() if r["metrics"].get("pointnav_val_success")]
    # tab20's dark shades first, then its light ones: a full study shows 13 rows, past tab10's ten
    colours = plt.get_cmap("tab20").colors
    style = {row: dict(color=colours[(2 * i) % 20 + (i // 10) % 2], marker=MARKERS[i % len(MARKERS)])
             for i, row in enumerate(shown)}
    for ax, (x_of, xlabel) in zip(axes, panels):
        points = [(row, s, x) for row, r in study["results"].items()
                  if (s := r["metrics"].get("pointnav_val_success")) and (x := x_of(r))]
        xs = dodged([x for _, _, x in points])
        for (row, s, _), x in zip(points, xs):
            ax.errorbar([x], [s["mean"]], yerr=[[s["ci95"] or 0.0]], fmt=style[row]["marker"],
                        color=style[row]["color"], capsize=3, ms=6, label=row)
        if points:
            ax.set_xscale("log")
            # at least a decade wide: rows that all share one count would otherwise fill the panel
            lo, hi = min(xs) / 10 ** 0.1, max(xs) * 10 ** 0.1
            widen = max(1.0, math.sqrt(10 * lo / hi))
            ax.set_xlim(lo / widen, hi * widen)
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # labels at the decades only
        else:
            ax.text(0.5, 0.5, "no finished cells yet", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel(xlabel)
        ax.set_ylim(-0.05, 1.05)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("PointNav success (val)")
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="center right", fontsize=8, frameon=False)
    fig.suptitle(f"ENTL study `{study.get('preset', {}).get('name', '?')}`: mean ± 95% interval over seeds "
                 "(rows at the same frame count drawn side by side)", fontsize=10)
    return _save(fig, path, legend=bool(handles))


NAV_PANELS = (("pointnav_val_success", "PointNav val"), ("pointnav_shift_success", "PointNav shift"),
              ("objectnav_val_success", "ObjectNav val"), ("objectnav_shift_success", "ObjectNav shift"))


def plot_success_by_seed(study: dict, path) -> Path:
    """Navigation success per row and seed: each seed a hollow dot, the mean a filled one with
    its 95% interval, one panel per task and split. The seeds' spread is the point: one seed's
    figure could sit anywhere among them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r, v in study["results"].items() if any(v["metrics"].get(m) for m, _ in NAV_PANELS)]
    fig, axes = plt.subplots(1, len(NAV_PANELS), figsize=(3.0 * len(NAV_PANELS), 1.8 + 0.35 * max(1, len(rows))),
                             sharey=True, squeeze=False)
    for ax, (metric, title) in zip(axes[0], NAV_PANELS):
        for y, row in enumerate(rows):
            s = study["results"][row]["metrics"].get(metric)
            if not s:
                continue
            ax.plot(s["values"], [y] * len(s["values"]), "o", mfc="none", color="0.45", ms=5)
            ax.errorbar([s["mean"]], [y], xerr=[[s["ci95"] or 0.0]], fmt="o", color="C0", capsize=3, ms=6)
        ax.set_title(title, fontsize=10)
        ax.set_xlim(-0.05, 1.05)
        ax.set_xlabel("success")
        ax.grid(axis="x", alpha=0.3)
    axes[0][0].set_yticks(range(len(rows)), rows, fontsize=8)
    axes[0][0].set_ylim(max(1, len(rows)) - 0.5, -0.5)  # the tables' order, top to bottom
    if not rows:
        axes[0][0].text(0.5, 0.5, "no finished cells yet", ha="center", va="center", transform=axes[0][0].transAxes)
    fig.suptitle(f"ENTL study `{study.get('preset', {}).get('name', '?')}`: each seed (hollow), mean ± 95% "
                 "interval (filled)", fontsize=10)
    return _save(fig, path)


# the study's pictures: file name -> what draws it (``study.md`` shows them, ``--publish`` copies them)
PLOTS = {"success_vs_frames.png": plot_success_vs_frames, "success_by_seed.png": plot_success_by_seed}


# -- reading a study directory -------------------------------------------------------------------

_CELL = re.compile(r"^(?:seed-(\d+)|model-(\d+)-data-(\d+))$")


def cell_name(model_seed: int, data_seed: int) -> str:
    return f"seed-{model_seed}" if model_seed == data_seed else f"model-{model_seed}-data-{data_seed}"


def parse_cell_name(name: str) -> tuple[int, int] | None:
    m = _CELL.match(name)
    if not m:
        return None
    return (int(m[1]), int(m[1])) if m[1] is not None else (int(m[2]), int(m[3]))


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


CLOCK_SHORT = 0.98  # a study clock below this share of the steps' own time (an estimate from the log) is short


def step_seconds(log: list[dict], config: dict) -> float | None:
    """Seconds the logged training steps took: each log line's frames since the previous line
    over its ``frames_per_s``. A resumed run's log holds each counted step once, so this leaves
    out what the wall clock around a training also counts: start-up, validation, checkpoints
    and the steps a killed run redid after its last checkpoint."""
    ppo = config.get("kind") == "ppo"
    train = config.get("train", {})
    window = train.get("window") or config.get("model", {}).get("window")
    per_step = None if ppo else (train.get("batch_size") or 0) * (window or 0)
    if not ppo and not per_step:
        return None
    total, prev, key = 0.0, 0, "frames" if ppo else "step"
    for r in log:
        if r.get("split", "train") != "train" or key not in r:
            continue
        if r.get("frames_per_s"):
            total += (r[key] - prev) * (1 if ppo else per_step) / r["frames_per_s"]
        prev = r[key]
    return total or None


def _current(row: str, name: str, result: dict, preset=None) -> bool:
    """Whether ``result`` (evaluation ``name`` = task-split) is one the study would keep: with the
    study's ``preset``, evaluated with the settings its runner records now (episodes, temperature,
    the step trained to, the row's agent options); without, with the agent options the row now has
    (e.g. a Stop gate). Any other describes another agent or run, and shows as not run until the
    study evaluates it again; so does, with the preset, a result the study did not write (a hand-run
    ``entl eval`` put in ``eval/``: the runner would redo it too)."""
    if row not in ROWS:
        return True
    if "study" not in result:
        return preset is None
    task, split = name.rsplit("-", 1)
    if preset is not None:
        from entl.study.runner import cell_target, eval_settings

        return result["study"] == eval_settings(preset, row, task, split, cell_target(preset, ROWS[row].kind))
    return result["study"].get("options", {}) == eval_options(row, task)


def load_cell(row: str, cell_dir: Path, preset=None) -> dict | None:
    """One cell's record (None for a directory that is no cell); ``preset``: the study's, which
    decides which evaluation results are current (:func:`_current`)."""
    seeds = parse_cell_name(cell_dir.name)
    if seeds is None:
        return None
    config = _read_json(cell_dir / "config.json") or {}
    log_path = cell_dir / "metrics.jsonl"
    log = read_jsonl(log_path)
    ppo_frames = max((r.get("frames", 0) for r in log), default=None) if config.get("kind") == "ppo" and log else None
    results = {p.stem: r for p in sorted((cell_dir / "eval").glob("*.json"))
               if (r := _read_json(p)) is not None and _current(row, p.stem, r, preset)}
    info = _read_json(cell_dir / "cell.json") or {}
    return {"row": row, "model_seed": seeds[0], "data_seed": seeds[1], "frames": training_frames(config, ppo_frames),
            "params": config.get("params"), "data_frames": config.get("data_frames_used"),
            "precision": config.get("train", {}).get("precision"),
            "train_seconds": info.get("train_seconds"),
            "step_seconds": step_seconds(log, config), "results": results}


def load_cells(out) -> list[dict]:
    """Every evaluated cell under ``out/runs/<row>/<seed-k | model-m-data-d>`` (a cell still
    training, or trained but not yet evaluated, adds no figure, so the tables do not count it)."""
    from entl.study.presets import preset_from_dict

    config = _read_json(Path(out, "study_config.json")) or {}
    preset = preset_from_dict(config["preset"]) if isinstance(config.get("preset"), dict) else None
    cells = []
    for row_dir in sorted(Path(out, "runs").glob("*")):
        for cell_dir in sorted(row_dir.glob("*")):
            if cell_dir.is_dir() and (c := load_cell(row_dir.name, cell_dir, preset)) is not None and c["results"]:
                cells.append(c)
    return cells
