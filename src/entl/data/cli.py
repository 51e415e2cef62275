"""CLI of the dataset stage: ``entl collect`` and ``entl data info|verify``."""

from __future__ import annotations

import sys

from entl.errors import positive_int
from entl.fileio import to_json


def add_parser(sub) -> None:
    p = sub.add_parser("collect", help="collect expert tours into a zarr dataset (resumable)")
    p.add_argument("--split", default="train", help="house family: train, val, dev or shift")
    p.add_argument("--frames", type=int, required=True, help="collect until the dataset holds this many frames")
    p.add_argument("--workers", type=int, default=1, help="parallel collection processes")
    p.add_argument("--out", required=True, help="dataset directory (re-run the same command to resume)")
    p.add_argument("--resolution", type=int, default=64, help="frame size: 64, 128 or 256")
    p.add_argument("--noise", default="none", help="motion noise profile: none or stochastic")
    p.add_argument("--perturb", type=float, default=0.0,
                   help="probability per step of a random motion instead of the expert's (DART; a "
                        "MoveAhead goes on until a wall blocks it); the expert's action stays the label")
    p.add_argument("--keep-clear", type=float, default=0.0, metavar="M",
                   help="the expert keeps M metres clear of walls and objects where it can (through the middle of "
                        "doorways), at a cost up to 3× per metre beside them; 0: plain shortest paths")
    p.add_argument("--randomize-appearance", action="store_true",
                   help="recolour each house's textures and draw its white light (appearance randomization): "
                        "the same houses and tours, other pixels")
    p.add_argument("--seed", type=int, default=0, help="collection seed (episode seeds derive from it)")
    p.add_argument("--episodes-per-shard", type=positive_int, default=None, help="episodes per shard store (default 2)")
    p.add_argument("--policy", help="an ENTL run that drives PointNav episodes instead of expert tours; the "
                                    "expert's action at each state it reaches is the label (DAgger)")
    p.add_argument("--explore", nargs="?", const="pointnav", metavar="TASK",
                   help="episodes of TASK (pointnav, the default, or objectnav) driven by the exploring expert, "
                        "which plans over only what it has seen, instead of tours; with --policy it labels "
                        "the policy's PointNav episodes")
    p.add_argument("--temperature", type=float, help="with --policy: its action temperature (default 0.5)")
    p.add_argument("--expert-prob", type=float,
                   help="with --policy: probability per step of taking the expert's action instead (DAgger's beta, "
                        "default 0)")
    p.add_argument("--max-steps", type=int,
                   help="with --policy or --explore: frames per episode at most (default 300)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_collect)

    d = sub.add_parser("data", help="inspect or verify a dataset")
    dsub = d.add_subparsers(dest="data_command", metavar="ACTION", parser_class=type(d))
    dsub.required = True
    i = dsub.add_parser("info", help="frames, episodes, shards, episode lengths")
    i.add_argument("dir")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=_info)
    v = dsub.add_parser("verify", help="check checksums and structure; non-zero exit names bad shards")
    v.add_argument("dir")
    v.add_argument("--quiet", action="store_true", help="no progress bar")
    v.set_defaults(func=_verify)


def _collect(args) -> int:
    from entl.data.collect import EPISODES_PER_SHARD, collect, explore_settings, policy_settings

    if args.policy and args.perturb:
        raise ValueError("--perturb perturbs the expert; with --policy the policy drives (see --expert-prob)")
    if not args.policy:  # the expert drives: these would be ignored
        for flag, value in (("--temperature", args.temperature), ("--expert-prob", args.expert_prob)):
            if value is not None:
                raise ValueError(f"{flag} is for --policy runs; the expert drives these episodes and takes no {flag}")
    if not (args.policy or args.explore) and args.max_steps is not None:
        raise ValueError("--max-steps is for --policy and --explore episodes; a tour runs until it has seen "
                         "its house's objects")
    max_steps = 300 if args.max_steps is None else args.max_steps
    policy = (policy_settings(args.policy, 0.5 if args.temperature is None else args.temperature,
                              args.expert_prob or 0.0, max_steps) if args.policy else None)
    explore = explore_settings(args.explore, max_steps) if args.explore else None
    m = collect(args.out, args.frames, workers=args.workers, split=args.split, resolution=args.resolution,
                noise=args.noise, perturb=args.perturb, seed=args.seed,
                episodes_per_shard=args.episodes_per_shard or EPISODES_PER_SHARD,
                progress=not args.quiet, policy=policy, explore=explore, keep_clear=args.keep_clear,
                randomize_appearance=args.randomize_appearance)
    print(f"{args.out}: {m['frames']} frames, {m['episodes']} episodes, {len(m['shards'])} shards, "
          f"shortest episode {m['min_episode_len']} steps")
    return 0


def _info(args) -> int:
    from entl.data.verify import info

    out = info(args.dir)
    if args.json:
        print(to_json(out))
    else:
        for k, v in out.items():
            print(f"{k:<18} {v}")
    return 0


def _verify(args) -> int:
    from entl.data.verify import verify

    problems = verify(args.dir, progress=not args.quiet)
    for line in problems:
        print(f"{args.dir}/{line}", file=sys.stderr)
    if problems:
        print(f"{len(problems)} damaged shard(s); delete them and re-run `entl collect` with the same settings "
              f"to remake them", file=sys.stderr)
        return 1
    print(f"{args.dir}: all shards intact")
    return 0
