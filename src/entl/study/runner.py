"""``entl study``: the grid of rows × seeds, trained and evaluated resumably, then aggregated.

Layout of ``--out DIR``::

    study_config.json     preset, rows, seeds and data paths of the study (a re-run must match the preset)
    timings.json          one entry per invocation: when it started, seconds, cells trained / evaluated,
                          the commit and the machine (``entl.machine``) it ran on
    data/train, data/val  expert tours (``entl collect``), unless --data / --val-data name others
    tokenizer.pt          the image tokenizer (``entl tokenizer train``), unless --tokenizer names one
    data_fingerprint.json hashes of the data the first cells trained on; data collected again are checked against it
    runs/<row>/seed-<k>/  a training run (model seed k, data seed k) with eval/<task>-<split>.json
    runs/entl/model-<m>-data-<d>/   the sensitivity cells (one of the two seeds fixed at 0)
    study.json, study.md, success_vs_frames.png, success_by_seed.png

Every stage re-uses what is on disk: collection and tokenizer training resume, a run whose
checkpoint reached the requested step is not trained again (a shorter one continues with
``--resume``), and an evaluation JSON written with the same settings (episodes, eval seed,
training length, temperature, agent options) is not recomputed; a cell with all its evaluations
done needs no checkpoint. Killing the study loses at most the unsaved part of one stage. Its
record (``entl.study.record``: ``--export``, or ``--record REC`` after every cell) carries it to
another machine.
Training and evaluation run in this process through ``entl.cli.main`` and ``run_eval``; with
``jobs`` > 1 up to that many cells run at once, each in a spawned process of its own (no
progress bars), while this process keeps the timings. Cells are independent, so the order in
which they finish changes no figure.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import multiprocessing
import os
import shutil
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from entl.data.store import not_a_dataset
from entl.errors import EntlError
from entl.fileio import atomic_path, atomic_write_json
from entl.machine import describe
from entl.study.aggregate import PLOTS, build_study, cell_name, load_cells, machines_by_invocation, render_markdown
from entl.study.presets import POSE_HEAD_LOCALIZATION, ROWS, StudyPreset, eval_options, eval_task, has_ppo, row_model
from entl.study.record import FINGERPRINT, check_data, code_commit

EVAL_SEED = 0  # one fixed episode set for every row, seed and study
RUNNING_EVERY = 600  # seconds between the lines a parallel study prints of its running cells
NAV = [("pointnav", "val"), ("pointnav", "shift"), ("objectnav", "val"), ("objectnav", "shift")]
PUBLISH_BEGIN, PUBLISH_END = "<!-- entl-study:begin -->", "<!-- entl-study:end -->"


@dataclass
class StudyConfig:
    preset: StudyPreset
    out: str
    seeds: int = 3
    rows: tuple[str, ...] = ()
    data: str | None = None
    val_data: str | None = None
    tokenizer: str | None = None
    quiet: bool = False
    publish: str | None = None
    jobs: int = 1
    """cells trained and evaluated at once, each in its own process (e.g. one per core)"""
    record: str | None = None
    """a directory to keep the study's record in (``entl study --export``), updated after each cell"""

    def __post_init__(self):
        if self.seeds < 1:
            raise ValueError(f"--seeds must be ≥ 1, got {self.seeds}")
        if self.jobs < 1:
            raise ValueError(f"--jobs must be ≥ 1, got {self.jobs}")
        self.rows = tuple(self.rows or self.preset.rows)


def plan_cells(rows, seeds: int, sensitivity=("data", "model")) -> list[tuple[str, int, int]]:
    """(row, model seed, data seed) of every cell: the grid k × k for each row, and for ``entl``
    the data orders 0..K-1 under model seed 0 and the model seeds 0..K-1 under data seed 0."""
    cells = []
    for row in rows:
        cells += [(row, k, k) for k in range(seeds)]
        if row == "entl":
            if "data" in sensitivity:
                cells += [(row, 0, d) for d in range(1, seeds)]
            if "model" in sensitivity:
                cells += [(row, m, 0) for m in range(1, seeds)]
    return cells


def eval_plan(kind: str, grid: bool = True) -> list[tuple[str, str]]:
    """(task, split) a row's runs are evaluated on: ENTL has pose and frame heads; PPO trains one
    task. A sensitivity cell (``grid`` False: one seed fixed at 0) skips ``shift``, which no
    sensitivity figure reads."""
    if kind == "entl":
        plan = NAV + [("localization", "val"), (POSE_HEAD_LOCALIZATION, "val"), ("frames", "val")]
    elif kind == "ppo":
        plan = [("pointnav", "val"), ("pointnav", "shift")]
    else:
        plan = list(NAV)
    return plan if grid else [(task, split) for task, split in plan if split != "shift"]


def eval_settings(preset: StudyPreset, row: str, task: str, split: str, target: int) -> dict:
    """What an evaluation result records under ``study``: a result with other settings is redone."""
    nav = task in ("pointnav", "objectnav")
    settings = {"task": task, "split": split, "episodes": preset.episodes if nav else preset.aux_episodes,
                "seed": EVAL_SEED, "trained": target}
    temperature = preset.temperature if nav else 0.0
    if temperature:  # absent when greedy, so results evaluated before the setting stay valid
        settings["temperature"] = temperature
    extra = eval_options(row, task)
    if extra:  # likewise absent when the row has none
        settings["options"] = extra
    return settings


def evaluated(path: Path, settings: dict) -> bool:
    """Whether ``path`` holds a result with these settings (a damaged file is recomputed)."""
    try:
        return json.loads(path.read_text()).get("study") == settings
    except (OSError, ValueError):
        return False


def cell_target(preset: StudyPreset, kind: str) -> int:
    """What a cell trains to: env steps for PPO, optimiser steps for the others."""
    return ppo_frames(preset) if kind == "ppo" else preset.steps


def cell_evaluated(preset: StudyPreset, row: str, run: Path, grid: bool = True) -> bool:
    """Whether every evaluation the cell at ``run`` plans is on disk with its current settings: such a
    cell is finished and needs no checkpoint (a study carried to another machine by its record)."""
    kind = ROWS[row].kind
    target = cell_target(preset, kind)
    return all(evaluated(run / "eval" / f"{task}-{split}.json", eval_settings(preset, row, task, split, target))
               for task, split in eval_plan(kind, grid))


def ppo_frames(preset: StudyPreset) -> int:
    return preset.ppo_frames


def trained(run: Path, kind: str, target: int) -> bool:
    """Whether ``run``'s checkpoint on disk has reached ``target`` steps (frames for PPO): the
    checkpoint's own count, as the log's last line is written before the final save."""
    if kind == "ppo":
        from entl.baselines.ppo import saved_frames

        frames = saved_frames(run / "last.zip")
        return frames is not None and frames >= target
    from entl.report.demo import _finished

    return _finished(run, target)


class Study:
    def __init__(self, cfg: StudyConfig):
        self.cfg, self.p = cfg, cfg.preset
        self.out = Path(cfg.out)
        self.threads = [] if self.p.threads is None else ["--threads", str(self.p.threads)]
        self.quiet = ["--quiet"] if cfg.quiet else []
        self.progress = self._session_update  # a worker process counts instead (see _cell_job)

    # -- bookkeeping ---------------------------------------------------------------------------

    def _entl(self, argv: list[str], what: str) -> None:
        from entl.cli import main as entl

        code = entl(argv)
        if code:
            raise EntlError(f"{what} failed (exit {code}); see the message above, fix it and re-run the same "
                            "`entl study` command (finished cells are kept)")

    def _say(self, text: str) -> None:
        print(text, flush=True)

    def _record_config(self) -> None:
        path = self.out / "study_config.json"
        rows, seeds = list(self.cfg.rows), self.cfg.seeds
        try:
            old = read_study_config(self.out) if path.exists() else None
        except EntlError:  # damaged: written afresh from this invocation (the cells on disk stay)
            old = None
        if old is not None:
            if old.get("preset", {}).get("name") != self.p.name:
                raise EntlError(f"{self.out} holds a study of preset {old.get('preset', {}).get('name')!r}; re-run it "
                                f"with --preset {old.get('preset', {}).get('name')} or choose another --out")
            # its data stay what its first invocation collected (one recorded before the setting: without)
            recorded = bool(old.get("preset", {}).get("randomize_appearance", False))
            if recorded != self.p.randomize_appearance:
                self._say(f"entl study: {self.out} was started {'with' if recorded else 'without'} randomized "
                          f"appearance in its train tours (and PPO's houses); it continues so")
                self.p = dataclasses.replace(self.p, randomize_appearance=recorded)
                self.cfg = dataclasses.replace(self.cfg, preset=self.p)
            # a study grows: rows and seeds of earlier invocations stay in its tables
            rows = list(dict.fromkeys(old.get("rows", []) + rows))
            seeds = max(seeds, old.get("seeds", 0))
        # rows, seeds: every row and seed the study has run; invocation_*: what this invocation plans (--status)
        atomic_write_json(path, {"preset": dataclasses.asdict(self.p), "rows": rows,
                                 "invocation_rows": list(self.cfg.rows), "seeds": seeds,
                                 "invocation_seeds": self.cfg.seeds,
                                 "ppo_frames": ppo_frames(self.p) if has_ppo(rows) else None,
                                 "data": str(self.train_dir), "val_data": str(self.val_dir),
                                 "tokenizer": str(self.tok),
                                 "tokenizer_hash": (old or {}).get("tokenizer_hash")})

    def _check_tokenizer(self) -> None:
        """The study's cells all read one tokenizer's tokens: the first invocation records its hash,
        a later one (another machine, another --tokenizer) must bring the same tokenizer."""
        from entl.tokenizer import Tokenizer

        path = self.out / "study_config.json"
        config = json.loads(path.read_text())
        now = Tokenizer.load(self.tok).hash
        if config.get("tokenizer_hash") not in (None, now):
            raise EntlError(f"{self.tok} is not the tokenizer this study's cells were trained on (hash "
                            f"{now[:12]}, recorded {config['tokenizer_hash'][:12]}); continue with the study's own "
                            f"tokenizer (its record's tokenizer.pt), or start a new --out")
        atomic_write_json(path, {**config, "tokenizer_hash": now})

    def _session_update(self, **counts) -> None:
        for k, v in counts.items():
            self.session[k] = self.session.get(k, 0) + v
        self.session["seconds"] = round(time.time() - self.started, 1)
        atomic_write_json(self.out / "timings.json", {"sessions": self.sessions})

    # -- stages ----------------------------------------------------------------------------------

    def prepare_data(self) -> None:
        p = self.p
        splits = (("train", self.train_dir, p.train_frames, self.cfg.data),
                  ("val", self.val_dir, p.val_frames, self.cfg.val_data))
        # what the command names is checked first: a wrong path fails now, not after a collection
        for split, d, _, given in splits:
            if given and not (d / "manifest.json").exists():
                raise EntlError(f"--{'data' if split == 'train' else 'val-data'}: {not_a_dataset(d)}")
        if self.cfg.tokenizer and not self.tok.exists():
            raise EntlError(f"--tokenizer {self.tok} does not exist; give a file from `entl tokenizer train` "
                            "or leave --tokenizer out to train one")
        if self.tok.exists():
            self._check_tokenizer()
        for split, d, frames, given in splits:
            if given:
                continue
            self._say(f"== collect {split}: {frames} frames -> {d} ==")
            self._entl(self.collect_argv(split, d, frames), f"collecting {split} data")
        if not self.tok.exists():
            self._say(f"== tokenizer ({p.tokenizer_preset}, {p.tokenizer_steps} steps) -> {self.tok} ==")
            self._entl(["tokenizer", "train", "--data", str(self.train_dir), "--out", str(self.tok), "--preset",
                        p.tokenizer_preset, "--steps", str(p.tokenizer_steps), "--seed", "0", *self.threads,
                        *self.quiet], "tokenizer training")
            self._check_tokenizer()
        latents = ["--latents"] if any("latents" in ROWS[r].args for r in self.cfg.rows) else []
        for d in (self.train_dir, self.val_dir):  # a no-op when the view exists
            self._entl(["tokenizer", "encode", "--tokenizer", str(self.tok), "--data", str(d), *latents,
                        *self.threads, *self.quiet], f"tokenizing {d}")
        # a study continued from its record on another machine collects its data again: say whether
        # they are the bytes its earlier cells trained on (decoding them takes half a minute for 120k frames)
        self._say(f"== data fingerprint ({FINGERPRINT}) ==")
        differ = check_data(self.out, {"train": self.train_dir, "val": self.val_dir}, progress=not self.cfg.quiet)
        if differ:
            self.session["data_differs"] = differ
            self._say(f"entl study: the data here differ from those the study's earlier cells trained on "
                      f"({FINGERPRINT}), in {len(differ)} shard(s): {'; '.join(differ[:5])}"
                      f"{' ...' if len(differ) > 5 else ''}; recorded in timings.json")

    def collect_argv(self, split: str, out: Path, frames: int) -> list[str]:
        """The ``entl collect`` command of a split's tours: randomized appearance for ``train`` only,
        the val tours (the validation loss) in val's own."""
        p = self.p
        randomize = ["--randomize-appearance"] if p.randomize_appearance and split == "train" else []
        return ["collect", "--split", split, "--frames", str(frames), "--workers", str(p.workers), "--out", str(out),
                "--seed", "0", *p.collect_args, *randomize, *self.quiet]

    def train_argv(self, row: str, m: int, d: int, run: Path, resume: bool) -> list[str]:
        p, spec = self.p, ROWS[row]
        extra = [*spec.args, *p.row_args.get(row, ())]
        tail = ["--out", str(run), "--seed", str(m), *self.threads, *self.quiet, *(["--resume"] if resume else [])]
        if spec.kind == "ppo":
            return ["baseline", "train", "--kind", "ppo", "--task", "pointnav", "--frames", str(ppo_frames(p)),
                    "--device", p.device, *(["--randomize-appearance"] if p.randomize_appearance else []),
                    *p.ppo_args, *extra, *tail]
        from entl.model.config import PRESETS as MODEL_PRESETS

        common = ["--data", str(self.train_dir), "--val-data", str(self.val_dir), "--tokenizer", str(self.tok),
                  "--steps", str(p.steps), "--batch-size", str(p.batch_size), "--lr", str(p.lr), "--warmup",
                  str(p.warmup), "--data-seed", str(d), "--device", p.device]
        if spec.kind == "entl":
            return ["train", "--preset", row_model(spec, p), *common, *extra, *tail]
        # the behaviour-cloning baselines see the windows of the `entl` row's model
        return ["baseline", "train", "--kind", spec.kind, "--window", str(MODEL_PRESETS[p.model]["window"]),
                *common, *extra, *tail]

    def run_cell(self, row: str, m: int, d: int, index: int, total: int) -> None:
        kind = ROWS[row].kind
        run = self.out / "runs" / row / cell_name(m, d)
        target = cell_target(self.p, kind)
        where = f"[{index}/{total}] {row} {run.name}"
        info_path = run / "cell.json"
        info = json.loads(info_path.read_text()) if info_path.exists() else {}
        if not trained(run, kind, target) and not cell_evaluated(self.p, row, run, grid=m == d):
            resume = (run / ("last.zip" if kind == "ppo" else "last.pt")).exists()
            self._say(f"== {where}: {'resume' if resume else 'train'} (model seed {m}, data seed {d}) ==")
            if not resume:
                info = self._set_aside(run, where, info)
            t = time.time()
            try:
                self._entl(self.train_argv(row, m, d, run, resume), f"training {row} {run.name}")
            finally:  # interrupted too: a study resumed over several sessions counts all its training
                info = {**info, "row": row, "model_seed": m, "data_seed": d,
                        "train_seconds": round(info.get("train_seconds", 0) + time.time() - t, 1)}
                run.mkdir(parents=True, exist_ok=True)
                atomic_write_json(info_path, info)
            self.progress(trained=1)
        for task, split in eval_plan(kind, grid=m == d):
            self.run_eval(run, row, task, split, target, where, info, info_path)

    def _set_aside(self, run: Path, where: str, info: dict) -> dict:
        """Before a cell trains from scratch, move the results it holds (a cell carried from a record
        without its checkpoint, retrained because the evaluation plan grew) to ``eval-before-retrain/``:
        they are of the training whose checkpoint is gone, and a result of it kept beside those of the
        new one would mix two models in one cell. Returns the cell's info for the new training."""
        old = sorted((run / "eval").glob("*.json")) if (run / "eval").is_dir() else []
        if not old:
            return info
        aside = run / "eval-before-retrain"
        aside.mkdir(exist_ok=True)
        for path in old:
            path.replace(aside / path.name)
        atomic_write_json(aside / "cell.json", info)
        self._say(f"== {where}: its {len(old)} earlier result(s), of a training whose checkpoint is gone, moved "
                  f"to {aside} ==")
        return {k: v for k, v in info.items() if k not in ("train_seconds", "eval_seconds")}

    def run_eval(self, run: Path, row: str, task: str, split: str, target: int, where: str, info: dict,
                 info_path: Path) -> None:
        path = run / "eval" / f"{task}-{split}.json"
        settings = eval_settings(self.p, row, task, split, target)
        if evaluated(path, settings):
            return
        episodes, temperature, extra = settings["episodes"], settings.get("temperature", 0.0), eval_options(row, task)
        from entl.eval.cli import run_eval

        self._say(f"== {where}: eval {task}/{split}, {episodes} episodes ==")
        t = time.time()
        result = run_eval(str(run), eval_task(task), split=split, episodes=episodes, seed=EVAL_SEED,
                          progress=not self.cfg.quiet, threads=self.p.threads, temperature=temperature, **extra)
        result = {k: v for k, v in result.items() if k != "examples"}
        result["study"] = settings
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, result)
        info.setdefault("eval_seconds", {})[path.stem] = round(time.time() - t, 1)
        atomic_write_json(info_path, info)
        self.progress(evaluated=1)

    def run_parallel(self, cells: list[tuple[str, int, int]]) -> None:
        """Run the cells in ``jobs`` spawned processes, one process per cell; keep the timings
        here, refreshed each minute. A failed cell stops new ones from starting (the running ones
        finish); an interrupt (Ctrl-C) stops them all at once: a re-run resumes from their checkpoints."""
        from multiprocessing.connection import wait

        # spawn: a cell builds MiniWorld envs for its evaluations, and a forked GL context breaks
        ctx = multiprocessing.get_context("spawn")
        self._say(f"== {len(cells)} cells, {self.cfg.jobs} at a time (one process each, no progress bars) ==")
        queue, running, failed = list(enumerate(cells, 1)), {}, []
        said = time.time()
        try:
            while queue or running:
                while queue and not failed and len(running) < self.cfg.jobs:
                    i, cell = queue.pop(0)
                    recv, send = ctx.Pipe(duplex=False)
                    proc = ctx.Process(target=_cell_job, args=(self.cfg, self.paths(), cell, i, len(cells), send))
                    proc.start()
                    send.close()
                    running[proc.sentinel] = (proc, recv, cell)
                if not running:
                    break
                for sentinel in wait(list(running), timeout=60):
                    proc, recv, (row, m, d) = running.pop(sentinel)
                    proc.join()
                    counts = recv.recv() if proc.exitcode == 0 and recv.poll() else None
                    recv.close()
                    if counts is None:
                        failed.append(f"{row} {cell_name(m, d)} (exit code {proc.exitcode})")
                        if running:
                            self._say(f"entl study: {failed[-1]} failed; waiting for the {len(running)} cell(s) "
                                      "still running")
                        continue
                    self._session_update(**counts)
                    done = len(cells) - len(queue) - len(running) - len(failed)
                    self._say(f"== {row} {cell_name(m, d)} done ({done}/{len(cells)}){self._time_left()} ==")
                    self._keep_record()
                self._session_update()
                if time.time() - said >= RUNNING_EVERY and running:  # the cells print nothing themselves
                    said = time.time()
                    self._say("== running: " + "; ".join(self.cell_progress(*cell) for _, _, cell in running.values())
                              + " ==")
        except BaseException:  # Ctrl-C or a kill: stop the cells now; their checkpoints are on disk
            for proc, _, _ in running.values():
                proc.join(5)  # a Ctrl-C reached them too: let them exit on their own
                if proc.is_alive():
                    proc.terminate()
                    proc.join(30)
            raise
        if failed:
            raise EntlError(f"{len(failed)} cell(s) failed: {', '.join(failed)}; see the messages above, fix the "
                            "cause and re-run the same `entl study` command (finished cells are kept)")

    def cell_progress(self, row: str, m: int, d: int) -> str:
        """``entl-tiny seed-0 step 800/1600`` (PPO: frames) from the cell's log, or its evaluations."""
        try:
            return self._cell_progress(row, m, d)
        except Exception:  # a progress line must never stop the study
            return f"{row} {cell_name(m, d)} ?"

    def _cell_progress(self, row: str, m: int, d: int) -> str:
        from entl.fileio import read_jsonl

        kind = ROWS[row].kind
        run = self.out / "runs" / row / cell_name(m, d)
        log = read_jsonl(run / "metrics.jsonl")
        key = "frames" if kind == "ppo" else "step"
        done = max((r[key] for r in log if isinstance(r.get(key), (int, float))), default=0)
        target = cell_target(self.p, kind)
        if done < target:
            return f"{row} {run.name} {key} {done}/{target}"
        evals = len(list((run / "eval").glob("*.json"))) if (run / "eval").is_dir() else 0
        return f"{row} {run.name} evaluating ({evals}/{len(eval_plan(kind, grid=m == d))} done)"

    def _keep_record(self) -> None:
        """``--record REC``: the study's record, brought up to date after each finished cell."""
        if not self.cfg.record:
            return
        from entl.study.record import export_study

        try:
            export_study(self.out, self.cfg.record)
        except (OSError, EntlError) as exc:  # a record that cannot be written must not stop the study
            self._say(f"entl study: the record {self.cfg.record} was not updated ({exc})")

    def _time_left(self) -> str:
        """``; about 5.2 h left`` from ``entl study --status``'s estimate ("" if it has none)."""
        from entl.study.status import study_status

        try:
            s = study_status(self.out)
        except (OSError, ValueError, KeyError, EntlError):  # an estimate must never stop the study
            return ""
        rest = f" plus rows not yet measured ({', '.join(s['not_estimated'])})" if s["not_estimated"] else ""
        return f"; about {s['wall_seconds_left'] / 3600:.1f} h left{rest}"

    def paths(self) -> tuple[Path, Path, Path]:
        return self.train_dir, self.val_dir, self.tok

    def run(self) -> Path:
        cfg = self.cfg
        self.out.mkdir(parents=True, exist_ok=True)
        self.train_dir = Path(cfg.data) if cfg.data else self.out / "data" / "train"
        self.val_dir = Path(cfg.val_data) if cfg.val_data else self.out / "data" / "val"
        self.tok = Path(cfg.tokenizer) if cfg.tokenizer else self.out / "tokenizer.pt"
        self._record_config()
        timings = self.out / "timings.json"
        self.sessions = json.loads(timings.read_text())["sessions"] if timings.exists() else []
        self.started = time.time()
        self.session = {"started": time.strftime("%Y-%m-%d %H:%M:%S"), "seconds": 0.0, "trained": 0, "evaluated": 0,
                        "jobs": cfg.jobs, "code": code_commit(), "machine": describe()}
        self.sessions.append(self.session)
        cells = plan_cells(cfg.rows, cfg.seeds, self.p.sensitivity)
        cores = os.cpu_count() or 1
        if cfg.jobs == 1 and self.p.threads == 1 and cores > 1 and len(cells) > 1:
            self._say(f"entl study: each cell uses one thread and this machine has {cores} cores; "
                      f"--jobs {min(cores, len(cells))} would run that many cells at a time")
        with _sigterm_exits():
            try:  # an interrupted invocation's time counts too, its collection and tokenizer included
                if any(ROWS[r].kind != "ppo" for r in cfg.rows):
                    self._session_update()
                    self.prepare_data()
                    self._session_update()
                if cfg.jobs > 1 and len(cells) > 1:
                    self.run_parallel(cells)
                else:
                    for i, (row, m, d) in enumerate(cells, 1):
                        self.run_cell(row, m, d, i, len(cells))
                        self._say(f"== {row} {cell_name(m, d)} done ({i}/{len(cells)}){self._time_left()} ==")
                        self._keep_record()
            finally:
                self._session_update()
        path = write_study(self.out)
        if cfg.publish:
            publish(path, cfg.publish)
        self._keep_record()  # with the tables
        self._say(f"entl study: {len(cells)} cells; this invocation trained {self.session['trained']} and ran "
                  f"{self.session['evaluated']} evaluations in {self.session['seconds']} s; tables: {path}")
        return path


def run_study(cfg: StudyConfig) -> Path:
    return Study(cfg).run()


@contextlib.contextmanager
def _sigterm_exits():
    """Within it a kill (SIGTERM) raises SystemExit, so ``finally`` blocks still record what was
    done (a training's seconds, the study's timings) before the process stops."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():  # only the main thread has signals
        yield
        return
    old = signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _cell_job(cfg: StudyConfig, paths: tuple[Path, Path, Path], cell: tuple[str, int, int], index: int,
              total: int, conn) -> None:
    """One cell in its own process; sends what it trained and evaluated through ``conn``, for the
    timings, and exits 2 on an error it can say in one line (130 on Ctrl-C)."""
    study = Study(dataclasses.replace(cfg, quiet=True))  # several bars on one terminal garble each other
    study.train_dir, study.val_dir, study.tok = paths
    counts = {"trained": 0, "evaluated": 0}

    def count(**kw):
        for k, v in kw.items():
            counts[k] += v

    study.progress = count
    try:
        with _sigterm_exits():
            study.run_cell(*cell, index, total)
    except KeyboardInterrupt:
        sys.exit(130)
    except EntlError as exc:
        print(f"entl study: {cell[0]} {cell_name(*cell[1:])}: {exc}", file=sys.stderr, flush=True)
        sys.exit(2)
    conn.send(counts)
    conn.close()


def read_study_config(out: Path) -> dict:
    """``out/study_config.json``, checked: a missing or damaged one is a clear ``EntlError``."""
    path = out / "study_config.json"
    if not path.exists():
        raise EntlError(f"{out} holds no study (no study_config.json); start one with "
                        f"`entl study --preset P --out {out}`")
    try:
        config = json.loads(path.read_text())
        ok = isinstance(config, dict) and isinstance(config["preset"], dict) and "name" in config["preset"] and \
            isinstance(config["rows"], list) and isinstance(config["seeds"], int)
    except (ValueError, KeyError, TypeError):
        ok = False
    if not ok:
        raise EntlError(f"{path} is damaged (not a study's settings); the same `entl study --preset P --seeds K "
                        f"--out {out}` command writes it again and keeps the finished cells")
    return config


def write_study(out) -> Path:
    """(Re)write study.json, study.md and its plots from what is on disk."""
    out = Path(out)
    config = read_study_config(out)
    preset = dict(config["preset"])
    timings = out / "timings.json"
    sessions = json.loads(timings.read_text())["sessions"] if timings.exists() else []
    wall = sum(s.get("seconds", 0) for s in sessions) if sessions else None
    notes = {"invocations": len(sessions), "jobs": max((s.get("jobs", 1) for s in sessions), default=1)}
    if config.get("ppo_frames"):
        notes["ppo_frames"] = config["ppo_frames"]
    cells = load_cells(out)
    # a study continued on other machines or code: what its cells did not share
    notes["precisions"] = dict(Counter(c["precision"] for c in cells if c.get("precision")))
    notes["precision_rows"] = {pr: dict(Counter(c["row"] for c in cells if c.get("precision") == pr))
                               for pr in notes["precisions"]}
    notes["code"] = list(dict.fromkeys(s["code"] for s in sessions if s.get("code")))
    notes["machines"] = machines_by_invocation(sessions)
    notes["data_differs"] = [i for i, s in enumerate(sessions, 1) if s.get("data_differs")]
    # a row an earlier invocation planned, that the latest one dropped before any of its cells ran, is
    # no part of the study
    planned = set(config.get("invocation_rows") or config["rows"]) | {c["row"] for c in cells}
    study = build_study(cells, rows=[r for r in config["rows"] if r in planned], seeds=config["seeds"],
                        preset=preset, wall_seconds=wall, notes=notes)
    study["data"] = {k: config.get(k) for k in ("data", "val_data", "tokenizer")}
    for name, plot in PLOTS.items():
        plot(study, out / name)
    atomic_write_json(out / "study.json", study)
    md = out / "study.md"
    tmp = md.with_name(md.name + ".tmp")
    tmp.write_text(render_markdown(study))
    tmp.replace(md)
    return md


def publish_target(target) -> str:
    """The text of the page ``--publish`` fills; refused unless it has the study markers (checked
    before a study starts, so that a day's study does not end on a typo)."""
    target = Path(target)
    if not target.is_file():
        raise EntlError(f"--publish {target} is not a file; give the docs page to fill (docs/results.md)")
    text = target.read_text()
    if PUBLISH_BEGIN not in text or PUBLISH_END not in text:
        raise EntlError(f"--publish {target} has no {PUBLISH_BEGIN} ... {PUBLISH_END} markers; add them where "
                        "the latest study goes")
    return text


def publish(study_md, target) -> Path:
    """Put ``study.md`` (headings demoted two levels) between the study markers of ``target``
    and its plots beside it."""
    study_md, target = Path(study_md), Path(target)
    text = publish_target(target)
    body = "\n".join("##" + ln if ln.startswith("#") else ln for ln in study_md.read_text().splitlines())
    for name in PLOTS:
        if study_md.with_name(name).exists():
            with atomic_path(target.with_name(name)) as tmp:
                shutil.copyfile(study_md.with_name(name), tmp)
    head, rest = text.split(PUBLISH_BEGIN, 1)
    _, tail = rest.split(PUBLISH_END, 1)
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(f"{head}{PUBLISH_BEGIN}\n{body}\n{PUBLISH_END}{tail}")
    tmp.replace(target)
    return target


__all__ = ["StudyConfig", "run_study", "write_study", "publish", "plan_cells", "eval_plan"]
