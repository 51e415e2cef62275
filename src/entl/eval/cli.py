"""``entl eval``: score an agent on a fixed, seeded episode set and write JSON; ``entl compare``:
the paired difference of two such results."""

from __future__ import annotations

from pathlib import Path

from entl.errors import non_negative_float, positive_int
from entl.fileio import atomic_write_json, check_output_file

NAV_TASKS = ("pointnav", "objectnav")
TASKS = NAV_TASKS + ("localization", "frames", "goal-probe")


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate an agent on a fixed, seeded episode set")
    p.add_argument("--agent", required=True, help="expert, random, or a training run directory")
    p.add_argument("--task", required=True,
                   help="pointnav, objectnav, localization, frames, or goal-probe (ENTL runs: does the Stop "
                        "depend on the ObjectNav goal? read on the run's validation tours)")
    p.add_argument("--split", default="val",
                   help="val or shift (reported), dev (val's family in other houses: for choosing settings), "
                        "or one of shift's changes alone on its base family's episodes: shift-textures, "
                        "shift-light (val houses), shift-layout (shift houses, train textures and light)")
    p.add_argument("--episodes", type=int, default=None,
                   help="number of episodes of the fixed set (default 30; goal-probe: windows, default 200)")
    p.add_argument("--seed", type=int, default=0, help="which fixed episode set")
    p.add_argument("--noise", default=None,
                   help="motion noise profile: none or stochastic (default: none; stochastic for localization)")
    p.add_argument("--pose-sensor", default="none", help="learned agents: none (own predicted pose) or gt")
    p.add_argument("--temperature", type=non_negative_float, default=0.0, help="learned agents: 0 = greedy actions")
    p.add_argument("--pose-head-weight", type=float, default=None,
                   help="ENTL runs: weight of the pose head's motion against the commanded one in the own "
                        "pose estimate (1 = the head alone, 0 = commanded motion, the head telling blocked moves)")
    p.add_argument("--heading-weight", type=float, default=None,
                   help="ENTL runs: the same weight for the heading alone (default: --pose-head-weight's)")
    p.add_argument("--stop-gate", type=float, default=None, metavar="P",
                   help="ObjectNav, ENTL runs with the object head (entl-pixels): Stop only where that head gives "
                        "the goal's category probability >= P of being in view (choose P on --split dev)")
    p.add_argument("--tokenizer", default=None, help="learned agents: tokenizer file, if not where training left it")
    p.add_argument("--threads", type=positive_int, default=1,
                   help="torch threads for learned agents (one frame per step: 1 is fastest for small models)")
    p.add_argument("--resolution", type=int, help="frame size: 64, 128 or 256 (default 64; frames and localization: "
                   "the run tokenizer's)")
    p.add_argument("--json", dest="json_out", default=None, help="write the result here")
    p.add_argument("--maps", default=None,
                   help="pointnav/objectnav: draw each episode's top-down map (path, blocked moves, goal) in this directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_eval)

    c = sub.add_parser("compare", help="paired difference of two navigation results on the same episode set")
    c.add_argument("a", metavar="A.json", help="result of entl eval --json (the reference)")
    c.add_argument("b", metavar="B.json", help="result of another agent on the same episode set")
    c.add_argument("--json", dest="json_out", default=None, help="write the comparison here")
    c.set_defaults(func=_compare)


def _compare(args) -> int:
    from entl.eval.compare import compare, format_comparison, load_result

    if args.json_out:
        check_output_file(args.json_out, "--json")
    result = {**compare(load_result(args.a), load_result(args.b)), "file_a": args.a, "file_b": args.b}
    print(format_comparison(result))
    if args.json_out:
        Path(args.json_out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(args.json_out, result)
    return 0


def _eval(args) -> int:
    check_args(args.task, args.split, args.episodes)
    if args.json_out:
        check_output_file(args.json_out, "--json")  # before the episodes, not after them
    episodes = args.episodes or (200 if args.task == "goal-probe" else 30)
    result = run_eval(args.agent, args.task, split=args.split, episodes=episodes, seed=args.seed,
                      noise=args.noise, resolution=args.resolution, progress=not args.quiet,
                      pose_sensor=args.pose_sensor, temperature=args.temperature, threads=args.threads,
                      tokenizer=args.tokenizer, head_weight=args.pose_head_weight,
                      heading_weight=args.heading_weight, maps=args.maps, stop_gate=args.stop_gate)
    print(format_result(result))
    if args.json_out:
        write_result(result, args.json_out)
    return 0


def check_args(task: str, split: str, episodes: int | None) -> None:
    """The task, the split (an evaluation family: never ``train``) and a positive episode count."""
    from entl.envs.house import SHIFT_FACTORS
    from entl.errors import check_choice

    check_choice("task", task, TASKS)
    check_choice("split", split, ("val", "shift", "dev", *SHIFT_FACTORS))
    if episodes is not None and episodes <= 0:
        raise ValueError(f"--episodes must be positive, got {episodes}")


def run_eval(agent_spec: str, task: str, *, split="val", episodes=30, seed=0, noise=None, resolution=None,
             progress=True, pose_sensor="none", temperature=0.0, threads: int | None = 1,
             tokenizer: str | None = None, head_weight: float | None = None,
             heading_weight: float | None = None, maps: str | None = None, stop_gate: float | None = None) -> dict:
    """The Python API behind ``entl eval``: one task's result dict. ``resolution``: the env's frames
    (default 64; frames and localization: the run's tokenizer's)."""
    from entl.errors import check_choice
    from entl.eval.agents import make_agent

    check_args(task, split, episodes)

    if threads and agent_spec not in ("expert", "random"):
        import torch

        torch.set_num_threads(threads)

    check_choice("--pose-sensor", pose_sensor, ("none", "gt"))
    if agent_spec in ("expert", "random"):
        learned = (("--pose-sensor", pose_sensor, "none"), ("--temperature", temperature, 0.0),
                   ("--tokenizer", tokenizer, None), ("--pose-head-weight", head_weight, None),
                   ("--heading-weight", heading_weight, None), ("--stop-gate", stop_gate, None))
        given = [flag for flag, value, default in learned if value != default]
        if given:
            raise ValueError(f"{', '.join(given)} set a learned agent; the {agent_spec} agent has no such setting: drop "
                             f"{'it' if len(given) == 1 else 'them'}, or give a training run as --agent")
    if task in NAV_TASKS:
        from entl.eval.harness import evaluate

        opts = ({"pose_sensor": pose_sensor, "temperature": temperature, "tokenizer": tokenizer}
                if agent_spec not in ("expert", "random") else {})
        if stop_gate is not None and task != "objectnav":
            raise ValueError(f"--stop-gate checks the ObjectNav goal's category; --task {task} has none: drop it")
        for k, w in (("head_weight", head_weight), ("heading_weight", heading_weight), ("stop_gate", stop_gate)):
            if w is not None:
                opts[k] = w
        agent = make_agent(agent_spec, task, seed=seed, **opts)
        return evaluate(agent, task, split=split, episodes=episodes, seed=seed, noise=noise or "none",
                        resolution=resolution or 64, progress=progress, maps=maps)
    if maps or stop_gate is not None:
        flag = "--maps draws" if maps else "--stop-gate gates the Stop of"
        raise ValueError(f"{flag} navigation episodes (pointnav, objectnav), not --task {task}")
    from entl.rundir import run_kind

    if agent_spec in ("expert", "random") or run_kind(agent_spec) is not None:
        raise ValueError(f"--task {task} needs a trained ENTL run as --agent (it reads the model's pose/frame heads); "
                         f"{agent_spec} is not one")
    from entl.agent import Agent

    # what the navigation tasks read, and these do not: refused rather than dropped without a word
    unused = [flag for flag, given, tasks in (
        ("--temperature", temperature != 0.0, ("localization", "frames", "goal-probe")),
        ("--pose-sensor gt", pose_sensor != "none", ("localization", "frames", "goal-probe")),
        ("--noise", noise is not None, ("frames", "goal-probe")),
        ("--pose-head-weight/--heading-weight", head_weight is not None or heading_weight is not None,
         ("frames", "goal-probe")),
        ("--resolution", resolution is not None, ("goal-probe",))) if given and task in tasks]
    if unused:
        raise ValueError(f"--task {task} does not read {', '.join(unused)}: drop "
                         f"{'it' if len(unused) == 1 else 'them'}")
    if task == "goal-probe":
        from entl.eval.goal_probe import run_goal_probe

        if split != "val":
            raise ValueError("--task goal-probe reads the run's validation tours (val houses); drop --split")
        return run_goal_probe(agent_spec, tokenizer=tokenizer, n_windows=episodes, seed=seed, progress=progress)
    if task == "localization":
        from entl.eval.localization import evaluate_localization

        agent = Agent.from_checkpoint(agent_spec, tokenizer=tokenizer, head_weight=head_weight,
                                      heading_weight=heading_weight)
        return evaluate_localization(agent, split=split, episodes=episodes, seed=seed,
                                     noise=noise or "stochastic", progress=progress, resolution=resolution)
    from entl.eval.frames import evaluate_frames

    agent = Agent.from_checkpoint(agent_spec, pose_sensor="gt", tokenizer=tokenizer)
    return evaluate_frames(agent, split=split, episodes=episodes, seed=seed, progress=progress, resolution=resolution)


def write_result(result: dict, path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, {k: v for k, v in result.items() if k != "examples"})


def format_result(result: dict) -> str:
    from entl.eval.harness import format_table

    if result["task"] in NAV_TASKS:
        return format_table(result)
    if result["task"] == "goal-probe":
        from entl.eval.goal_probe import format_probe

        return format_probe(result)
    if result["task"] == "localization":
        return (f"localization ({result['split']}, {result['noise']} motion, {result['episodes']} x {result['steps']} steps): "
                f"error {result['error_mean']:.3f} ± {result['error_ci95']:.3f} m (std {result['error_std']:.3f}); "
                f"dead reckoning {result['dead_reckoning_error_mean']:.3f} m"
                + (f", with a compass {result['compass_error_mean']:.3f} m" if "compass_error_mean" in result else ""))
    keys = ("ssim_1step", "ssim_5step_reseed", "ssim_5step_noreseed", "repeat_last_ssim",
            "repeat_last_tokenized_ssim", "tokenizer_ssim", "token_accuracy_1step", "copy_last_token_accuracy")
    return "\n".join(f"{k:<28} {result[k]:.3f} ± {result[k + '_ci95']:.3f}" for k in keys)
