"""``entl eval``: score an agent on a fixed, seeded episode set and write JSON."""

from __future__ import annotations

import json
from pathlib import Path

NAV_TASKS = ("pointnav", "objectnav")


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate an agent on a fixed, seeded episode set")
    p.add_argument("--agent", required=True, help="expert, random, or a training run directory")
    p.add_argument("--task", required=True, help="pointnav or objectnav")
    p.add_argument("--split", default="val", help="val or shift (train houses are for training)")
    p.add_argument("--episodes", type=int, default=30, help="number of episodes of the fixed set")
    p.add_argument("--seed", type=int, default=0, help="which fixed episode set")
    p.add_argument("--noise", default="none", help="motion noise profile: none or stochastic")
    p.add_argument("--resolution", type=int, default=64, help="frame size: 64, 128 or 256")
    p.add_argument("--json", dest="json_out", default=None, help="write the result here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_eval)


def _eval(args) -> int:
    from entl.errors import check_choice

    check_choice("task", args.task, NAV_TASKS)
    check_choice("split", args.split, ("val", "shift"))
    if args.episodes <= 0:
        raise ValueError(f"--episodes must be positive, got {args.episodes}")
    from entl.eval.agents import make_agent
    from entl.eval.harness import evaluate, format_table

    agent = make_agent(args.agent, args.task, seed=args.seed)
    result = evaluate(agent, args.task, split=args.split, episodes=args.episodes, seed=args.seed,
                      noise=args.noise, resolution=args.resolution, progress=not args.quiet)
    print(format_table(result))
    if args.json_out:
        Path(args.json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_out).write_text(json.dumps(result, indent=2))
    return 0
