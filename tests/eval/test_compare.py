"""Paired comparison of two results on one episode set: hand-checkable counts, intervals, errors."""

import json

import pytest

from entl.cli import main
from entl.eval.compare import compare, format_comparison, load_result


def result(successes, spls=None, *, agent="x", houses=None, **over):
    spls = spls if spls is not None else [float(s) for s in successes]
    houses = houses or list(range(len(successes)))
    r = {"task": "pointnav", "split": "val", "noise": "none", "seed": 0, "episodes": len(successes), "agent": agent,
         "per_episode": [{"episode": i, "house": h, "success": bool(s), "spl": p}
                         for i, (s, p, h) in enumerate(zip(successes, spls, houses))]}
    r.update(over)
    return r


def test_counts_difference_and_mcnemar():
    a = result([1, 1, 0, 0, 0, 0, 0, 0])
    b = result([1, 0, 1, 1, 1, 1, 1, 0])
    c = compare(a, b)
    assert c["success_counts"] == {"both": 1, "only_a": 1, "only_b": 5, "neither": 1}
    assert c["success"]["a"] == pytest.approx(0.25) and c["success"]["b"] == pytest.approx(0.75)
    assert c["success"]["difference"] == pytest.approx(0.5)
    # differences (0, -1, 1, 1, 1, 1, 1, 0): mean 0.5, squared deviations sum to 4, variance 4/7; t(0.975, 7)
    assert c["success"]["difference_ci95"] == pytest.approx(2.364624 * (4 / 7) ** 0.5 / 8 ** 0.5, rel=1e-5)
    # 5 of 6 discordant pairs favour B: two-sided binomial p = 2 · (1 + 6) / 64
    assert c["mcnemar_p"] == pytest.approx(14 / 64)


def test_identical_results_and_spl():
    a = result([1, 0, 1], [0.5, 0.0, 1.0])
    b = result([1, 0, 1], [0.75, 0.0, 1.0])
    c = compare(a, b)
    assert c["success"]["difference"] == 0 and c["success"]["difference_ci95"] == 0
    assert c["mcnemar_p"] == 1.0  # no discordant episode
    assert c["spl"]["difference"] == pytest.approx(0.25 / 3)
    text = format_comparison(c)
    assert "+0.083" in text and "only A 0, only B 0" in text


@pytest.mark.parametrize("over, word", [({"split": "shift"}, "split"), ({"seed": 1}, "seed"),
                                        ({"noise": "stochastic"}, "noise"), ({"resolution": 128}, "resolution"),
                                        ({"max_steps": 100}, "max_steps")])
def test_different_sets_are_refused(over, word):
    with pytest.raises(ValueError, match=f"different episode sets: {word}"):
        compare(result([1, 0]), result([1, 1], **over))


def test_a_result_from_before_resolution_and_step_limit_were_recorded_reads_as_their_defaults():
    c = compare(result([1, 0]), result([1, 1], resolution=64, max_steps=500))
    assert c["resolution"] == 64 and c["max_steps"] == 500


def test_different_houses_are_refused():
    with pytest.raises(ValueError, match="episode 1 ran in house 1 .* and 7"):
        compare(result([1, 0]), result([1, 1], houses=[0, 7]))


def test_other_starts_or_goals_in_the_same_houses_are_refused():
    a, b = result([1, 0]), result([1, 1])
    for ep, length in zip(a["per_episode"], (4.0, 6.5)):
        ep["shortest_path_length"] = length
    for ep, length in zip(b["per_episode"], (4.0, 5.0)):
        ep["shortest_path_length"] = length
    with pytest.raises(ValueError, match="episode 1 has a shortest path of 6.500 m in one result and 5.000"):
        compare(a, b)
    b["per_episode"][1]["shortest_path_length"] = 6.5
    assert compare(a, b)["episodes"] == 2


def test_cli_reads_two_files(tmp_path, capsys):
    fa, fb, out = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c" / "cmp.json"
    fa.write_text(json.dumps(result([0, 0, 1, 1], agent="demo")))
    fb.write_text(json.dumps(result([1, 1, 1, 1], agent="recipe")))
    assert main(["compare", str(fa), str(fb), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"A = {fa} (demo)" in text and "exact McNemar p = 0.5" in text
    saved = json.loads(out.read_text())
    assert saved["success"]["difference"] == pytest.approx(0.5) and saved["file_b"] == str(fb)


def test_bad_inputs_say_what_to_do(tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="entl eval"):
        load_result(tmp_path / "missing.json")
    loc = tmp_path / "loc.json"
    loc.write_text(json.dumps({"task": "localization"}))
    assert main(["compare", str(loc), str(loc)]) == 2
    assert "a localization result" in capsys.readouterr().err


def test_a_shift_factor_compares_with_its_base_family():
    """``shift-textures`` runs ``val``'s episodes, ``shift-layout`` ``shift``'s: B − A is the change's cost."""
    c = compare(result([1, 1, 1, 0]), result([1, 0, 0, 0], split="shift-textures"))
    assert c["split"] == "val → shift-textures" and c["success"]["difference"] == pytest.approx(-0.5)
    assert compare(result([1, 0], split="shift"), result([0, 0], split="shift-layout"))["split"] == "shift → shift-layout"
    for a, b in (("val", "shift-layout"), ("shift", "shift-light"), ("shift-textures", "shift-layout")):
        with pytest.raises(ValueError, match="different episode sets: split"):
            compare(result([1, 0], split=a), result([1, 1], split=b))
