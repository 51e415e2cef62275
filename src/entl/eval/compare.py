"""Paired comparison of two navigation results on the same fixed episode set.

Two agents scored on the same episodes differ by less noise than their two success rates
suggest: an episode that is easy for one is mostly easy for the other. The paired difference
is the mean of the per-episode differences (B − A), with its 95% Student-t interval over
episodes; for success also the four counts (both succeed, only A, only B, neither) and the
exact McNemar test, a two-sided binomial test of "only B" among the discordant episodes.

A result is checked to be of the same episode set before it is compared: the same task, split,
noise, set seed and number of episodes, and episode by episode the same house (a result of an
older episode sampler, drawn from the same seed, lands in other houses). A shift factor family
(``shift-textures``, ``shift-light``, ``shift-layout``) shares its base family's episodes, so
one agent on ``val`` and on ``shift-textures`` compares too: B − A is then what the change costs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy import stats

from entl.envs.house import EVAL_SPLITS, base_split
from entl.eval.metrics import mean_ci

NAV_TASKS = ("pointnav", "objectnav")
SAME_SET = ("task", "split", "noise", "seed", "episodes", "resolution", "max_steps")
# what a result written before it recorded these settings was evaluated at (the only values then)
RECORDED_LATER = {"resolution": 64, "max_steps": 500}


def load_result(path) -> dict:
    """A result JSON of ``entl eval --json`` for a navigation task, with its episodes."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such result file (write one with entl eval ... --json {path})")
    try:
        result = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not a JSON result of entl eval ({exc})") from None
    if not isinstance(result, dict) or result.get("task") not in NAV_TASKS:
        task = result.get("task") if isinstance(result, dict) else None
        raise ValueError(f"{path}: a {task or 'non-evaluation'} result; compare reads navigation results "
                         f"({', '.join(NAV_TASKS)}) of entl eval --json")
    if not result.get("per_episode"):
        raise ValueError(f"{path}: the result lists no episodes (per_episode); evaluate again with entl eval --json")
    episodes = result["per_episode"]
    if (not isinstance(episodes, list) or len(episodes) != result.get("episodes")
            or not all(isinstance(e, dict) and {"success", "spl"} <= e.keys() for e in episodes)):
        raise ValueError(f"{path}: its per_episode list is not {result.get('episodes')} episode records with success "
                         "and spl; it is damaged or hand-edited: evaluate again with entl eval --json")
    return result


def check_same_set(a: dict, b: dict) -> None:
    """Raise ValueError naming the first difference if ``a`` and ``b`` are not one episode set."""
    def episodes_of(key, result):  # a shift factor family runs its base family's episodes
        value = result.get(key, RECORDED_LATER.get(key))
        return base_split(value) if key == "split" and value in EVAL_SPLITS else value

    for key in SAME_SET:
        if episodes_of(key, a) != episodes_of(key, b):
            raise ValueError(f"the results are of different episode sets: {key} {a.get(key)!r} vs {b.get(key)!r} "
                             "(evaluate both with the same --task, --split, --noise, --seed, --episodes and --resolution)")
    for ea, eb in zip(a["per_episode"], b["per_episode"]):
        if ea.get("house") != eb.get("house"):
            raise ValueError(f"episode {ea.get('episode')} ran in house {ea.get('house')} in one result and "
                             f"{eb.get('house')} in the other: written by different versions of the episode "
                             "sampler; evaluate both again with this version")
        # the start and goal too: their geodesic distance does not depend on the agent
        la, lb = ea.get("shortest_path_length"), eb.get("shortest_path_length")
        if la is not None and lb is not None and abs(la - lb) > 1e-6 * max(1.0, abs(la)):
            raise ValueError(f"episode {ea.get('episode')} has a shortest path of {la:.3f} m in one result and "
                             f"{lb:.3f} m in the other: another start or goal in the same house (different "
                             "versions of the episode sampler); evaluate both again with this version")


def _paired(x, y) -> dict:
    mean, half = mean_ci(np.asarray(y, float) - np.asarray(x, float))
    return {"a": float(np.mean(x)), "b": float(np.mean(y)), "difference": mean, "difference_ci95": half}


def compare(a: dict, b: dict) -> dict:
    """Paired differences B − A of success and SPL over the episodes of one set."""
    check_same_set(a, b)
    sa = np.array([e["success"] for e in a["per_episode"]], bool)
    sb = np.array([e["success"] for e in b["per_episode"]], bool)
    counts = {"both": int((sa & sb).sum()), "only_a": int((sa & ~sb).sum()),
              "only_b": int((~sa & sb).sum()), "neither": int((~sa & ~sb).sum())}
    discordant = counts["only_a"] + counts["only_b"]
    mcnemar = float(stats.binomtest(counts["only_b"], discordant, 0.5).pvalue) if discordant else 1.0
    return {
        **{k: a.get(k, RECORDED_LATER.get(k)) for k in SAME_SET},
        "split": a["split"] if a["split"] == b["split"] else f"{a['split']} → {b['split']}",
        "agent_a": a.get("agent"), "agent_b": b.get("agent"),
        "success": _paired(sa, sb),
        "spl": _paired([e["spl"] for e in a["per_episode"]], [e["spl"] for e in b["per_episode"]]),
        "success_counts": counts,
        "mcnemar_p": mcnemar,
    }


def _name(c: dict, side: str) -> str:
    agent, file = c[f"agent_{side}"], c.get(f"file_{side}")
    return f"{file} ({agent})" if file else str(agent)


def format_comparison(c: dict) -> str:
    def pm(d):
        half = d["difference_ci95"]
        return f"{d['difference']:+.3f} ± {half:.3f}" if half == half else f"{d['difference']:+.3f}"

    n = c["success_counts"]
    w = max(len(str(c["agent_a"])), len(str(c["agent_b"])), 7)
    return "\n".join([
        f"{c['task']} {c['split']} (noise {c['noise']}), set --seed {c['seed']}, {c['episodes']} episodes; "
        f"A = {_name(c, 'a')}, B = {_name(c, 'b')}",
        f"{'metric':<8} {'A':>{w}} {'B':>{w}}  B − A, paired 95% interval",
        *(f"{name:<8} {c[k]['a']:>{w}.3f} {c[k]['b']:>{w}.3f}  {pm(c[k])}" for name, k in (("success", "success"),
                                                                                        ("SPL", "spl"))),
        f"episodes: both succeed {n['both']}, only A {n['only_a']}, only B {n['only_b']}, neither {n['neither']}; "
        f"exact McNemar p = {c['mcnemar_p']:.3g}",
    ])
