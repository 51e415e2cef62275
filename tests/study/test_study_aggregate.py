"""The study's aggregation on hand-made per-seed values: means, 95% intervals, missing cells
as "—" (never a number), frames per row and the data-order / model-seed sensitivity."""

import json
import math
import re

import pytest

from entl.study.aggregate import (
    MISSING,
    aggregate_rows,
    build_study,
    cell_name,
    dodged,
    experience_frames,
    fmt,
    parse_cell_name,
    plot_success_by_seed,
    plot_success_vs_frames,
    render_markdown,
    sensitivity,
    step_seconds,
    summarize,
    training_frames,
)

T975_2 = 4.302652729911275  # Student t, 0.975 quantile, 2 degrees of freedom


def cell(row, m, d, success=None, loc=None, frames=1000, params=None):
    results = {}
    if success is not None:
        results["pointnav-val"] = {"success": success, "spl": success / 2}
    if loc is not None:
        results["localization-val"] = {"error_mean": loc, "dead_reckoning_error_mean": 0.4}
    return {"row": row, "model_seed": m, "data_seed": d, "frames": frames, "params": params, "results": results}


def test_summarize_mean_interval_std():
    s = summarize([0.2, 0.4, 0.6])
    assert s["n"] == 3 and s["mean"] == pytest.approx(0.4) and s["std"] == pytest.approx(0.2)
    assert s["ci95"] == pytest.approx(T975_2 * 0.2 / math.sqrt(3))  # 0.4968
    assert s["values"] == [0.2, 0.4, 0.6]


def test_summarize_drops_missing_and_single_value_has_no_interval():
    assert summarize([]) is None and summarize([None, float("nan")]) is None
    s = summarize([None, 0.5, float("nan")])
    assert s == {"mean": 0.5, "ci95": None, "std": None, "n": 1, "values": [0.5]}


def test_fmt():
    assert fmt(None) == MISSING == "—"
    assert fmt({"mean": 0.5, "ci95": None}) == "0.500"
    assert fmt({"mean": 0.25, "ci95": 0.125}) == "0.250 ± 0.125"
    assert fmt({"mean": 12.0, "ci95": 3.0}, 0) == "12 ± 3"


def test_training_frames():
    assert training_frames({"train": {"steps": 800, "batch_size": 16, "window": None}, "model": {"window": 16}}) == 204800
    assert training_frames({"kind": "il-lstm", "train": {"steps": 10, "batch_size": 2, "window": 8}}) == 160
    assert training_frames({"kind": "ppo", "frames": 5000}) == 5000
    assert training_frames({"kind": "ppo", "frames": 5000}, ppo_frames=5120) == 5120
    assert training_frames({}) is None


def test_cell_names_round_trip():
    assert cell_name(2, 2) == "seed-2" and cell_name(0, 3) == "model-0-data-3"
    assert parse_cell_name("seed-2") == (2, 2) and parse_cell_name("model-0-data-3") == (0, 3)
    assert parse_cell_name("eval") is None


def test_aggregate_rows_uses_grid_cells_only():
    cells = [cell("entl", 0, 0, 0.2), cell("entl", 1, 1, 0.4), cell("entl", 2, 2, 0.6),
             cell("entl", 0, 1, 0.9),  # a sensitivity cell: not part of the table figure
             cell("il-lstm", 0, 0, 0.1), cell("il-lstm", 1, 1, None)]  # seed 1 not evaluated yet
    res = aggregate_rows(cells, ["entl", "il-lstm", "ppo"])
    e = res["entl"]
    assert e["n_seeds"] == 3 and e["frames"] == 1000
    assert e["metrics"]["pointnav_val_success"]["mean"] == pytest.approx(0.4)
    assert e["metrics"]["pointnav_val_spl"]["mean"] == pytest.approx(0.2)
    assert [s["seed"] for s in e["per_seed"]] == [0, 1, 2]
    assert e["metrics"]["objectnav_val_success"] is None  # never evaluated: missing, not 0
    il = res["il-lstm"]["metrics"]["pointnav_val_success"]
    assert il["n"] == 1 and il["mean"] == pytest.approx(0.1) and il["ci95"] is None
    assert res["ppo"]["n_seeds"] == 0 and res["ppo"]["metrics"]["pointnav_val_success"] is None


def test_localization_ratio_is_per_seed_then_averaged():
    # dead reckoning 0.4 m in every cell: errors 0.2 and 0.3 m are 0.5x and 0.75x of it
    cells = [cell("entl-motion", 0, 0, loc=0.2), cell("entl-motion", 1, 1, loc=0.3), cell("entl-motion", 2, 2, 0.5)]
    r = aggregate_rows(cells, ["entl-motion"])["entl-motion"]["metrics"]["localization_ratio"]
    assert r["values"] == pytest.approx([0.5, 0.75]) and r["mean"] == pytest.approx(0.625) and r["n"] == 2
    broken = {"row": "entl", "model_seed": 0, "data_seed": 0,
              "results": {"localization-val": {"error_mean": 0.2, "dead_reckoning_error_mean": 0.0}}}
    assert aggregate_rows([broken], ["entl"])["entl"]["metrics"]["localization_ratio"] is None


def test_sensitivity_separates_data_orders_from_model_seeds():
    cells = [cell("entl", 0, 0, 0.5, loc=1.0), cell("entl", 0, 1, 0.7, loc=1.2), cell("entl", 0, 2, 0.9, loc=1.4),
             cell("entl", 1, 0, 0.5, loc=1.0), cell("entl", 2, 0, 0.5, loc=1.0),
             cell("entl", 1, 1, 0.1), cell("entl", 2, 2, 0.3)]
    s = sensitivity(cells)
    d = s["data_orders"]["metrics"]["pointnav_val_success"]
    assert s["data_orders"]["cells"] == [[0, 0], [0, 1], [0, 2]]
    assert d["mean"] == pytest.approx(0.7) and d["std"] == pytest.approx(0.2) and d["n"] == 3
    assert d["ci95"] == pytest.approx(T975_2 * 0.2 / math.sqrt(3))
    m = s["model_seeds"]["metrics"]["pointnav_val_success"]
    assert s["model_seeds"]["cells"] == [[0, 0], [1, 0], [2, 0]]
    assert m["mean"] == pytest.approx(0.5) and m["std"] == pytest.approx(0.0)
    b = s["both"]["metrics"]["pointnav_val_success"]
    assert s["both"]["cells"] == [[0, 0], [1, 1], [2, 2]] and b["mean"] == pytest.approx(0.3)
    assert s["data_orders"]["metrics"]["localization_error"]["mean"] == pytest.approx(1.2)
    assert s["both"]["metrics"]["localization_error"]["n"] == 1  # seeds 1 and 2 were not localized


def test_a_study_across_machines_says_what_its_cells_did_not_share():
    cells = [cell("entl", 0, 0, 0.5), cell("entl", 1, 1, 0.6)]
    one = render_markdown(build_study(cells, rows=["entl"], seeds=2, notes={
        "precisions": {"bf16": 2}, "code": ["a" * 40], "data_differs": []}))
    assert "Precision:" not in one and "Code:" not in one and "Data:" not in one
    md = render_markdown(build_study(cells, rows=["entl"], seeds=2, notes={
        "precisions": {"bf16": 1, "fp32": 1}, "code": ["a" * 40, "b" * 40], "data_differs": [2]}))
    assert "Precision: bf16 in 1 cell(s), fp32 in 1 cell(s)" in md
    assert "the commits `aaaaaaa`, `bbbbbbb`" in md and "invocation(s) 2 differ" in md
    md = render_markdown(build_study(cells, rows=["entl"], seeds=2, notes={
        "precisions": {"bf16": 5, "fp32": 2}, "precision_rows": {"bf16": {"entl": 5}, "fp32": {"entl-no-hst": 2}}}))
    assert "Precision: bf16 in 5 cell(s), fp32 in 2 cell(s) (`entl-no-hst` ×2) (a machine" in md
    machines = [{"machine": "Xeon, 2 cores, amx", "invocations": [1, 3], "seconds": 7200},
                {"machine": "AMD EPYC, 2 cores, avx512_bf16", "invocations": [2], "seconds": 1800}]
    md = render_markdown(build_study(cells, rows=["entl"], seeds=2, notes={"machines": machines}))
    assert ("Machines: Xeon, 2 cores, amx (invocations 1, 3: 2.00 h); AMD EPYC, 2 cores, avx512_bf16 "
            "(invocation 2: 0.50 h). Cells that ran on different CPUs are not timed alike.") in md
    md = render_markdown(build_study(cells, rows=["entl"], seeds=2, notes={"machines": machines[1:]}))
    assert "Machine: AMD EPYC, 2 cores, avx512_bf16 (invocation 2: 0.50 h)." in md and "not timed alike" not in md


def test_markdown_shows_missing_cells_as_dashes(tmp_path):
    cells = [cell("entl", 0, 0, 0.25, loc=1.0, params=2_000_000), cell("entl", 1, 1, 0.75, loc=1.5, params=2_000_000)]
    study = build_study(cells, rows=["entl", "il-lstm"], seeds=2,
                        preset={"name": "smoke", "model": "entl-tiny", "episodes": 2}, wall_seconds=7200.0)
    md = render_markdown(study)
    half = 12.706204736174707 * math.sqrt(0.125) / math.sqrt(2)  # t(0.975, 1) · std / √2
    assert f"0.500 ± {half:.3f}" in md  # entl PointNav val success over 2 seeds
    il = next(ln for ln in md.splitlines() if ln.startswith("| IL RGB + LSTM") and "| 0 |" in ln)
    assert il.count(MISSING) >= 5 and not re.search(r"\d\.\d", il)  # not run: dashes, no fake number
    ppo = next(ln for ln in md.splitlines() if ln.startswith("| PPO"))
    assert set(ppo.strip("| ").split(" | ")[1:]) <= {MISSING, "0"}
    for title in ("Table 1: PointNav", "Table 2: ObjectNav", "Table 3: loss ablations", "Table 4: scaling",
                  "Table 5: encoder", "Localization vs dead reckoning", "Future frames", "Sensitivity", "Wall time"):
        assert title in md
    assert "2.00 h" in md and "2.00M" in md
    enc = next(ln for ln in md.splitlines() if ln.startswith("| ENTL, frame input = tokenizer latents"))
    assert "(not run)" in enc and not re.search(r"\d\.\d", enc)  # the encoder row: dashes until it runs
    assert "| entl-tiny |" not in md  # the scaling table lists the preset's own model once, as the entl row
    png = plot_success_vs_frames(study, tmp_path / "plot.png")
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert plot_success_by_seed(study, tmp_path / "seeds.png").read_bytes()[:4] == b"\x89PNG"
    assert "(success_by_seed.png)" in md and "(success_vs_frames.png)" in md
    empty = build_study([], rows=["entl"], seeds=1, preset={"name": "smoke"})
    assert not re.search(r"\d\.\d{3}", render_markdown(empty).split("## Wall time")[0])  # no figure at all
    plot_success_vs_frames(empty, tmp_path / "empty.png")
    plot_success_by_seed(empty, tmp_path / "empty-seeds.png")


def test_markdown_says_when_a_figure_covers_fewer_seeds_than_its_row():
    # seed 2 trained but not evaluated yet
    cells = [cell("entl", 0, 0, success=0.2), cell("entl", 1, 1, success=0.4), cell("entl", 2, 2)]
    md = render_markdown(build_study(cells, rows=["entl"], seeds=3, preset={"name": "cpu", "model": "entl-tiny"}))
    row = next(ln for ln in md.splitlines() if ln.startswith("| ENTL `entl-tiny`") and "0.300" in ln)
    assert "| 3 |" in row and "(n = 2)" in row
    # a seed trained outside the study has no training time: the wall-time row says so too
    # (its step log still gives the steps' own time)
    timed = [cell("entl", 0, 0, success=0.2) | {"train_seconds": 100.0, "step_seconds": 90.0},
             cell("entl", 1, 1, success=0.4) | {"train_seconds": 300.0, "step_seconds": 270.0},
             cell("entl", 2, 2, success=0.3) | {"step_seconds": 150.0}]
    wall = render_markdown(build_study(timed, rows=["entl"], seeds=3, preset={"name": "cpu"})).split("## Wall time")[1]
    row = next(ln for ln in wall.splitlines() if ln.startswith("| ENTL"))
    assert "| 3 | 170.0 ± " in row and "| 200.0 ± " in row and row.count("(n = 2)") == 1
    # a clock below its steps' own time lost a killed training's time: left out, not averaged
    timed[2] = timed[2] | {"train_seconds": 20.0}
    study = build_study(timed, rows=["entl"], seeds=3, preset={"name": "cpu"})
    assert study["results"]["entl"]["train_seconds"]["values"] == [100.0, 300.0]


def test_a_cell_still_training_is_not_counted(tmp_path):
    import json

    from entl.study.aggregate import load_cells

    done, training = tmp_path / "runs" / "entl" / "seed-0", tmp_path / "runs" / "entl" / "seed-1"
    for d in (done, training):
        d.mkdir(parents=True)
        (d / "config.json").write_text(json.dumps({"train": {"steps": 10, "batch_size": 2, "window": 4}}))
    (done / "eval").mkdir()
    (done / "eval" / "pointnav-val.json").write_text(json.dumps({"success": 0.5, "spl": 0.4}))
    cells = load_cells(tmp_path)
    assert [(c["model_seed"], c["results"]["pointnav-val"]["success"]) for c in cells] == [(0, 0.5)]


def test_scaling_table_lists_the_planned_sizes_by_size():
    cells = [cell("entl", 0, 0, 0.5, params=2_600_000), cell("entl-small", 0, 0, 0.6, params=5_800_000),
             cell("entl-micro", 0, 0, 0.2, params=960_000)]
    study = build_study(cells, rows=["entl", "entl-small", "entl-micro"], seeds=1,
                        preset={"name": "cpu", "model": "entl-tiny"})
    table = render_markdown(study).split("## Table 4: scaling")[1].split("## Table 5")[0]
    models = [ln.split(" | ")[0].strip("| ") for ln in table.splitlines() if ln.startswith("| ENTL")]
    assert models == ["ENTL `entl-micro`", "ENTL `entl-tiny` (ours)", "ENTL `entl-small`"]
    assert "0.96M" in table and "5.80M" in table and "10m" not in table  # sizes the study did not plan stay out


def test_step_seconds_sum_the_logged_steps():
    entl_config = {"train": {"batch_size": 2, "window": None}, "model": {"window": 4}}  # 8 frames a step
    log = [{"step": 0, "split": "val", "loss": 1.0},
           {"step": 10, "split": "train", "frames_per_s": 8.0},    # 80 frames: 10 s
           {"step": 20, "split": "train", "frames_per_s": 16.0},   # 80 frames: 5 s
           {"step": 20, "split": "val", "loss": 0.5}]
    assert step_seconds(log, entl_config) == pytest.approx(15.0)
    ppo_log = [{"frames": 100, "frames_per_s": 50.0}, {"frames": 300, "frames_per_s": 100.0}]  # 2 s + 2 s
    assert step_seconds(ppo_log, {"kind": "ppo"}) == pytest.approx(4.0)
    assert step_seconds([], entl_config) is None and step_seconds(log, {}) is None


def test_failure_shares_per_row_from_each_episode_and_older_results():
    def eps(*ends):  # an episode per end: s(uccess), t(imeout) or x (stopped away); old ones lack "outcome"
        out = []
        for e in ends:
            old = e.isupper()
            ep = {"success": e.lower() == "s", "steps": 500 if e.lower() == "t" else 40}
            if not old:
                ep["outcome"] = {"s": "success", "t": "timeout", "x": "stopped"}[e]
            out.append(ep)
        return out

    cells = [cell("entl", k, k, 0.5) for k in range(2)]
    cells[0]["results"]["pointnav-val"]["per_episode"] = eps("s", "t", "t", "x")
    cells[1]["results"]["pointnav-val"]["per_episode"] = eps("S", "S", "T", "X")  # written before outcomes
    m = aggregate_rows(cells, ["entl"])["entl"]["metrics"]
    assert m["pointnav_val_timeout"]["values"] == [0.5, 0.25] and m["pointnav_val_stopped"]["values"] == [0.25, 0.25]
    assert m["objectnav_val_timeout"] is None  # not evaluated: missing, not 0
    md = render_markdown(build_study(cells, rows=["entl"], seeds=2))
    table = md.split("## How the episodes fail")[1].split("## Table 3")[0]
    assert re.search(r"\| ENTL .*\| 0\.25 / 0\.38 \| — \| — \| — \|", table)
    assert m["pointnav_val_pinned"] is None  # no blocked moves recorded: not counted
    # with blocked moves: a timeout with 3 of 4 moves blocked is pinned, one with 1 of 4 is not
    for k, c in enumerate(cells):
        for ep, blocked in zip(c["results"]["pointnav-val"]["per_episode"], (0, 3, 1 - k, 0)):
            ep.update(moves=4, blocked_moves=blocked)
    m = aggregate_rows(cells, ["entl"])["entl"]["metrics"]
    assert m["pointnav_val_pinned"]["values"] == [0.25, 0.0]
    table = render_markdown(build_study(cells, rows=["entl"], seeds=2)).split("## How the episodes fail")[1]
    assert re.search(r"\| ENTL .*\| 0\.25 / 0\.38 \(0\.12\) \| — \|", table)
    # one seed's results from before blocked moves were counted: the pinned share says it covers one seed
    for ep in cells[1]["results"]["pointnav-val"]["per_episode"]:
        del ep["blocked_moves"]
    table = render_markdown(build_study(cells, rows=["entl"], seeds=2)).split("## How the episodes fail")[1]
    assert re.search(r"\| ENTL .*\| 0\.25 / 0\.38 \(0\.25, n = 1\) \| — \|", table)


def test_paired_differences_are_seed_by_seed():
    # entl 0.5 / 0.7 / 0.6; the ablation loses 0.10, 0.12, 0.08 on the same seeds: mean -0.1, sd 0.02
    cells = [cell("entl", k, k, v) for k, v in enumerate((0.5, 0.7, 0.6))]
    cells += [cell("no-hst", k, k, v) for k, v in enumerate((0.4, 0.58, 0.52))]
    cells += [cell("no-frame-loss", 0, 0, 0.9), cell("no-frame-loss", 2, 2, 0.2)]  # seed 1 missing
    study = build_study(cells, rows=["entl", "no-hst", "no-frame-loss"], seeds=3)
    d = study["paired"]["no-hst"]["pointnav_val_success"]
    assert d["mean"] == pytest.approx(-0.1) and d["ci95"] == pytest.approx(T975_2 * 0.02 / math.sqrt(3))
    assert d["seeds"] == [0, 1, 2]
    # unpaired, the two rows' intervals overlap (entl ± 0.248); paired, the difference excludes 0
    assert study["results"]["entl"]["metrics"]["pointnav_val_success"]["ci95"] > abs(d["mean"])
    assert d["mean"] + d["ci95"] < 0
    partial = study["paired"]["no-frame-loss"]["pointnav_val_success"]
    assert partial["seeds"] == [0, 2] and partial["values"] == pytest.approx([0.4, -0.4])
    assert study["paired"]["no-hst"]["localization_error"] is None  # no localization results: missing
    md = render_markdown(study)
    section = md.split("## Paired differences from the `entl` row")[1].split("##")[0]
    assert "-0.100 ± 0.050" in section and "+0.000 ± 5.082 (n = 2)" in section


def test_paired_differences_need_the_entl_row():
    study = build_study([cell("no-hst", 0, 0, 0.4)], rows=["no-hst"], seeds=1)
    assert study["paired"] is None
    assert "the `entl` row and another row are needed" in render_markdown(study)


def test_ppo_budget_is_stated_against_the_training_set_and_the_windows():
    """The paper counts frames of experience: ENTL's training set against PPO's env steps."""
    cells = [cell("entl", 0, 0, 0.5, frames=4000), cell("ppo", 0, 0, 0.25, frames=30_000)]
    study = build_study(cells, rows=["entl", "ppo"], seeds=1, notes={"ppo_frames": 30_000},
                        preset={"name": "smoke", "model": "entl-tiny", "episodes": 2, "train_frames": 1500})
    md = render_markdown(study)
    assert ("PPO trains in the simulator for 30,000 env steps, 20.0× the 1,500 frames of the training set "
            "the other rows learn from (7.50× the window frames the `entl` row trained on)") in md


def test_ppo_budget_is_also_stated_against_the_smaller_training_set_of_the_data_row():
    cells = [cell("entl", 0, 0, 0.5, frames=4000), cell("ppo", 0, 0, 0.25, frames=30_000),
             {**cell("entl-data-20k", 0, 0, 0.375, frames=4000), "data_frames": 500}]
    study = build_study(cells, rows=["entl", "entl-data-20k", "ppo"], seeds=1, notes={"ppo_frames": 30_000},
                        preset={"name": "smoke", "model": "entl-tiny", "episodes": 2, "train_frames": 1500})
    assert study["results"]["entl-data-20k"]["data_frames"] == 500
    md = render_markdown(study)
    assert "and 60.0× the 500 frames `entl-data-20k` learns from" in md
    table1 = md.split("## Table 1")[1].split("## Table 2")[0]
    assert "| ENTL on the first whole tours, up to 20,000 frames | 4,000 | 1 | 0.375 |" in table1
    # frames of experience: the training set's distinct frames, PPO's env steps; unknown for older runs
    assert [experience_frames(study["results"][r]) for r in ("entl-data-20k", "ppo", "entl")] == [500, 30_000, None]


def test_the_navigation_variants_join_tables_1_and_2_when_run():
    cells = [cell("entl", 0, 0, 0.5), cell("entl-pixels", 0, 0, 0.75), cell("entl-motion", 0, 0, 0.625)]
    with_it = render_markdown(build_study(cells, rows=["entl", "entl-pixels", "entl-motion"], seeds=1,
                                          preset={"name": "smoke", "model": "entl-tiny", "episodes": 2}))
    table1 = with_it.split("## Table 1: PointNav")[1].split("## Table 2")[0]
    assert "| ENTL + pixel encoder" in table1 and "0.750" in table1
    assert "| ENTL + motion encoder" in table1 and "0.625" in table1
    without = render_markdown(build_study(cells[:1], rows=["entl"], seeds=1,
                                          preset={"name": "smoke", "model": "entl-tiny", "episodes": 2}))
    assert "| ENTL + pixel encoder" not in without.split("## Table 1: PointNav")[1].split("## Table 3")[0]


def test_a_result_evaluated_without_its_rows_options_is_left_out(tmp_path):
    """entl-pixels gates its ObjectNav Stop: an ObjectNav result recorded without the gate is
    another agent's, and shows as not run; its other results stay."""
    from entl.study.aggregate import load_cell

    ev = tmp_path / "entl-pixels" / "seed-0" / "eval"
    ev.mkdir(parents=True)
    result = {"success": 0.2, "spl": 0.1, "study": {"episodes": 20}}
    for name in ("objectnav-val", "pointnav-val"):
        (ev / f"{name}.json").write_text(json.dumps(result))
    assert set(load_cell("entl-pixels", ev.parent)["results"]) == {"pointnav-val"}
    (ev / "objectnav-val.json").write_text(json.dumps({**result, "study": {"episodes": 20, "options": {"stop_gate": 0.5}}}))
    assert set(load_cell("entl-pixels", ev.parent)["results"]) == {"objectnav-val", "pointnav-val"}


def test_points_that_share_a_frame_count_are_spread_evenly_in_log_space():
    step = 10 ** 0.02  # DODGE_DECADES
    out = dodged([1e5, 4e5, 1e5, 4e5, 4e5])
    assert out[0] == pytest.approx(1e5 / step ** 0.5) and out[2] == pytest.approx(1e5 * step ** 0.5)
    assert out[1] == pytest.approx(4e5 / step) and out[3] == 4e5 and out[4] == pytest.approx(4e5 * step)
    assert dodged([7.0]) == [7.0] and dodged([]) == []


def test_a_result_with_other_settings_than_the_studys_is_left_out(tmp_path):
    """Evaluated after 800 steps where the study trains to 1600, greedy where it samples, or by hand
    outside the study: the runner redoes it, and until then the tables show it as not run."""
    import dataclasses

    from entl.study.aggregate import load_cells
    from entl.study.presets import get_preset
    from entl.study.runner import eval_settings

    p = get_preset("cpu")
    (tmp_path / "study_config.json").write_text(json.dumps({"preset": dataclasses.asdict(p), "rows": ["entl"],
                                                            "seeds": 1}))
    ev = tmp_path / "runs" / "entl" / "seed-0" / "eval"
    ev.mkdir(parents=True)
    now = eval_settings(p, "entl", "pointnav", "val", p.steps)
    for name, study in (("pointnav-val", now), ("pointnav-shift", {**eval_settings(p, "entl", "pointnav", "shift", 800)}),
                        ("objectnav-val", {k: v for k, v in eval_settings(p, "entl", "objectnav", "val", p.steps).items()
                                           if k != "temperature"})):
        (ev / f"{name}.json").write_text(json.dumps({"success": 0.9, "spl": 0.8, "study": study}))
    # a hand-run `entl eval --json` (100 greedy episodes) put in the cell: not the study's, and redone
    (ev / "objectnav-shift.json").write_text(json.dumps({"success": 0.9, "spl": 0.8, "episodes": 100}))
    assert set(load_cells(tmp_path)[0]["results"]) == {"pointnav-val"}


def test_ppo_budget_counts_the_frames_the_rows_learnt_from():
    """The collection's frames as the runs recorded them, not the preset's target."""
    cells = [{**cell("entl", 0, 0, 0.5, frames=4000), "data_frames": 1200}, cell("ppo", 0, 0, 0.25, frames=30_000)]
    study = build_study(cells, rows=["entl", "ppo"], seeds=1, notes={"ppo_frames": 30_000},
                        preset={"name": "smoke", "model": "entl-tiny", "episodes": 2, "train_frames": 1500})
    assert "25.0× the 1,200 frames of the training set" in render_markdown(study)


def test_a_cell_whose_log_ends_in_a_torn_line_still_loads(tmp_path):
    from entl.study.aggregate import load_cell

    run = tmp_path / "entl" / "seed-0"
    (run / "eval").mkdir(parents=True)
    (run / "metrics.jsonl").write_text('{"step": 1, "split": "train", "frames_per_s": 5.0}\n{"step": 2, "spl')
    (run / "eval" / "pointnav-val.json").write_text(json.dumps({"success": 0.5, "spl": 0.4}))
    assert load_cell("entl", run)["results"]["pointnav-val"]["success"] == 0.5
