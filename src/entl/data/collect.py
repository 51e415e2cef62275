"""``entl collect``: expert tours into zarr shards, in parallel, resumable after any crash.

Shard ``k`` holds ``episodes_per_shard`` episodes whose seeds depend only on the collection's
settings and ``(k, j)``, so a shard's content never depends on which worker made it or when.
The dataset is the shortest prefix of shards holding at least ``frames`` frames. A worker
writes its shard to ``.tmp`` and publishes it by rename; after ``kill -9`` the rerun keeps every
published shard, discards the ``.tmp`` ones and makes only what is missing.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import shutil
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

import numpy as np

from entl.data.store import MANIFEST, SETTINGS, EpisodeBuffer, publish_shard, read_settings, read_shard_entry
from entl.envs.house import CATEGORY_NAMES, SPLITS
from entl.errors import EntlError, check_choice
from entl.fileio import atomic_write_json

FORMAT = 3  # 2: expert_action array, perturb setting; 3: MoveAhead perturbations run to a wall
READABLE_FORMATS = (2, 3)  # the arrays are the same; only how perturbed tours were driven changed
EPISODES_PER_SHARD = 2
MAX_FAILED = 50  # empty episodes in a row after which the settings, not the houses, are at fault
# settings that define a collection; a rerun must match them (``frames`` may grow)
KEYS = ("format", "split", "resolution", "noise", "perturb", "seed", "episodes_per_shard", "min_episode_len")
# and those of a policy-driven collection (``--policy``) or of the exploring expert
# (``--explore``: ``expert``, ``task``), present only in one
POLICY_KEYS = ("policy", "policy_checksum", "temperature", "expert_prob", "max_steps", "expert", "task")
# and the expert's clearance from walls, present only where it keeps clear (> 0), and the houses'
# appearance randomization, present only where it is on
OPTIONAL_KEYS = ("keep_clear", "randomize_appearance")


def policy_settings(policy: str | os.PathLike, temperature: float = 0.5, expert_prob: float = 0.0,
                    max_steps: int = 300) -> dict:
    """The settings of a policy-driven collection: the ENTL run that drives (its ``last.pt``,
    by path and checksum), its action temperature, DAgger's β and the episode length cap."""
    path = Path(policy)
    path = (path / "last.pt" if path.is_dir() else path).resolve()
    if not path.is_file():
        raise EntlError(f"--policy {policy}: no trained ENTL run there (expected {path}); train one with `entl train`")
    if temperature < 0:
        raise ValueError(f"--temperature {temperature}: give a temperature ≥ 0 (0: greedy)")
    if not 0.0 <= expert_prob < 1.0:
        raise ValueError(f"--expert-prob is a probability per step in [0, 1), got {expert_prob}")
    if max_steps < 2:
        raise ValueError(f"--max-steps must be at least 2, got {max_steps}")
    return {"policy": str(path), "policy_checksum": hashlib.sha256(path.read_bytes()).hexdigest()[:16],
            "temperature": float(temperature), "expert_prob": float(expert_prob), "max_steps": int(max_steps)}


def explore_settings(task: str = "pointnav", max_steps: int = 300) -> dict:
    """The settings of ``task`` episodes labelled (and, without a policy, driven) by the
    exploring expert (:mod:`entl.expert.explore`); a policy drives PointNav episodes only."""
    check_choice("--explore task", task, ("pointnav", "objectnav"))
    if max_steps < 2:
        raise ValueError(f"--max-steps must be at least 2, got {max_steps}")
    return {"expert": "explore", "task": task, "max_steps": int(max_steps)}


def collection_settings(split: str, resolution: int, noise: str, seed: int,
                        episodes_per_shard: int = EPISODES_PER_SHARD, min_episode_len: int = 100,
                        perturb: float = 0.0, keep_clear: float = 0.0, randomize_appearance: bool = False) -> dict:
    from entl.envs.world import NOISE_PROFILES

    check_choice("split", split, SPLITS)
    check_choice("noise profile", noise, NOISE_PROFILES)
    if resolution not in (64, 128, 256):
        raise ValueError(f"unknown resolution {resolution}; valid: 64, 128, 256")
    if not 0.0 <= perturb < 1.0:
        raise ValueError(f"--perturb is a probability per step in [0, 1), got {perturb}")
    if not 0.0 <= keep_clear <= 1.0:
        raise ValueError(f"--keep-clear is metres of clearance in [0, 1], got {keep_clear}")
    return {"format": FORMAT, "split": split, "resolution": int(resolution), "noise": noise,
            "perturb": float(perturb), "seed": int(seed),
            "episodes_per_shard": int(episodes_per_shard), "min_episode_len": int(min_episode_len),
            "categories": list(CATEGORY_NAMES)} | ({"keep_clear": float(keep_clear)} if keep_clear > 0 else {}) \
        | ({"randomize_appearance": True} if randomize_appearance else {})


def _episode_seed(settings: dict, shard: int, j: int) -> int:
    key = f"entl-collect/{settings['split']}/{settings['seed']}/{shard}/{j}"
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "little") >> 1


# -- worker side --------------------------------------------------------------------------------
_WORLD = None
_PROGRESS = None


_AGENT = None  # (policy path, Agent) of a policy-driven collection, loaded once per process


def _policy_agent(settings: dict):
    global _AGENT
    if _AGENT is None or _AGENT[0] != settings["policy"]:
        import torch

        from entl.agent import Agent

        torch.set_num_threads(1)  # one per collection process: workers run side by side
        _AGENT = (settings["policy"], Agent.from_checkpoint(settings["policy"], temperature=settings["temperature"]))
    return _AGENT[1]


def _episode(world, rng: np.random.Generator, settings: dict, seed: int) -> dict | None:
    """One episode of a collection: an expert tour, a policy-driven PointNav episode, or one of
    the exploring expert."""
    expert = settings.get("expert", "planner")
    world.keep_clear = settings.get("keep_clear", 0.0)  # the planner's labels (and a tour's path) keep clear
    if "policy" in settings:
        from entl.expert.dagger import run_dagger_episode

        agent = _policy_agent(settings)
        agent.policy.rng.manual_seed(seed)  # the policy's samples depend on the episode only
        return run_dagger_episode(world, rng, agent, settings["noise"], max_steps=settings["max_steps"],
                                  expert_prob=settings["expert_prob"], expert=expert)
    if expert == "explore":
        from entl.expert.explore import run_explore_episode, run_explore_objectnav_episode

        run = run_explore_objectnav_episode if settings["task"] == "objectnav" else run_explore_episode
        return run(world, rng, settings["noise"], max_steps=settings["max_steps"], perturb=settings["perturb"])
    from entl.expert.tour import run_tour

    return run_tour(world, rng, settings["noise"], min_steps=settings["min_episode_len"], perturb=settings["perturb"])


def _init_worker(resolution: int, progress_queue) -> None:
    global _WORLD, _PROGRESS
    from entl.envs.world import HouseWorld

    _WORLD = HouseWorld(resolution)
    _PROGRESS = progress_queue


def make_shard(root: str, settings: dict, shard: int, world=None, on_episode=None) -> dict:
    """Collect and publish shard ``shard``; returns its manifest entry."""
    from entl.envs.house import generate_house, randomize_appearance
    from entl.envs.tasks import HOUSE_POOL

    world = world or _WORLD
    started = time.time()
    buf = EpisodeBuffer()
    attempt = failed = 0
    while len(buf.episode_ends) < settings["episodes_per_shard"]:
        if failed >= MAX_FAILED:
            # settings under which no episode can succeed would otherwise retry seeds for ever
            check = ("--max-steps (too few to reach a goal)" if "max_steps" in settings else
                     "--keep-clear (a clearance that leaves the houses no path) and --split")
            raise EntlError(f"{failed} episodes in a row came back empty (no reachable goal, or none reached "
                            f"within the step limit) under these settings: {_described(settings)}; check "
                            f"{check}, and collect into a new --out (this one keeps these settings)")
        seed = _episode_seed(settings, shard, attempt)
        attempt += 1
        rng = np.random.default_rng(seed)
        house = int(rng.integers(HOUSE_POOL[settings["split"]]))
        spec = generate_house(settings["split"], house)
        world.load(randomize_appearance(spec) if settings.get("randomize_appearance") else spec)
        ep = _episode(world, rng, settings, seed)
        if ep is None:
            failed += 1
            continue  # a house with nothing reachable to see: the next seed replaces it
        failed = 0
        buf.add_episode(ep, scene_seed=world.spec.seed, episode_seed=seed, target_order=ep["target_order"])
        if on_episode is not None:
            on_episode(len(ep["action"]))
        elif _PROGRESS is not None:
            _PROGRESS.put(len(ep["action"]))
    attrs = ({k: settings[k] for k in KEYS + POLICY_KEYS + OPTIONAL_KEYS if k in settings}
             | {"categories": settings["categories"], "shard": shard})
    entry = publish_shard(root, shard, buf, attrs, extra={"started": started, "seconds": time.time() - started})
    return entry


def _described(settings: dict) -> str:
    return ", ".join(f"{k}={settings[k]}" for k in ("split", "expert", "task", "max_steps", "noise") if k in settings)


def _worker_shard(root: str, settings: dict, shard: int) -> dict:
    return make_shard(root, settings, shard)


# -- coordinator --------------------------------------------------------------------------------
def check_settings(root: Path, settings: dict) -> None:
    """Refuse a directory collected with other settings, naming what differs."""
    path = root / SETTINGS
    if not path.exists():
        if any(root.glob("shard-*.zarr")):
            raise EntlError(f"{root} holds shards but no {SETTINGS}; use an empty directory")
        # a collection goes into an empty or new directory: shards beside unrelated files would be
        # hard to tell from them, and `entl data verify` would not know them
        others = sorted(p.name for p in root.iterdir())
        if others:
            raise EntlError(f"{root} is not empty ({', '.join(others[:3])}{', ...' if len(others) > 3 else ''}) and "
                            "holds no collection; give an empty or new --out directory")
        return
    old = read_settings(root, f"it cannot be resumed: collect into another --out directory (or delete {root})")

    def shown(k, v):  # a setting absent from one collection (the other kind's, or an optional one)
        return f"no {k}" if v is None else f"{k}={v!r}"

    if old.get("format") != settings.get("format"):  # not a setting the user chooses
        raise EntlError(f"{root} was collected by another version of entl (format {old.get('format')}, this one "
                        f"writes {settings.get('format')}), so it cannot be resumed; collect into a new --out directory")
    for k in KEYS + POLICY_KEYS + OPTIONAL_KEYS:
        if old.get(k) != settings.get(k):
            raise EntlError(f"{root} was collected with {shown(k, old.get(k))}, and this run asks for "
                            f"{shown(k, settings.get(k))}; use the same settings to resume, or another --out directory")


def collect(out: str | os.PathLike, frames: int, workers: int = 1, split: str = "train", resolution: int = 64,
            noise: str = "none", seed: int = 0, episodes_per_shard: int = EPISODES_PER_SHARD,
            progress: bool = True, max_shards: int | None = None, perturb: float = 0.0,
            policy: dict | None = None, explore: dict | None = None, keep_clear: float = 0.0,
            randomize_appearance: bool = False) -> dict:
    """Collect expert tours into ``out`` until it holds at least ``frames`` frames.

    :param policy: :func:`policy_settings`: a trained agent drives PointNav episodes instead,
        labelled by the expert (:mod:`entl.expert.dagger`).
    :param explore: :func:`explore_settings`: the exploring expert drives PointNav or ObjectNav
        episodes instead (or, with ``policy``, labels its PointNav episodes).
    :param keep_clear: metres the expert keeps clear of walls and objects (``Occupancy.keep_clear``).
    :param randomize_appearance: each house's textures recoloured and its light drawn
        (``entl.envs.house.randomize_appearance``): the same houses and tours, other pixels.
    :returns: the manifest (``shards``, ``frames``, ``episodes``, ``min_episode_len``).
    """
    if frames <= 0:
        raise ValueError(f"--frames must be positive, got {frames}")
    if workers <= 0:
        raise ValueError(f"--workers must be positive, got {workers}")
    if episodes_per_shard <= 0:
        raise ValueError(f"--episodes-per-shard must be positive, got {episodes_per_shard}")
    if max_shards is not None and max_shards <= 0:
        raise ValueError(f"max_shards must be positive, got {max_shards}")
    if policy and explore and explore["task"] != "pointnav":
        raise ValueError("a policy drives PointNav episodes only; use --explore pointnav with --policy")
    root = Path(out)
    settings = collection_settings(split, resolution, noise, seed, episodes_per_shard, perturb=perturb,
                                   keep_clear=keep_clear, randomize_appearance=randomize_appearance,
                                   **({"min_episode_len": 1} if policy or explore else {})
                                   ) | (explore or {}) | (policy or {})
    root.mkdir(parents=True, exist_ok=True)
    check_settings(root, settings)
    atomic_write_json(root / SETTINGS, settings)
    # left by a killed run: never published (.tmp) or already replaced (.stale), so never read
    for tmp in (*root.glob("*.tmp"), *root.glob("*.stale")):
        shutil.rmtree(tmp) if tmp.is_dir() else tmp.unlink()

    entries: dict[int, dict] = {}  # every published shard, those past a gap too (a parallel run's)
    for d in root.glob("shard-*.zarr"):
        index = d.name[len("shard-"):-len(".zarr")]
        if index.isdigit() and (e := read_shard_entry(root, int(index))) is not None:
            entries[int(index)] = e

    limit = max_shards if max_shards is not None else 2**31

    def prefix() -> tuple[int, int]:
        """(number of leading shards present, their frames) up to the first that reaches ``frames``."""
        total, n = 0, 0
        while n in entries and total < frames and n < limit:
            total += entries[n]["frames"]
            n += 1
        return n, total

    from tqdm import tqdm

    n0, have = prefix()
    bar = tqdm(total=frames, initial=min(have, frames), unit="frame", desc=f"collect {split}",
               disable=not progress, dynamic_ncols=True)
    started = time.time()

    def satisfied() -> bool:
        n, total = prefix()
        return total >= frames or n >= limit

    if not satisfied():
        if workers == 1:
            from entl.envs.world import HouseWorld

            world = HouseWorld(resolution)
            nxt = n0
            while not satisfied():
                while nxt in entries:
                    nxt += 1
                entries[nxt] = make_shard(str(root), settings, nxt, world=world,
                                         on_episode=lambda n: bar.update(min(n, max(0, bar.total - bar.n))))
        else:
            _collect_parallel(root, settings, frames, workers, resolution, entries, satisfied, limit, bar)
    bar.close()
    n, total = prefix()
    shards = [entries[i] for i in range(n)]
    old = root / MANIFEST
    try:
        previous = json.loads(old.read_text()) if old.is_file() else {}
    except (OSError, ValueError):
        previous = {}  # damaged: written again from the shards on disk, which hold every entry
    if isinstance(previous, dict) and previous.get("shards") == shards:
        # nothing new: the manifest stays as it was, byte for byte, so the tokenized views
        # keyed by its checksum stay valid (a new collect_seconds would make them stale)
        return previous
    manifest = {
        "shards": shards,
        "frames": sum(s["frames"] for s in shards),
        "episodes": sum(s["episodes"] for s in shards),
        "min_episode_len": min(s["min_episode_len"] for s in shards),
        "collect_seconds": round(time.time() - started, 2),
    }
    atomic_write_json(root / MANIFEST, manifest)
    return manifest


def _collect_parallel(root, settings, frames, workers, resolution, entries, satisfied, limit, bar) -> None:
    # ``spawn``: a forked process that inherits a MiniWorld/GL context hangs.
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    inflight: dict = {}  # future -> shard index
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(resolution, queue)) as pool:
        while not satisfied() or inflight:
            # Submit shards in order while the expected frames (known shards + the average for
            # those in flight) fall short; at most one shard per worker is ever surplus.
            avg = np.mean([e["frames"] for e in entries.values()]) if entries else 250 * settings["episodes_per_shard"]
            nxt = 0
            while len(inflight) < workers:
                while nxt in entries or nxt in inflight.values():
                    nxt += 1
                expected = sum(e["frames"] for i, e in entries.items() if i < nxt) + avg * len(inflight)
                if expected >= frames or nxt >= limit or satisfied():
                    break
                inflight[pool.submit(_worker_shard, str(root), settings, nxt)] = nxt
            done, _ = wait(list(inflight), timeout=0.2, return_when=FIRST_COMPLETED)
            while not queue.empty():
                bar.update(min(queue.get(), max(0, bar.total - bar.n)))
            for fut in done:
                entries[inflight.pop(fut)] = fut.result()
