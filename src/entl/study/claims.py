"""The paper's claims, restated as targets on this benchmark, and what a study says of each.

Each claim is checked on the study's own figures (mean and 95% interval over seeds), and the
verdict says how far the seeds go: a threshold is met by the interval (its whole interval on the
right side), on the mean only, or not; a comparison of two rows is a paired difference, seed k of
one minus seed k of the other (the same evaluation episodes, and for rows trained on data the same
data order), so the verdict says whether the seeds resolve it. Every seed is scored on the same
fixed episodes, so the seeds' interval holds none of the episodes' sampling: a row "above" another
in success also needs a sign test over those episodes (``episode_test``; else the verdict is "on
the seeds, not the episodes"). A claim whose rows have not run yet says so: it is never decided
on missing cells.

The targets:

* PointNav on `val`: success >= 0.9 and SPL >= 0.8 (each ENTL row built to navigate);
* ENTL at least as good as PPO given 20x its frames: `entl-data-20k` against each PPO row the
  study runs (`ppo`, `ppo-rgbd`, `ppo-lstm`), PointNav;
* ObjectNav above behaviour cloning and the Decision Transformer, on `val` and `shift`;
* localization error <= 0.5x dead reckoning under the stochastic motion profile, for the agent's
  own estimate (the one it navigates with) and for the pose head alone, each stated;
* 1-step SSIM closing >= 50% of the gap from the tokenized repeat-last frame to the tokenizer's
  ceiling, and above the raw repeat-last frame (the paper: with its `base`-sized tokenizer).
"""

from __future__ import annotations

from entl.study.presets import DATA_ROW, ROWS

PPO_MULTIPLE = 20  # the frames PPO must be given, as a multiple of ENTL's, for the comparison to count
PPO_ROWS = tuple(r for r, row in ROWS.items() if row.kind == "ppo")
NAV_ROWS = ("entl", "entl-motion", "entl-pixels")  # the ENTL rows built to navigate: the paper's ENTL and two variants


def paired(results: dict, row: str, ref: str, metric: str):
    """``row`` − ``ref`` on ``metric``, seed by seed, summarised over the seeds both have (None if none)."""
    from entl.study.aggregate import summarize

    mine = {s["seed"]: s["metrics"].get(metric) for s in results.get(row, {}).get("per_seed", [])}
    theirs = {s["seed"]: s["metrics"].get(metric) for s in results.get(ref, {}).get("per_seed", [])}
    seeds = [k for k in sorted(mine) if mine[k] is not None and theirs.get(k) is not None]
    out = summarize([mine[k] - theirs[k] for k in seeds])
    if out:
        out["seeds"] = seeds
    return out


def episode_test(results: dict, row: str, ref: str, key: str) -> dict | None:
    """``row`` against ``ref`` episode by episode on ``key`` (e.g. ``objectnav_val``): each episode's
    success rate over the seeds both rows have, and a two-sided sign test over the episodes where the
    rates differ. The seeds' interval says whether another seed would change the figure; this says
    whether other episodes might: a difference of one episode in 20 on every seed is resolved by the
    seeds and by no episode count. None where the episodes do not pair (not the same set)."""
    from scipy import stats

    def by_seed(r):
        return {s["seed"]: s.get("episodes", {}).get(key) for s in results.get(r, {}).get("per_seed", [])}

    mine, theirs = by_seed(row), by_seed(ref)
    seeds = [k for k in sorted(mine) if mine[k] and theirs.get(k)]
    if not seeds:
        return None
    sets = [mine[k] for k in seeds] + [theirs[k] for k in seeds]
    if any([h for h, _ in e] != [h for h, _ in sets[0]] for e in sets):  # other episodes: nothing pairs
        return None
    rate = [(sum(mine[k][i][1] for k in seeds) - sum(theirs[k][i][1] for k in seeds)) for i in range(len(sets[0]))]
    better, worse = sum(d > 0 for d in rate), sum(d < 0 for d in rate)
    p = float(stats.binomtest(better, better + worse, 0.5).pvalue) if better + worse else 1.0
    return {"episodes": len(rate), "better": better, "worse": worse, "p": p}


P_EPISODES = 0.05  # a "yes" on a difference in success also needs the episodes to resolve it at this level


def episode_text(test: dict | None) -> str:
    if not test:
        return ""
    return f" [episodes: {test['better']} better, {test['worse']} worse of {test['episodes']}, sign test p = {test['p']:.2g}]"


def with_episodes(verdict: str, test: dict | None) -> str:
    """A seeds' ``yes`` on a difference of successes that the episodes do not resolve (or that they
    resolve the other way: more episodes worse than better), or that no sign test backs (the seeds'
    results hold no episodes, or not the same ones): said so."""
    if verdict != "yes":
        return verdict
    if test is None:
        return "on the seeds; the episodes do not pair"
    if test["p"] >= P_EPISODES or test["better"] <= test["worse"]:
        return "on the seeds, not the episodes"
    return verdict


def so_far(verdict: str, seeds: int | None, *summaries) -> str:
    """``verdict``, marked as decided on fewer seeds than the study runs where a figure behind it
    has fewer (a study still running: the rest may change it)."""
    have = [x["n"] for x in summaries if x]
    if seeds and have and min(have) < seeds and not verdict.startswith("not run"):
        return f"so far ({min(have)} of {seeds} seeds): {verdict}"
    return verdict


# Means of success rates are sums of 1/20ths over seeds: 0.85 and 0.95 average to 0.8999999999999999,
# and a difference that is 0 on paper can come out as ±6e-17. Within this much, a figure is on the line.
TOLERANCE = 1e-9


def threshold_verdict(summary: dict | None, threshold: float, at_most: bool = False) -> str:
    """``yes`` (the interval clears ``threshold``), ``on the mean`` or ``no``; ``not run yet`` for None."""
    if not summary:
        return "not run yet"
    mean, ci = summary["mean"], summary.get("ci95") or 0.0
    edge = mean + ci if at_most else mean - ci
    ok = (lambda v: v <= threshold + TOLERANCE) if at_most else (lambda v: v >= threshold - TOLERANCE)
    if ok(mean):
        return "yes" if ok(edge) and summary["n"] > 1 else "on the mean"
    return "no"


def difference_verdict(summary: dict | None, at_least: bool = False) -> str:
    """A paired difference d: ``yes`` (its interval lies above 0; with ``at_least``, a claim of
    ``≥``, at or above 0), ``on the mean``, ``no: a tie`` (d = 0 for a claim of ``>``) or ``no``.
    A *yes* needs two seeds or more: one seed has no interval."""
    if not summary:
        return "not run yet"
    mean, ci, n = summary["mean"], summary.get("ci95") or 0.0, summary["n"]
    low = mean - ci
    if abs(mean) <= TOLERANCE:  # a tie: it meets a claim of ≥ (on every seed, or on the mean), never one of >
        if not at_least:
            return "no: a tie"
        return "yes: a tie" if n > 1 and ci <= TOLERANCE else "on the mean: a tie"
    if mean > 0:
        resolved = low >= -TOLERANCE if at_least else low > TOLERANCE
        return "yes" if resolved and n > 1 else "on the mean"
    return "no"


def _run(results: dict, row: str) -> bool:
    return bool(results.get(row, {}).get("n_seeds"))


def claims(study: dict) -> list[dict]:
    """One entry per (claim, rows compared): ``claim``, ``rows``, ``measured`` (text) and ``verdict``."""
    from entl.study.aggregate import fmt

    res, preset, notes, seeds = study["results"], study.get("preset", {}), study.get("notes", {}), study.get("seeds")

    def m(row, metric):  # a row's summary of a metric over its seeds, None if none
        return (res.get(row) or {}).get("metrics", {}).get(metric)

    out = []
    nav = [r for r in NAV_ROWS if r in study["rows"]]
    for r in nav:
        s, p = m(r, "pointnav_val_success"), m(r, "pointnav_val_spl")
        vs, vp = threshold_verdict(s, 0.9), threshold_verdict(p, 0.8)
        verdict = vs if vs == vp else f"success: {vs}; SPL: {vp}"
        out.append({"claim": "PointNav `val`: success ≥ 0.9 and SPL ≥ 0.8", "rows": [r],
                    "measured": f"success {fmt(s)}, SPL {fmt(p)}", "verdict": so_far(verdict, seeds, s, p)})
    ppo_rows = [r for r in PPO_ROWS if r in study["rows"]]
    for ref in ppo_rows if DATA_ROW in study["rows"] else ():
        ppo, subset = notes.get("ppo_frames"), (res.get(DATA_ROW) or {}).get("data_frames")
        multiple = ppo / subset if ppo and subset else None
        diffs = {s: paired(res, DATA_ROW, ref, f"pointnav_{s}_success") for s in ("val", "shift")}
        verdict = difference_verdict(diffs["val"], at_least=True)
        if multiple is not None and multiple < PPO_MULTIPLE:
            verdict += f" (but PPO had only {multiple:.1f}× the frames)"
        out.append({"claim": f"ENTL ≥ PPO given ≥ {PPO_MULTIPLE}× its frames (PointNav success, paired "
                             "difference)" + (f"; PPO had {multiple:.1f}× the frames" if multiple else ""),
                    "rows": [DATA_ROW, ref],
                    "measured": f"val {fmt(diffs['val'])}{episode_text(episode_test(res, DATA_ROW, ref, 'pointnav_val'))}, "
                                f"shift {fmt(diffs['shift'])}",
                    "verdict": so_far(verdict, seeds, *diffs.values()) if _run(res, DATA_ROW) and _run(res, ref)
                    else "not run yet"})
    for r in (x for x in nav if _run(res, x)):
        for base in ("il-lstm", "decision-transformer"):
            if base not in study["rows"]:
                continue
            diffs = {s: paired(res, r, base, f"objectnav_{s}_success") for s in ("val", "shift")}
            tests = {s: episode_test(res, r, base, f"objectnav_{s}") for s in ("val", "shift")}
            verdicts = {s: with_episodes(difference_verdict(d), tests[s]) for s, d in diffs.items()}
            out.append({"claim": "ObjectNav success above `il-lstm` and `decision-transformer` on `val` and "
                                 "`shift` (paired differences)",
                        "rows": [r, base], "measured": f"val {fmt(diffs['val'])}{episode_text(tests['val'])}, "
                                                       f"shift {fmt(diffs['shift'])}{episode_text(tests['shift'])}",
                        "verdict": so_far(verdicts["val"] if verdicts["val"] == verdicts["shift"]
                                          else f"val: {verdicts['val']}; shift: {verdicts['shift']}",
                                          seeds, *diffs.values())})
    for r in (x for x in nav if _run(res, x)):
        for ratio_key, error_key, estimate in (("localization_ratio", "localization_error", "the agent's estimate"),
                                               ("pose_head_ratio", "pose_head_error", "the pose head alone")):
            ratio = m(r, ratio_key)
            if ratio:
                out.append({"claim": f"localization error ≤ 0.5× dead reckoning (stochastic motion; {estimate})",
                            "rows": [r], "measured": f"{fmt(ratio)}× ({fmt(m(r, error_key))} m)",
                            "verdict": so_far(threshold_verdict(ratio, 0.5, at_most=True), seeds, ratio)})
    tok = preset.get("tokenizer_preset", "?")
    for r in (x for x in nav if _run(res, x)):
        gap, above = m(r, "ssim_gap_closed"), m(r, "ssim_over_raw_repeat_last")
        if gap:
            vg, va = threshold_verdict(gap, 0.5), difference_verdict(above)
            out.append({"claim": f"1-step SSIM closes ≥ 50% of the gap (tokenized repeat-last → tokenizer ceiling) "
                                 f"and beats the raw repeat-last, tokenizer `{tok}` (the paper's: `base`-sized)",
                        "rows": [r], "measured": f"gap closed {fmt(gap)}; over raw repeat-last {fmt(above)}",
                        "verdict": so_far(vg if vg == va else f"gap: {vg}; over raw: {va}", seeds, gap, above)})
    return out


def render_claims(study: dict) -> list[str]:
    """The section of ``study.md`` with the claims' table."""
    from entl.study.aggregate import _table

    rows = claims(study)
    lines = ["## The paper's claims on this benchmark", "",
             "Each target below is checked on this study's figures. A threshold is met by the 95% interval over "
             "seeds (*yes*), on the mean only, or not; a comparison of two rows is their paired difference, seed by "
             "seed on the same episodes (*yes*: the interval lies above 0, or for a claim of ≥ at or above it). "
             "The seeds share one fixed episode set, so a row *above* another in success also needs a sign test over "
             "those episodes (p < 0.05, more of them better than worse), else \"on the seeds, not the episodes\" "
             "(\"the episodes do not pair\" where the results hold no common episodes to test). Missing cells decide "
             "nothing: a verdict on fewer seeds than the study runs says \"so far\".", ""]
    if not rows:
        return lines + ["No claim can be checked yet: its rows have not run.", ""]
    # a target's text once, on the first of its rows
    shown = [[c["claim"] if i == 0 or rows[i - 1]["claim"] != c["claim"] else "",
              ", ".join(f"`{r}`" for r in c["rows"]), c["measured"], c["verdict"]] for i, c in enumerate(rows)]
    return lines + _table(["target", "rows", "measured (mean ± 95% interval)", "met"], shown) + [""]
