"""The claims table on hand-made per-seed values: verdicts by the interval, by the mean or not at
all, paired differences seed by seed, and nothing decided on rows that have not run."""

import pytest

from entl.study.aggregate import build_study, cell_metrics, render_markdown, summarize
from entl.study.claims import claims, difference_verdict, episode_test, paired, threshold_verdict

T975_2 = 4.302652729911275  # Student t, 0.975 quantile, 2 degrees of freedom


def cell(row, k, *, pn=None, on=None, on_shift=None, loc=None, head=None, ssim=None, data_frames=None):
    """Seed k of ``row``: PointNav val success ``pn`` (SPL = 0.9 of it), ObjectNav successes,
    localization error (the agent's estimate; ``head``: the pose head's) against 0.4 m of dead
    reckoning, 1-step SSIM against repeat-last 0.6
    (raw), 0.7 (tokenized) and a ceiling of 0.8."""
    r = {}
    if pn is not None:
        r["pointnav-val"] = {"success": pn, "spl": 0.9 * pn}
        r["pointnav-shift"] = {"success": pn / 2, "spl": 0.4 * pn}
    if on is not None:
        r["objectnav-val"] = {"success": on, "spl": on / 2}
    if on_shift is not None:
        r["objectnav-shift"] = {"success": on_shift, "spl": on_shift / 2}
    if loc is not None:
        r["localization-val"] = {"error_mean": loc, "dead_reckoning_error_mean": 0.4}
    if head is not None:
        r["localization-head-val"] = {"error_mean": head, "dead_reckoning_error_mean": 0.4}
    if ssim is not None:
        r["frames-val"] = {"ssim_1step": ssim, "repeat_last_ssim": 0.6, "repeat_last_tokenized_ssim": 0.7,
                           "tokenizer_ssim": 0.8}
    return {"row": row, "model_seed": k, "data_seed": k, "frames": 1000, "data_frames": data_frames, "results": r}


def test_threshold_verdicts():
    assert threshold_verdict(summarize([0.95, 0.95, 0.95]), 0.9) == "yes"  # no spread: the interval is the mean
    assert threshold_verdict(summarize([0.85, 0.95, 1.0]), 0.9) == "on the mean"  # 0.933 ± 0.19
    assert threshold_verdict(summarize([0.8, 0.85, 0.9]), 0.9) == "no"
    assert threshold_verdict(summarize([0.95]), 0.9) == "on the mean"  # one seed has no interval
    assert threshold_verdict(summarize([0.3, 0.3, 0.3]), 0.5, at_most=True) == "yes"
    assert threshold_verdict(summarize([0.3, 0.4, 0.5]), 0.5, at_most=True) == "on the mean"  # 0.4 ± 0.25
    assert threshold_verdict(None, 0.5) == "not run yet"


def test_difference_verdicts():
    assert difference_verdict(summarize([0.1, 0.1, 0.1])) == "yes"
    assert difference_verdict(summarize([-0.1, 0.2, 0.5])) == "on the mean"
    assert difference_verdict(summarize([0.0, 0.0])) == "no: a tie"
    assert difference_verdict(summarize([0.0, 0.0]), at_least=True) == "yes: a tie"
    assert difference_verdict(summarize([-0.1, -0.2])) == "no"
    assert difference_verdict(None) == "not run yet"


def test_verdicts_on_the_line_survive_float_rounding():
    # 0.85 and 0.95 average to 0.8999999999999999: on the threshold, not below it
    assert summarize([0.85, 0.95])["mean"] < 0.9
    assert threshold_verdict(summarize([0.85, 0.95]), 0.9) == "on the mean"
    assert threshold_verdict(summarize([0.9, 0.9]), 0.9) == "yes"
    tie = summarize([0.6 - 0.65, 0.7 - 0.65])  # 0 on paper, -5.6e-17 in floats
    assert tie["mean"] != 0
    assert difference_verdict(tie) == "no: a tie"
    assert difference_verdict(summarize([0.65 - 0.6, 0.65 - 0.7])) == "no: a tie"


def test_a_tie_meets_a_claim_of_at_least_only_as_far_as_the_seeds_go():
    assert difference_verdict(summarize([0.05, -0.05]), at_least=True) == "on the mean: a tie"  # ± 0.64
    assert difference_verdict(summarize([0.0]), at_least=True) == "on the mean: a tie"  # one seed, no interval
    assert difference_verdict(summarize([0.0, 0.0, 0.0]), at_least=True) == "yes: a tie"
    # ≥: an interval that reaches down to 0 but not below it meets the claim; > needs it above 0
    assert difference_verdict(summarize([0.0, 0.1, 0.0, 0.1]), at_least=True) == "on the mean"  # 0.05 ± 0.092
    assert difference_verdict(summarize([0.1, 0.1, 0.1]), at_least=True) == "yes"


def test_a_difference_of_0_2_with_interval_0_248_is_resolved_only_on_the_mean():
    s = summarize([0.1, 0.2, 0.3])
    assert s["ci95"] == pytest.approx(T975_2 * 0.1 / 3 ** 0.5)  # 0.248 > 0.2
    assert difference_verdict(s) == "on the mean"


def test_paired_differences_use_the_seeds_both_rows_have():
    cells = [cell("entl", 0, on=0.5), cell("entl", 1, on=0.6), cell("entl", 2, on=0.4),
             cell("il-lstm", 0, on=0.1), cell("il-lstm", 2, on=0.3)]
    study = build_study(cells, rows=["entl", "il-lstm"], seeds=3)
    d = paired(study["results"], "entl", "il-lstm", "objectnav_val_success")
    assert d["seeds"] == [0, 2] and d["values"] == pytest.approx([0.4, 0.1]) and d["mean"] == pytest.approx(0.25)
    assert paired(study["results"], "entl", "il-lstm", "pointnav_val_success") is None  # neither has it


def test_gap_closed_and_margin_over_raw_repeat_last_per_cell():
    m = cell_metrics(cell("entl", 0, ssim=0.75)["results"])
    assert m["ssim_gap_closed"] == pytest.approx(0.5)  # (0.75 - 0.7) / (0.8 - 0.7)
    assert m["ssim_over_raw_repeat_last"] == pytest.approx(0.15)
    assert cell_metrics({})["ssim_gap_closed"] is None
    inverted = cell("entl", 0, ssim=0.75)["results"]
    inverted["frames-val"]["tokenizer_ssim"] = 0.65  # a ceiling below the tokenized repeat-last: no gap to close
    assert cell_metrics(inverted)["ssim_gap_closed"] is None


def test_claims_on_a_small_study():
    rows = ["entl", "entl-motion", "entl-pixels", "il-lstm", "decision-transformer", "entl-data-20k", "ppo"]
    cells = [*(cell("entl", k, pn=0.95, on=0.3, on_shift=0.1, loc=0.4, head=0.15, ssim=0.72) for k in range(3)),
             *(cell("entl-pixels", k, pn=(0.85, 0.95, 1.0)[k]) for k in range(3)),
             *(cell("entl-motion", k, pn=0.8 + 0.05 * k, on=0.2, on_shift=0.0, loc=0.1 + 0.02 * k, ssim=0.76)
               for k in range(3)),
             *(cell("il-lstm", k, pn=0.0, on=0.05, on_shift=0.0) for k in range(3)),
             *(cell("decision-transformer", k, pn=0.0, on=0.1, on_shift=0.05) for k in range(3)),
             *(cell("entl-data-20k", k, pn=0.3, data_frames=20_000) for k in range(3))]  # ppo: not run
    study = build_study(cells, rows=rows, seeds=3, preset={"tokenizer_preset": "quick"},
                        notes={"ppo_frames": 409_600})
    got = {(c["claim"].split(" ")[0] + (" head" if "pose head" in c["claim"] else ""), tuple(c["rows"])): c["verdict"]
           for c in claims(study)}
    assert got[("PointNav", ("entl",))] == "yes"  # 0.95 and SPL 0.855 in every seed
    assert got[("PointNav", ("entl-motion",))] == "no"  # 0.85 ± 0.12
    assert got[("PointNav", ("entl-pixels",))] == "on the mean"  # 0.933 ± 0.19, SPL 0.84 ± 0.17
    assert ("localization", ("entl-pixels",)) not in got  # not evaluated: no line
    assert got[("ENTL", ("entl-data-20k", "ppo"))] == "not run yet"
    # +0.25 and +0.1 in every seed, but these results hold no episodes: no sign test backs a "yes"
    assert got[("ObjectNav", ("entl", "il-lstm"))] == "on the seeds; the episodes do not pair"
    assert got[("ObjectNav", ("entl", "decision-transformer"))] == "on the seeds; the episodes do not pair"
    assert got[("ObjectNav", ("entl-motion", "decision-transformer"))] == \
        "val: on the seeds; the episodes do not pair; shift: no"
    assert got[("localization", ("entl",))] == "no"  # the agent's estimate: 1.0x dead reckoning
    assert got[("localization head", ("entl",))] == "yes"  # the pose head alone: 0.375x
    assert ("localization head", ("entl-motion",)) not in got  # not evaluated: no line
    assert got[("localization", ("entl-motion",))] == "yes"  # 0.30 ± 0.12x
    assert got[("1-step", ("entl",))] == "gap: no; over raw: yes"  # 20% of the gap
    assert got[("1-step", ("entl-motion",))] == "yes"  # 60%
    md = render_markdown(study)
    assert "## The paper's claims on this benchmark" in md
    assert md.index("The paper's claims") < md.index("## Table 1: PointNav")
    assert "PPO had 20.5× the frames" in md


def test_a_claim_decided_on_fewer_seeds_than_the_study_runs_says_so():
    # seed 2 of `entl` has no PointNav result yet: two seeds decide it, for now
    cells = [*(cell("entl", k, pn=0.95) for k in range(2)), cell("entl", 2, loc=0.1, ssim=0.75)]
    study = build_study(cells, rows=["entl"], seeds=3, preset={"tokenizer_preset": "quick"})
    got = {c["claim"].split(" ")[0]: c["verdict"] for c in claims(study)}
    assert got["PointNav"] == "so far (2 of 3 seeds): yes"
    assert got["localization"] == "so far (1 of 3 seeds): on the mean"  # 0.25x, one seed: no interval
    full = build_study([cell("entl", k, pn=0.95) for k in range(3)], rows=["entl"], seeds=3)
    assert [c["verdict"] for c in claims(full)] == ["yes"]


def test_the_ppo_claim_names_a_budget_below_twenty_times():
    cells = [*(cell("entl-data-20k", k, pn=0.3, data_frames=20_000) for k in range(2)),
             *(cell("ppo", k, pn=0.3) for k in range(2))]
    study = build_study(cells, rows=["entl-data-20k", "ppo"], seeds=2, notes={"ppo_frames": 100_000})
    (c,) = claims(study)
    assert c["verdict"] == "yes: a tie (but PPO had only 5.0× the frames)"
    assert c["measured"].startswith("val 0.000 ± 0.000")


def test_entl_is_set_against_each_ppo_row_the_study_runs():
    cells = [*(cell("entl-data-20k", k, pn=0.3, data_frames=20_000) for k in range(2)),
             cell("ppo", 0, pn=0.1), cell("ppo", 1, pn=0.2), cell("ppo-lstm", 0, pn=0.4), cell("ppo-lstm", 1, pn=0.6)]
    study = build_study(cells, rows=["entl-data-20k", "ppo", "ppo-lstm", "ppo-rgbd"], seeds=2,
                        notes={"ppo_frames": 400_000})
    got = {tuple(c["rows"]): c for c in claims(study)}
    assert got[("entl-data-20k", "ppo")]["measured"].startswith("val 0.150 ± ")  # 0.3 − 0.1, 0.3 − 0.2
    assert got[("entl-data-20k", "ppo-lstm")]["measured"].startswith("val -0.200 ± ")  # 0.3 − 0.4, 0.3 − 0.6
    assert got[("entl-data-20k", "ppo-rgbd")]["verdict"] == "not run yet"
    assert "PPO had 20.0× the frames" in got[("entl-data-20k", "ppo-lstm")]["claim"]


def _objectnav(row, k, wins):
    """Seed k of ``row`` on 20 fixed ObjectNav val episodes, succeeding on episodes ``wins``."""
    eps = [{"house": i, "success": i in wins, "outcome": "success" if i in wins else "stopped"} for i in range(20)]
    res = {"objectnav-val": {"success": len(wins) / 20, "spl": 0.0, "per_episode": eps}}
    return {"row": row, "model_seed": k, "data_seed": k, "frames": 1000, "results": res}


@pytest.mark.parametrize("wins, verdict, better, p", [
    ({0, 1}, "on the seeds, not the episodes", 1, 1.0),  # one episode more on every seed: +0.05 ± 0.000
    (set(range(9)), "yes", 8, 2 * 0.5 ** 8),              # eight more episodes
])
def test_a_difference_in_success_needs_the_episodes_as_well_as_the_seeds(wins, verdict, better, p):
    cells = [*(_objectnav("entl", k, wins) for k in range(3)), *(_objectnav("il-lstm", k, {0}) for k in range(3))]
    study = build_study(cells, rows=["entl", "il-lstm"], seeds=3)
    test = episode_test(study["results"], "entl", "il-lstm", "objectnav_val")
    assert test == {"episodes": 20, "better": better, "worse": 0, "p": pytest.approx(p)}
    claim = next(c for c in claims(study) if c["rows"] == ["entl", "il-lstm"])
    assert claim["verdict"].startswith(f"val: {verdict};") and f"{better} better, 0 worse of 20" in claim["measured"]


def test_episodes_of_other_sets_do_not_pair():
    cells = [_objectnav("entl", 0, {0, 1}), _objectnav("il-lstm", 0, {0})]
    cells[1]["results"]["objectnav-val"]["per_episode"][3]["house"] = 99
    assert episode_test(build_study(cells, rows=["entl", "il-lstm"], seeds=1)["results"], "entl", "il-lstm",
                        "objectnav_val") is None


def test_episodes_that_point_the_other_way_take_back_a_seeds_yes():
    """Four episodes won on every one of 5 seeds, sixteen lost on one seed each: the seeds say +0.04,
    the episodes say worse."""
    cells = []
    for k in range(5):  # il-lstm: seed 0 wins episodes 4-7, seeds 1-4 three each of 8-19
        wins = set(range(4, 8)) if k == 0 else set(range(8 + 3 * (k - 1), 11 + 3 * (k - 1)))
        cells += [_objectnav("entl", k, set(range(4))), _objectnav("il-lstm", k, wins)]
    study = build_study(cells, rows=["entl", "il-lstm"], seeds=5)
    assert study["results"]["entl"]["metrics"]["objectnav_val_success"]["mean"] > \
        study["results"]["il-lstm"]["metrics"]["objectnav_val_success"]["mean"]
    test = episode_test(study["results"], "entl", "il-lstm", "objectnav_val")
    assert test["better"] == 4 and test["worse"] == 16 and test["p"] < 0.05
    claim = next(c for c in claims(study) if c["rows"] == ["entl", "il-lstm"])
    assert claim["verdict"].startswith("val: on the seeds, not the episodes")
