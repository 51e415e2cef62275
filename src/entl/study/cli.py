"""CLI of the study: ``entl study --preset P --seeds K --out DIR`` (re-run to resume)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from entl.errors import positive_int


def add_parser(sub) -> None:
    from entl.study.presets import PRESETS, ROWS

    p = sub.add_parser("study", help="baselines, ablations, scaling and seed sensitivity: the paper's tables "
                                     "with 95%% intervals over seeds (resumable)")
    p.add_argument("--preset", choices=tuple(PRESETS), help="smoke (minutes), cpu (about a day on 2 cores with --jobs 2) or gpu")
    p.add_argument("--seeds", type=positive_int, default=3, help="K: model seed k with data seed k, k = 0..K-1")
    p.add_argument("--out", required=True, help="study directory (re-run the same command to resume)")
    p.add_argument("--rows", help=f"comma-separated rows (default: the preset's); valid: {', '.join(ROWS)}")
    p.add_argument("--data", help="re-use this training dataset (entl collect) instead of collecting one")
    p.add_argument("--val-data", help="re-use this validation dataset")
    p.add_argument("--tokenizer", help="re-use this tokenizer file instead of training one")
    p.add_argument("--randomize-appearance", action="store_true",
                   help="collect the train tours with randomized textures and light (entl collect "
                        "--randomize-appearance) and train PPO in houses drawn so; a study keeps what its first "
                        "invocation chose")
    p.add_argument("--publish", metavar="FILE", help="also put study.md into FILE between its study markers "
                                                     "(docs/results.md)")
    p.add_argument("--aggregate-only", action="store_true",
                   help="train and evaluate nothing: rewrite study.md/json from what DIR holds")
    p.add_argument("--status", action="store_true",
                   help="train and evaluate nothing: say what DIR's cells have done and how long the rest will take")
    p.add_argument("--export", metavar="REC",
                   help="train and evaluate nothing: copy DIR's record (settings, tokenizer, finished cells' logs "
                        "and evaluations, and their tables; no checkpoints or data) to REC. Copy REC to a new DIR "
                        "and re-run the study there to continue it on another machine")
    p.add_argument("--record", metavar="REC", help="keep the study's record (as --export writes it) in REC, "
                                                   "brought up to date after each finished cell")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--jobs", type=positive_int, default=1,
                   help="cells trained and evaluated at once, each in its own process; with the cpu preset's "
                        "one thread per cell, one job per core (default 1)")
    p.set_defaults(func=_study)


def _study(args) -> int:
    from entl.study.runner import StudyConfig, publish, publish_target, run_study, write_study

    if args.status and (args.aggregate_only or args.publish):
        raise ValueError("--status only reports on DIR; run it alone, and --aggregate-only [--publish FILE] "
                         "as a separate command")
    if args.export:
        if args.status or args.aggregate_only or args.publish:
            raise ValueError("--export only copies DIR's record; run --status, --aggregate-only or --publish "
                             "as a separate command")
        from entl.study.record import export_study

        rec = export_study(args.out, args.export)
        left = f"; left out, part-way: {', '.join(rec['left_out'])}" if rec["left_out"] else ""
        print(f"entl study: record of {len(rec['cells'])} finished cell(s), {rec['bytes'] / 1e6:.1f} MB -> "
              f"{args.export}{left}")
        return 0
    if args.publish:
        publish_target(args.publish)

    if args.status:
        from entl.study.status import render_status, study_status

        print(render_status(study_status(args.out)))
        return 0
    if args.aggregate_only:
        path = write_study(args.out)
        if args.publish:
            publish(path, args.publish)
        print(f"entl study: tables rewritten: {path}")
        return 0
    if not args.preset:
        raise ValueError("--preset is required (smoke, cpu or gpu) except with --aggregate-only, --status or --export")
    from entl.study.presets import get_preset, parse_rows

    preset = get_preset(args.preset)
    if args.randomize_appearance:
        preset = dataclasses.replace(preset, randomize_appearance=True)
    for flag, path in (("--data", args.data), ("--val-data", args.val_data), ("--tokenizer", args.tokenizer)):
        if path and not Path(path).exists():  # said now, not after collecting the rest
            raise FileNotFoundError(f"{flag} {path} does not exist")
    cfg = StudyConfig(preset=preset, out=args.out, seeds=args.seeds, rows=parse_rows(args.rows, preset),
                      data=args.data, val_data=args.val_data, tokenizer=args.tokenizer, quiet=args.quiet,
                      publish=args.publish, jobs=args.jobs, record=args.record)
    run_study(cfg)
    return 0
