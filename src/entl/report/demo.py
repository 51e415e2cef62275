"""``entl demo``: the whole pipeline on the quick preset, ending in a report.

collect (train + val houses) → tokenizer (quick) → tokenized views → ENTL (entl-tiny) →
evaluation on ``val`` → ``report.md``. Each stage leaves its output in ``--out`` and is skipped
(or resumed) when the demo runs again, so an interrupted demo loses at most one stage's
unfinished part. It takes about 35 minutes on 2 CPU cores with AMX (bf16) and about an hour on
2 AVX2-only cores (fp32).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from entl.errors import EntlError
from entl.fileio import atomic_write_json
from entl.machine import describe, summary


@dataclass
class DemoConfig:
    out: str = "entl-demo"
    train_frames: int = 120000
    """tours to train on: at 40k frames entl-tiny's validation action loss rises after 800 steps; at 120k
    it still falls at 1600 (and every head's validation loss ends lower)"""
    val_frames: int = 3000
    workers: int = 2
    """collection processes, and evaluations the report runs at a time"""
    noise: str = "none"
    """motion noise of the collected tours (navigation is evaluated without; localization with)"""
    perturb: float = 0.2
    """DART perturbation of the expert: the data then shows how to recover from off-path states"""
    keep_clear: float = 0.3
    """the expert keeps this many metres clear of walls and objects (``entl collect --keep-clear``): a
    policy that copies corner-cutting paths ends pinned beside doorways (docs/experiments.md, "Where PointNav fails")"""
    tokenizer_steps: int = 1000
    train_steps: int = 1600
    batch_size: int = 16
    lr: float = 1e-3
    """entl-tiny trains well at 10x the paper's 1e-4 (which is for the 98M ``entl-100m``)"""
    temperature: float = 0.5
    """navigation actions are sampled at this temperature, chosen on the dev episode sets 1 and 2
    (PointNav success, 40 val episodes: greedy 0.325, T = 0.5 0.475; set 1 alone: T = 0.3 0.40,
    0.7 0.35, 1.0 0.35); the report evaluates on set ``seed``, shows the greedy agent too"""
    episodes: int = 20
    seed: int = 0
    quiet: bool = False
    """no progress bars (the stages' own ``--quiet``; the stage lines and timings stay)"""

    def __post_init__(self):
        # here, not in the stage that reads them after half an hour of collection and tokenizer training
        for name, ok, what in (("lr", self.lr > 0, "> 0"), ("perturb", 0 <= self.perturb < 1, "in [0, 1)"),
                               ("keep_clear", self.keep_clear >= 0, "≥ 0"), ("temperature", self.temperature >= 0, "≥ 0")):
            if not ok:
                raise ValueError(f"--{name.replace('_', '-')} {getattr(self, name)}: give a value {what}")


def _stage(name: str, log: list, fn):
    print(f"\n== {name} ==", flush=True)
    t = time.time()
    fn()
    log.append({"stage": name, "seconds": round(time.time() - t, 1)})
    print(f"== {name}: {log[-1]['seconds']} s", flush=True)


def run_demo(cfg: DemoConfig) -> Path:
    from entl.cli import main as entl

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    train_dir, val_dir = out / "data" / "train", out / "data" / "val"
    tok, run, rep = out / "tokenizer.pt", out / "run", out / "report"
    log: list = []
    started = time.time()

    def ok(code):
        if code == 130:  # Ctrl-C in a stage: stop as interrupted, not as a failure to fix
            raise KeyboardInterrupt
        if code:
            raise EntlError(f"demo stage failed (exit {code}); see the message above, fix it and re-run `entl demo`")

    w = str(cfg.workers)
    q = ["--quiet"] if cfg.quiet else []
    how = ["--noise", cfg.noise, "--perturb", str(cfg.perturb), "--keep-clear", str(cfg.keep_clear)]
    _stage("collect train", log, lambda: ok(entl(["collect", "--split", "train", "--frames", str(cfg.train_frames),
                                                 "--workers", w, "--out", str(train_dir), "--seed", str(cfg.seed), *how, *q])))
    _stage("collect val", log, lambda: ok(entl(["collect", "--split", "val", "--frames", str(cfg.val_frames),
                                               "--workers", w, "--out", str(val_dir), "--seed", str(cfg.seed), *how, *q])))
    if tok.exists():  # a finished tokenizer is kept: its views and the run are made from it
        from entl.tokenizer.checkpoint import TOKENIZER_FORMAT, load_checked

        made = load_checked(tok, TOKENIZER_FORMAT, "delete it and re-run the demo").get("meta", {}).get("steps")
        if made is not None and made != cfg.tokenizer_steps:
            raise EntlError(f"{tok} was trained for {made} steps and this demo asks for --tokenizer-steps "
                            f"{cfg.tokenizer_steps}; re-run with --tokenizer-steps {made}, or give another --out")
    else:
        _stage("tokenizer", log, lambda: ok(entl(["tokenizer", "train", "--data", str(train_dir), "--out", str(tok),
                                                 "--preset", "quick", "--steps", str(cfg.tokenizer_steps),
                                                 "--seed", str(cfg.seed), *q])))
    _stage("tokenize", log, lambda: [ok(entl(["tokenizer", "encode", "--tokenizer", str(tok), "--data", str(d), *q]))
                                     for d in (train_dir, val_dir)])
    _stage("tokenizer eval", log, lambda: ok(entl(["tokenizer", "eval", "--tokenizer", str(tok), "--data", str(val_dir),
                                                   "--json", str(out / "tokenizer_eval.json")])))
    if not _finished(run, cfg.train_steps):
        resume = ["--resume"] if (run / "last.pt").exists() else []
        _stage("train ENTL", log, lambda: ok(entl(["train", "--data", str(train_dir), "--val-data", str(val_dir),
                                                   "--tokenizer", str(tok), "--preset", "entl-tiny", "--out", str(run),
                                                   "--steps", str(cfg.train_steps), "--batch-size", str(cfg.batch_size),
                                                   "--lr", str(cfg.lr),
                                                   "--seed", str(cfg.seed), "--data-seed", str(cfg.seed), *resume, *q])))
    _stage("evaluate + report", log, lambda: ok(entl(["report", str(run), "--out", str(rep),
                                                      "--episodes", str(cfg.episodes), "--seed", str(cfg.seed),
                                                      "--temperature", str(cfg.temperature), "--workers", w, *q])))
    total = round(time.time() - started, 1)
    machine = describe()
    path = out / "demo_timings.json"
    try:  # a re-run skips finished stages: their times stay, from the invocation that ran them
        earlier = json.loads(path.read_text()).get("stages", []) if path.exists() else []
    except ValueError:
        earlier = []
    ran = {s["stage"] for s in log}
    kept = [{**s, "earlier": True} for s in earlier if s.get("stage") not in ran]
    atomic_write_json(path, {"stages": kept + log, "total_seconds": total, "machine": machine})
    print(f"\nentl demo: done in {total} s on {summary(machine)}; report: {rep / 'report.md'}")
    return rep / "report.md"


def _finished(run: Path, steps: int) -> bool:
    """Whether ``run``'s checkpoint has reached ``steps``: its own step, not the log's, which holds the
    last step's line before the final validation and save (a kill between them leaves it ahead)."""
    from entl.train.checkpoint import checkpoint_step

    step = checkpoint_step(run / "last.pt")
    return step is not None and step >= steps
