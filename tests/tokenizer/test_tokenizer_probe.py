"""The object probe: which frames it takes, that it reads a category the input carries and not
one it lacks, and the command end to end."""

import json

import numpy as np
import pytest
import torch

from entl.errors import EntlError
from entl.tokenizer.probe import fit_and_score, probe_frames


def test_probe_frames_take_single_objects_and_as_many_empty_views():
    visible = np.zeros((10, 3), bool)
    visible[1, 0] = visible[4, 2] = True
    visible[6, [0, 1]] = True  # two in view: neither an object frame nor an empty one
    idx, labels = probe_frames(visible, None, seed=0)
    assert len(idx) == 4 and list(idx) == sorted(idx)
    assert {1, 4} <= set(idx) and 6 not in idx
    assert dict(zip(idx, labels))[1] == 0 and dict(zip(idx, labels))[4] == 2
    assert sum(labels == 3) == 2  # two empty views, label C = 3
    assert len(probe_frames(visible, 2, seed=0)[0]) == 2  # the cap: one of each
    with pytest.raises(EntlError, match="alone in view"):
        probe_frames(np.zeros((5, 3), bool), None, seed=0)


def _tokens(labels, C, informative, rng):
    """(N, 4) tokens of vocabulary 16; with ``informative`` the first says the label (C: none)."""
    x = rng.integers(C + 1, 16, (len(labels), 4))
    if informative:
        x[:, 0] = labels
    return torch.as_tensor(x)


@pytest.mark.parametrize("informative", [True, False])
def test_the_probe_reads_a_category_only_where_the_input_carries_it(informative):
    C, rng = 4, np.random.default_rng(0)
    ytr, yva = rng.integers(0, C + 1, 600), rng.integers(0, C + 1, 300)
    r = fit_and_score("tokens", _tokens(ytr, C, informative, rng), ytr, _tokens(yva, C, informative, rng), yva, C,
                      vocab=16, epochs=15)
    majority = np.bincount(yva[yva < C]).max() / (yva < C).sum()  # always naming the commonest category
    assert r["category_chance"] == pytest.approx(majority) and r["val_object_frames"] == int((yva < C).sum())
    if informative:
        assert r["category_accuracy"] > 0.95 and r["object_vs_none_accuracy"] > 0.95
    else:  # random tokens: chance, within sampling error (240 object frames)
        assert r["category_accuracy"] < 0.4 and r["object_vs_none_accuracy"] < 0.9


def test_category_chance_is_the_commonest_categorys_share_not_one_over_c():
    rng = np.random.default_rng(2)
    yva = np.array([0, 0, 0, 1, 4, 4])  # 4 object frames of C = 4 categories, 3 of them category 0
    r = fit_and_score("tokens", _tokens(yva, 4, False, rng), yva, _tokens(yva, 4, False, rng), yva, 4, vocab=16, epochs=1)
    assert r["category_chance"] == pytest.approx(0.75)


def test_pixels_and_latents_classifiers_take_their_inputs():
    rng = np.random.default_rng(1)
    y = rng.integers(0, 3, 40)
    px = torch.as_tensor(rng.integers(0, 256, (40, 3, 16, 16)), dtype=torch.uint8)
    assert 0 <= fit_and_score("pixels", px, y, px, y, 2, epochs=1)["category_accuracy"] <= 1
    lat = torch.randn(40, 12)
    assert fit_and_score("latents", lat, y, lat, y, 2, epochs=1)["val_frames"] == 40


def test_the_probe_command(tokenized, make_tokenized, tmp_path, capsys):
    from entl.cli import main

    out = tmp_path / "probe.json"
    val = make_tokenized(tmp_path / "val", seed=5)  # other episodes, the same (seeded) tokenizer weights
    assert main(["tokenizer", "probe", "--tokenizer", str(tokenized["tokenizer"]), "--data", str(tokenized["data"]),
                 "--val-data", str(tokenized["data"])]) != 0
    assert "scored on the frames it was trained on" in capsys.readouterr().err
    rc = main(["tokenizer", "probe", "--tokenizer", str(tokenized["tokenizer"]), "--data", str(tokenized["data"]),
               "--val-data", str(val["data"]), "--epochs", "1", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "object vs none" in text and "pixels" in text
    result = json.loads(out.read_text())
    assert [r["input"] for r in result["results"]] == ["tokens", "latents", "pixels"]
    assert main(["tokenizer", "probe", "--tokenizer", str(tokenized["tokenizer"]), "--data", str(tokenized["data"]),
                 "--val-data", str(tokenized["data"]), "--inputs", "depth"]) != 0
    assert "unknown probe input 'depth'" in capsys.readouterr().err
