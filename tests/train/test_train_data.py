"""Window dataset: shapes, relative poses, HST on/off, deterministic order per data seed."""

import numpy as np
import pytest
import torch

from entl.envs.house import CATEGORY_NAMES
from entl.errors import EntlError
from entl.model import tokens as tk
from entl.train.data import WindowDataset

CATEGORIES = list(CATEGORY_NAMES)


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
    # the pose before the window: frame s-1's, from the window's origin (frame s here), never frame s's
    s3 = ds.starts[3]
    assert np.array_equal(later["prev_pose"][0], tk.pose_tokens(ds.pose[s3 - 1:s3], origin=ds.pose[s3])[0])
    assert not np.array_equal(later["prev_pose"][0], later["pose"][0])
    assert np.array_equal(first["prev_pose"][0], [tk.POS_BINS, tk.POS_BINS, tk.HEADING_BINS])  # none: padding
    assert later["prev_action"][0] == ds.action[s3 - 1] and first["prev_action"][0] == tk.NUM_ACTIONS
    assert b["image"].dtype == torch.int64 and b["action_label"].shape == (5, 8)
    # what is in view, per frame: the object head's labels
    assert np.array_equal(later["visible"], ds.visible[ds.starts[3]:ds.starts[3] + 8])
    # labels are the expert's actions (not the perturbed ones taken), bar HST's Stop labels
    expert = torch.stack([torch.from_numpy(ds.expert_action[s:s + 8]) for s in ds.starts[ds_order(ds, 5)]])
    changed = b["action_label"] != expert
    assert (b["action_label"][changed] == tk.STOP).all()
    assert (expert != b["action"]).any()  # the fixture's data was perturbed


def test_frames_used_leaves_out_episodes_shorter_than_the_window(tiny_data, capsys):
    ds = WindowDataset.from_dir(tiny_data["data"], tiny_data["tokens"], window=31)  # episodes of 30, 31, 32
    assert len(ds) == 1 + 2 and ds.frames_used == 31 + 32 and ds.episodes_dropped == 1
    assert "1 episode(s) of the data are shorter than the 31-frame window and are left out (30 frames)" in \
        capsys.readouterr().err
    WindowDataset.from_dir(tiny_data["data"], tiny_data["tokens"], window=30)
    assert "warning" not in capsys.readouterr().err


def test_windows_carry_rgb_pairs_for_a_motion_encoder(tiny_data):
    from entl.data import Dataset

    frames = Dataset(tiny_data["data"]).rgb(0, len(tiny_data["tokens"]))
    ds = WindowDataset.from_dirs([tiny_data["data"]], [tiny_data["tokens"]], window=8, rgb=True)
    first, later = ds.window_at(0, np.random.default_rng(0)), ds.window_at(3, np.random.default_rng(0))
    s = ds.starts[3]
    assert np.array_equal(later["rgb"], frames[s:s + 8]) and np.array_equal(later["prev_rgb"], frames[s - 1:s + 7])
    assert (first["prev_rgb"][0] == 0).all() and np.array_equal(first["prev_rgb"][1:], first["rgb"][:-1])
    b = ds.batch(range(3), data_seed=0)
    assert b["rgb"].dtype == torch.uint8 and b["rgb"].shape == (3, 8, *frames.shape[1:])
    tokens_only = WindowDataset.from_dir(tiny_data["data"], tiny_data["tokens"], window=8)
    assert "rgb" not in tokens_only.window_at(0, np.random.default_rng(0))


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


def _goal_episode_dir(root, n: int, rng, **goal) -> tuple[dict, np.ndarray]:
    """A dataset directory of one episode with a kept goal (``point_goal`` or ``object_goal``)
    and random expert labels: what ``entl collect --policy`` / ``--explore`` write."""
    import json

    from entl.data import EpisodeBuffer, publish_shard
    from entl.data.collect import FORMAT

    pose = np.zeros((n, 4), np.float32)
    pose[:, 0], pose[:, 2] = np.arange(n) * 0.25, 90.0
    expert = rng.integers(0, 4, n).astype(np.int8)
    ep = {"rgb": np.zeros((n, 4, 4, 3), np.uint8), "action": np.full(n, 2, np.int8), "expert_action": expert,
          "pose": pose, "visible": np.zeros((n, len(CATEGORIES)), bool), "target": np.full(n, -1, np.int16), **goal}
    buf = EpisodeBuffer()
    buf.add_episode(ep, scene_seed=0, episode_seed=0, target_order=[])
    root.mkdir(exist_ok=True)
    entry = publish_shard(root, 0, buf, {"split": "train"})
    (root / "manifest.json").write_text(json.dumps({"shards": [entry], "frames": n, "episodes": 1}))
    (root / "collection.json").write_text(json.dumps({"format": FORMAT, "categories": CATEGORIES, "resolution": 4}))
    return ep, buf


def test_policy_driven_episodes_keep_their_goal_and_expert_labels(tiny_data, tmp_path):
    # one policy-driven episode (entl collect --policy): a point goal, the expert's labels
    rng = np.random.default_rng(5)
    n = 20
    ep, buf = _goal_episode_dir(tmp_path, n, rng, point_goal=np.tile(np.float32([3.0, 1.0]), (n, 1)))
    pose, expert = ep["pose"], ep["expert_action"]
    tokens = rng.integers(0, 16, (n, 2, 2))
    tours = WindowDataset.from_dir(tiny_data["data"], tiny_data["tokens"], window=8)
    both = WindowDataset.from_dirs([tiny_data["data"], tmp_path], [tiny_data["tokens"], tokens], window=8)
    assert len(both) == len(tours) + (n - 7)
    for i in (0, 10, len(tours) - 1):  # the tours' windows are what they were alone
        a, b = tours.window_at(i, np.random.default_rng(i)), both.window_at(i, np.random.default_rng(i))
        assert all(np.array_equal(a[k], b[k]) for k in a)
    for i in range(len(tours), len(both)):
        w = both.window_at(i, np.random.default_rng(i))
        s = int(both.starts[i]) - len(tours.action)
        assert np.array_equal(w["action_label"], expert[s:s + 8])  # never relabelled
        # the goal, in the frame of the window's origin: the origin's pose tokens say where that is
        origin = next(o for o in range(0, s + 1)
                      if np.array_equal(tk.pose_tokens(pose[s:s + 8], origin=pose[o]), w["pose"]))
        assert (w["goal"] == tk.pointnav_goal_world([3.0, 1.0], pose[origin])).all()
        assert np.array_equal(w["image"], tokens.reshape(n, -1)[s:s + 8])
    with pytest.raises(ValueError, match="point_goal"):
        buf.add_episode({k: v for k, v in ep.items() if k != "point_goal"}, scene_seed=1, episode_seed=1,
                        target_order=[])


def test_exploring_objectnav_episodes_keep_their_category_and_expert_labels(tiny_data, tmp_path):
    rng = np.random.default_rng(6)
    n = 12
    point, _ = _goal_episode_dir(tmp_path / "point", n, rng, point_goal=np.tile(np.float32([3.0, 1.0]), (n, 1)))
    obj, _ = _goal_episode_dir(tmp_path / "object", n, rng, object_goal=np.full(n, 2, np.int16))
    tokens = [rng.integers(0, 16, (n, 2, 2)) for _ in range(2)]
    tours = WindowDataset.from_dir(tiny_data["data"], tiny_data["tokens"], window=8)
    alls = WindowDataset.from_dirs([tiny_data["data"], tmp_path / "point", tmp_path / "object"],
                                   [tiny_data["tokens"], *tokens], window=8)
    assert len(alls) == len(tours) + 2 * (n - 7)
    a, b = tours.window_at(3, np.random.default_rng(3)), alls.window_at(3, np.random.default_rng(3))
    assert all(np.array_equal(a[k], b[k]) for k in a)  # tours: relabelled as before
    for i in range(len(tours), len(alls)):
        w = alls.window_at(i, np.random.default_rng(i))
        s = int(alls.starts[i]) - len(tours.action)
        if s < n:  # the PointNav episode
            assert (w["goal"][:, 0] == tk.TASK_POINTNAV).all()
            assert np.array_equal(w["action_label"], point["expert_action"][s:s + 8])
        else:
            s -= n
            assert (w["goal"] == tk.objectnav_goal(2)).all()
            assert np.array_equal(w["action_label"], obj["expert_action"][s:s + 8])


def test_the_state_where_a_tour_sees_its_target_ends_that_targets_leg():
    from entl.train.hst import hindsight_relabel

    # two episodes; the tour recorded the frames where it saw a target under the next one
    target = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2, 2, 0, 0])
    visible = np.zeros((12, 3), bool)
    visible[3, 0] = True   # category 0 reached: recorded under target 1
    visible[6, 1] = True   # the second episode's first frame: no leg of the first one ends here
    arrays = {"action": np.zeros(12, np.int64), "pose": np.zeros((12, 3)), "visible": visible, "target": target}
    ds = WindowDataset(np.zeros((12, 4), np.int64), arrays, [0, 6], [6, 12], window=4)
    assert ds.target.tolist() == [0, 0, 0, 0, 1, 1, 2, 2, 2, 2, 0, 0]
    assert np.flatnonzero(ds.leg_start).tolist() == [3, 10]  # PointNav's leg boundaries stay where they were
    for seed in range(5):  # a stop state of category 0, whatever the incidental draws
        goal, label = hindsight_relabel(ds.visible[:6], np.zeros((6, 3), np.int64), ds.action[:6],
                                        np.random.default_rng(seed), task=tk.TASK_OBJECTNAV, target=ds.target[:6])
        assert label[3] == tk.STOP and goal[3, 1] == 0 and (label[:3] != tk.STOP).all()


def test_max_frames_keeps_the_first_whole_episodes():
    # three episodes of 10, 12 and 8 frames
    n = 30
    arrays = {"action": np.zeros(n, np.int64), "pose": np.zeros((n, 3)), "visible": np.zeros((n, 2), bool)}
    spans = ([0, 10, 22], [10, 22, 30])
    full = WindowDataset(np.zeros((n, 4), np.int64), arrays, *spans, window=4)
    assert full.frames_used == 30 and len(full) == 7 + 9 + 5
    for max_frames in (22, 29):  # the third episode would not fit whole
        ds = WindowDataset(np.zeros((n, 4), np.int64), arrays, *spans, window=4, max_frames=max_frames)
        assert ds.frames_used == 22 and len(ds) == 7 + 9 and ds.starts.max() == 22 - 4
    assert WindowDataset(np.zeros((n, 4), np.int64), arrays, *spans, window=4, max_frames=10).frames_used == 10
    with pytest.raises(EntlError, match="shorter than the first episode"):
        WindowDataset(np.zeros((n, 4), np.int64), arrays, *spans, window=4, max_frames=9)
