"""Window dataset: shapes, relative poses, HST on/off, deterministic order per data seed."""

import numpy as np
import pytest
import torch

from entl.errors import EntlError
from entl.model import tokens as tk
from entl.train.data import WindowDataset


def ds_order(ds, n, data_seed=0):
    """Window indices of stream positions 0..n-1 (epoch 0)."""
    return np.random.default_rng([data_seed, 0]).permutation(len(ds))[:n]


def test_windows_and_batch(tiny_data):
    ds = WindowDataset.from_dir(tiny_data["data"], tiny_data["tokens"], window=8, random_origin=False)
    assert len(ds) == (30 - 7) + (31 - 7) + (32 - 7)
    b = ds.batch(range(5), data_seed=0)
    assert b["image"].shape == (5, 8, 4) and b["pose"].shape == (5, 8, 3) and b["goal"].shape == (5, 8, 3)
    assert (b["pose"][:, 0] == torch.tensor([tk.ORIGIN_BIN, tk.ORIGIN_BIN, 0])).all()
    # previous pose/action inputs are the one-step shift, with the real frame before the window
    assert torch.equal(b["prev_pose"][:, 1:], b["pose"][:, :-1])
    assert torch.equal(b["prev_action"][:, 1:], b["action"][:, :-1])
    assert torch.equal(b["prev_image"][:, 1:], b["image"][:, :-1])
    first, later = ds.window_at(0, np.random.default_rng(0)), ds.window_at(3, np.random.default_rng(0))
    assert (first["prev_image"][0] == -1).all()  # an episode's first frame has no previous frame
    assert np.array_equal(later["prev_image"][0], ds.tokens[ds.starts[3] - 1])
    assert b["image"].dtype == torch.int64 and b["action_label"].shape == (5, 8)
    # labels are the expert's actions (not the perturbed ones taken), bar HST's Stop labels
    expert = torch.stack([torch.from_numpy(ds.expert_action[s:s + 8]) for s in ds.starts[ds_order(ds, 5)]])
    changed = b["action_label"] != expert
    assert (b["action_label"][changed] == tk.STOP).all()
    assert (expert != b["action"]).any()  # the fixture's data was perturbed


def test_random_origin_is_an_earlier_frame_of_the_episode(tiny_data):
    ds = WindowDataset.from_dir(tiny_data["data"], tiny_data["tokens"], window=8)
    pose = ds.pose
    for i in (0, 5, 20, 30):
        w = ds.window_at(i, np.random.default_rng(i))
        s, a = int(ds.starts[i]), int(ds.episode_start[i])
        origins = [o for o in range(a, s + 1) if np.array_equal(tk.pose_tokens(pose[s:s + 8], origin=pose[o]), w["pose"])]
        assert origins, "poses must be relative to a frame between the episode start and the window start"
        if s == a:
            assert w["prev_action"][0] == tk.NUM_ACTIONS
        else:
            assert w["prev_action"][0] == ds.action[s - 1]


def test_no_hst_keeps_labels(tiny_data):
    ds = WindowDataset.from_dir(tiny_data["data"], tiny_data["tokens"], window=8, hst=False)
    b = ds.batch(range(10), data_seed=0)
    expert = torch.stack([torch.from_numpy(ds.expert_action[s:s + 8]) for s in ds.starts[ds_order(ds, 10)]])
    assert torch.equal(b["action_label"], expert.long()) and (b["goal"] == 0).all()


def test_order_depends_on_data_seed_only(tiny_data):
    ds = WindowDataset.from_dir(tiny_data["data"], tiny_data["tokens"], window=8)
    a, b, c = (ds.batch(range(8), data_seed=s) for s in (0, 0, 1))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["image"], c["image"])
    # a position is the same sample whatever batch it is read in
    assert torch.equal(ds.batch(range(3, 5), 0)["goal"], a["goal"][3:5])


def test_errors(tiny_data):
    with pytest.raises(EntlError, match="smaller --window"):
        WindowDataset.from_dir(tiny_data["data"], tiny_data["tokens"], window=100)
    with pytest.raises(EntlError, match="tokens cover"):
        WindowDataset.from_dir(tiny_data["data"], tiny_data["tokens"][:5], window=8)
