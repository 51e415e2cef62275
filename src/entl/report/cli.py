"""CLI of the report stage: ``entl report RUN --out DIR`` and ``entl demo``."""

from __future__ import annotations

from pathlib import Path

from entl.errors import non_negative_float, positive_int


def add_parser(sub) -> None:
    r = sub.add_parser("report", help="evaluate a trained run and write report.md with tables and pictures")
    r.add_argument("run", help="training run directory (entl train --out)")
    r.add_argument("--out", required=True, help="report directory")
    r.add_argument("--episodes", type=positive_int, default=30,
                   help="navigation episodes per task (half for localization/frames)")
    r.add_argument("--seed", type=int, default=0, help="which fixed evaluation episode set")
    r.add_argument("--temperature", type=non_negative_float, default=0.0,
                   help="sample the agent's navigation actions at this temperature (0 = greedy); "
                        "the greedy agent is then reported beside it")
    r.add_argument("--workers", type=positive_int, default=None,
                   help="evaluations run at a time, each in its own process (default: the CPU cores)")
    r.add_argument("--quiet", action="store_true", help="no progress bars")
    r.set_defaults(func=_report)

    from entl.report.demo import DemoConfig

    d = sub.add_parser("demo", help="the whole pipeline on the quick preset "
                                    "(about 35 min on 2 CPU cores with AMX, an hour without)")
    defaults = DemoConfig()
    d.add_argument("--out", default=defaults.out, help="directory for every stage's output (re-run to resume)")
    for name in ("train_frames", "val_frames", "workers", "tokenizer_steps", "train_steps", "batch_size", "episodes", "seed"):
        d.add_argument("--" + name.replace("_", "-"), type=int if name == "seed" else positive_int,
                       default=getattr(defaults, name))
    d.add_argument("--lr", type=float, default=defaults.lr, help="ENTL learning rate")
    d.add_argument("--temperature", type=non_negative_float, default=defaults.temperature,
                   help="temperature of the agent's navigation actions in the report (0 = greedy)")
    d.add_argument("--noise", default=defaults.noise, help="motion noise of the collected tours: none or stochastic")
    d.add_argument("--perturb", type=float, default=defaults.perturb,
                   help="probability per step of a random motion in the collected tours (DART)")
    d.add_argument("--keep-clear", type=float, default=defaults.keep_clear, metavar="M",
                   help="the expert of the collected tours keeps M metres clear of walls and objects (0 = off)")
    d.add_argument("--quiet", action="store_true", help="no progress bars (the stage lines and timings stay)")
    d.set_defaults(func=_demo)


def _report(args) -> int:
    from entl.report.report import report

    if not Path(args.run).exists():
        raise FileNotFoundError(f"no training run at {args.run}; give the --out directory of `entl train`")
    from entl.rundir import run_kind

    if run_kind(args.run) is not None:  # before minutes of navigation episodes, not after them
        raise ValueError(f"{args.run} is a `{run_kind(args.run)}` baseline run: the report reads ENTL's pose and frame "
                         f"heads; evaluate it with `entl eval --agent {args.run} --task pointnav` (or objectnav)")
    from entl.machine import cores

    path = report(args.run, args.out, episodes=args.episodes, seed=args.seed, progress=not args.quiet,
                  temperature=args.temperature, workers=args.workers or cores())
    print(f"report: {path}")
    return 0


def _demo(args) -> int:
    from entl.report.demo import DemoConfig, run_demo

    cfg = DemoConfig(**{k: getattr(args, k) for k in DemoConfig.__dataclass_fields__})
    run_demo(cfg)
    return 0
