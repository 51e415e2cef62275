"""``entl study --out DIR --status``: where a running or stopped study stands, and how long it has left.

A study runs for a day on a CPU machine, its cells in processes of their own without progress
bars. This reads only what the study writes (``study_config.json``, each run's
``metrics.jsonl``, ``cell.json`` and evaluation files) and says, per planned cell, whether it
is done, how far it has trained or how many of its evaluations are done, and what is left.
The estimate divides each cell's remaining frames by the training speed measured on disk —
the cell's own, else its row's, else another ENTL row's scaled by the models' training FLOPs
per frame — and adds the evaluation seconds other cells took; a row with nothing to measure
yet is named, not guessed.

A study may continue on another machine than it began on. A resumed training keeps its
precision, so a cell stopped part-way in bf16 would resume emulated, many times slower, on a
machine without native bf16: the status names such cells and what to do.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

from entl.errors import EntlError
from entl.fileio import read_jsonl
from entl.study.aggregate import cell_name
from entl.study.presets import ROWS, StudyPreset, preset_from_dict, row_model
from entl.study.runner import cell_target, eval_plan, eval_settings, evaluated, plan_cells, read_study_config, trained

ACTIVE_SECONDS = 600  # a run whose log changed this recently is taken to be training now


def _log(run: Path) -> list[dict]:
    try:
        return read_jsonl(run / "metrics.jsonl")
    except OSError:
        return []


def _read(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _flops_per_frame(model: str, tokenizer: str) -> float | None:
    from entl.model.cli import info  # builds the model: torch, imported only when a row needs it

    try:
        return info(model, tokenizer if Path(tokenizer).exists() else None)["train_flops_per_frame"]
    except (OSError, ValueError, RuntimeError, EntlError):  # an estimate only: no FLOPs, no scaled rate
        return None


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 5400 else f"{seconds / 60:.0f} min"


def study_status(out) -> dict:
    """Per planned cell its state and estimated seconds left, and the study's totals."""
    out = Path(out)
    config = read_study_config(out)
    p = preset_from_dict(config["preset"])
    rows = [r for r in config.get("invocation_rows") or config["rows"] if r in ROWS]  # a retired row: skipped
    sessions = _read(out / "timings.json").get("sessions", [])
    jobs = sessions[-1].get("jobs", 1) if sessions else 1
    from entl.model.config import PRESETS as MODEL_PRESETS

    cells = []
    for row, m, d in plan_cells(rows, config.get("invocation_seeds") or config["seeds"], p.sensitivity):
        kind, run = ROWS[row].kind, out / "runs" / row / cell_name(m, d)
        log = [r for r in _log(run) if r.get("split", "train") == "train"]
        if kind == "ppo":
            target, done = config.get("ppo_frames") or 0, max((r.get("frames", 0) for r in log), default=0)
        else:
            window = MODEL_PRESETS[row_model(ROWS[row], p) if kind == "entl" else p.model]["window"]
            per_step = p.batch_size * window
            target, done = p.steps * per_step, max((r.get("step", 0) for r in log), default=0) * per_step
        plan = eval_plan(kind, grid=m == d)
        settings = {f"{t}-{s}": eval_settings(p, row, t, s, target if kind == "ppo" else p.steps) for t, s in plan}
        missing = [name for name, st in settings.items() if not evaluated(run / "eval" / f"{name}.json", st)]
        # evaluated: finished, with or without its checkpoint (a record); else as the runner judges it, by the
        # checkpoint (the log's last line is written before the last save), read only where the log got there
        finished = not missing or (done >= target and trained(run, kind, cell_target(p, kind)))
        rates = [r["frames_per_s"] for r in log if r.get("frames_per_s")]
        try:
            active = time.time() - (run / "metrics.jsonl").stat().st_mtime < ACTIVE_SECONDS
        except OSError:
            active = False
        info = _read(run / "cell.json")
        cells.append({"row": row, "cell": cell_name(m, d), "kind": kind, "frames_done": min(done, target),
                      "frames_target": target, "trained": finished, "evals_missing": missing,
                      "evals_planned": len(plan), "active": active and not finished,
                      "rate": statistics.median(rates[-20:]) if rates else None,  # frames/s of its latest steps
                      # a finished cell's wall seconds per second of its steps' own time (validation, saving)
                      "overhead": (info["train_seconds"] * statistics.median(rates) / target
                                   if finished and rates and info.get("train_seconds") else None),
                      "eval_seconds": info.get("eval_seconds", {}),
                      "precision": _read(run / "config.json").get("train", {}).get("precision")})
    _estimate(cells, p, config.get("tokenizer", ""))
    from entl.precision import native_bf16

    native = native_bf16(p.device)
    emulated = [f"{c['row']}/{c['cell']}" for c in cells
                if not native and c["precision"] == "bf16" and c["frames_done"] and not c["trained"]]
    left = [c["seconds_left"] for c in cells if c["seconds_left"] is not None]
    unknown = sorted({c["row"] for c in cells if c["seconds_left"] is None})
    return {"out": str(out), "preset": p.name, "jobs": jobs, "cells": cells,
            "done": sum(c["trained"] and not c["evals_missing"] for c in cells),
            "running": sum(c["active"] for c in cells), "cell_seconds_left": sum(left),
            "wall_seconds_left": sum(left) / max(jobs, 1), "not_estimated": unknown,
            "wall_seconds_so_far": sum(s.get("seconds", 0) for s in sessions), "resumes_emulated": emulated}


def _estimate(cells: list[dict], p: StudyPreset, tokenizer: str) -> None:
    """Fill each cell's ``seconds_left``: training frames left over a measured rate (times the wall time
    per step time that finished cells of its kind took), plus its missing evaluations at the seconds
    other cells of its kind took for them (None: nothing to go on)."""
    by_row: dict[str, list[float]] = {}
    for c in cells:
        if c["rate"]:
            by_row.setdefault(c["row"], []).append(c["rate"])
    flops: dict[str, float | None] = {}

    def rate(c) -> float | None:
        if c["rate"]:
            return c["rate"]
        if c["row"] in by_row:
            return statistics.median(by_row[c["row"]])
        if c["kind"] != "entl" or "entl" not in by_row:
            return None
        model, base = row_model(ROWS[c["row"]], p), p.model
        for name in (model, base):
            if name not in flops:
                flops[name] = _flops_per_frame(name, tokenizer)
        if not flops[model] or not flops[base]:
            return None
        return statistics.median(by_row["entl"]) * flops[base] / flops[model]

    # the steps' logged rate leaves out validation and saving: scaled by what finished cells of the kind took.
    # At least 1: a cell resumed in a later invocation counts only that invocation's seconds
    factors: dict[str, list[float]] = {}
    for c in cells:
        if c["overhead"]:
            factors.setdefault(c["kind"], []).append(c["overhead"])
    overhead = {kind: max(1.0, statistics.median(f)) for kind, f in factors.items()}
    eval_times: dict[tuple[str, str], list[float]] = {}
    for c in cells:
        for name, sec in c["eval_seconds"].items():
            eval_times.setdefault((c["kind"], name), []).append(sec)
    for c in cells:
        left = 0.0
        if not c["trained"]:
            r = rate(c)
            left = None if r is None else (c["frames_target"] - c["frames_done"]) / r * overhead.get(c["kind"], 1.0)
        for name in c["evals_missing"]:
            secs = eval_times.get((c["kind"], name)) or eval_times.get(("entl", name))
            left = None if left is None or not secs else left + statistics.mean(secs)
        c["seconds_left"] = left


def render_status(s: dict) -> str:
    lines = [f"entl study {s['out']} (preset {s['preset']}): {len(s['cells'])} cells, {s['done']} done, "
             f"{s['running']} training now", ""]
    width = max(len(c["row"]) for c in s["cells"]) if s["cells"] else 4
    for c in s["cells"]:
        if c["trained"] and not c["evals_missing"]:
            state = "done"
        elif c["trained"]:
            state = f"evaluated {c['evals_planned'] - len(c['evals_missing'])}/{c['evals_planned']}"
        elif c["frames_done"]:
            now = "training now" if c["active"] else "stopped"
            state = f"trained {100 * c['frames_done'] / max(c['frames_target'], 1):.0f}% ({now})"
        else:
            state = "queued"
        left = "" if state == "done" else ("?" if c["seconds_left"] is None else _hours(c["seconds_left"]))
        lines.append(f"{c['row']:<{width}}  {c['cell']:<16}  {state:<28}  {left}")
    lines.append("")
    lines.append(f"so far: {_hours(s['wall_seconds_so_far'])} of wall time over the study's invocations")
    est = (f"left: about {_hours(s['cell_seconds_left'])} of cell time, {_hours(s['wall_seconds_left'])} of wall "
           f"time at --jobs {s['jobs']}")
    if s["not_estimated"]:
        est += f" plus the rows not yet measured: {', '.join(s['not_estimated'])}"
    lines.append(est + " (training speed and evaluation times measured by this study so far)")
    if s.get("resumes_emulated"):
        lines += ["", f"warning: {len(s['resumes_emulated'])} cell(s) stopped part-way in bf16, which this machine "
                  f"runs emulated, many times slower than fp32: {', '.join(s['resumes_emulated'])}. Continue the "
                  "study on a machine with native bf16 (AMX, AVX512-BF16, a bf16 GPU), or delete those cells' "
                  "directories to train them afresh in fp32."]
    return "\n".join(lines)


__all__ = ["study_status", "render_status"]
