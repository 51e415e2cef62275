"""Collection: frames and episode lengths, idempotent re-runs, resume after kill -9, verify."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from entl.data import Dataset
from entl.data.collect import collect
from entl.data.verify import info, verify
from entl.errors import EntlError

KW = dict(split="train", episodes_per_shard=1, progress=False, seed=3)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted collection of 3 shards."""
    root = tmp_path_factory.mktemp("ref")
    collect(root, frames=10**6, max_shards=3, **KW)
    return root


def checksums(root):
    return [s["checksum"] for s in json.loads((Path(root) / "manifest.json").read_text())["shards"]]


def test_dataset_contents(reference):
    ds = Dataset(reference)
    assert ds.num_episodes == 3 and (ds.episode_lengths() >= 100).all()
    ep = ds.episode(1)
    assert ep["rgb"].shape == (len(ep["action"]), 64, 64, 3) and ep["rgb"].dtype == np.uint8
    assert ep["action"][-1] == 6 and (ep["action"][:-1] != 6).all()  # Stop ends the tour
    assert ep["visible"][-1].any()                                    # ... in view of its last target
    assert ep["pose"].shape[1] == 4
    assert ds.rgb(5, 5).shape == (0, 64, 64, 3)  # an empty range keeps the frame shape
    out = info(reference)
    assert out["frames"] == ds.frames and out["episodes"] == 3 and out["shards"] == 3
    assert out["min_episode_len"] >= 100


def test_tours_record_the_object_each_leg_heads_for(reference):
    ds = Dataset(reference)
    orders = [o for s in ds.shards for o in s["attrs"]["target_orders"]]
    for i in range(ds.num_episodes):
        ep = ds.episode(i, with_rgb=False)
        inst, cat = ep["target_instance"].astype(int), ep["target"].astype(int)
        runs = inst[np.r_[True, inst[1:] != inst[:-1]]].tolist()  # the legs' objects, in order
        assert len(set(runs)) >= 2 and (inst >= 0).all()
        assert all(cat[inst == k].min() == cat[inst == k].max() for k in runs)  # one category per object
        assert ((inst[1:] != inst[:-1]) | (cat[1:] == cat[:-1])).all()  # a category change is a leg's end
        reached = iter(runs)
        assert all(k in reached for k in orders[i])  # the objects reached are legs' objects, in order
        assert inst[-1] == orders[i][-1]  # the final Stop: in view of the last object reached


def test_rerun_adds_nothing_and_other_settings_refused(reference):
    before = (Path(reference) / "manifest.json").read_text()
    m = collect(reference, frames=10**6, max_shards=3, **KW)
    assert checksums(reference) == [s["checksum"] for s in m["shards"]]
    assert json.loads(before)["frames"] == m["frames"]
    # unchanged byte for byte: tokenized views are keyed by the manifest's checksum
    assert (Path(reference) / "manifest.json").read_text() == before
    with pytest.raises(EntlError, match="noise"):
        collect(reference, frames=10, noise="stochastic", **{k: v for k, v in KW.items()})


def test_resume_from_partial_gives_identical_shards(reference, tmp_path):
    collect(tmp_path, frames=10**6, max_shards=1, **KW)
    (tmp_path / "shard-00001.zarr.tmp").mkdir()          # debris of a killed worker
    (tmp_path / "shard-00001.zarr.tmp" / "junk").write_text("partial")
    collect(tmp_path, frames=10**6, max_shards=3, **KW)
    assert checksums(tmp_path) == checksums(reference)
    assert not list(tmp_path.glob("*.tmp"))


def test_resume_after_kill_9(reference, tmp_path):
    cmd = [sys.executable, "-m", "entl", "collect", "--frames", "1000000", "--out", str(tmp_path), "--seed", "3",
           "--episodes-per-shard", "1", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while not (tmp_path / "shard-00001.zarr").exists() and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert (tmp_path / "shard-00000.zarr").exists()
    collect(tmp_path, frames=10**6, max_shards=3, **KW)
    assert checksums(tmp_path) == checksums(reference)


def test_two_workers_match_one(reference, tmp_path):
    collect(tmp_path, frames=10**6, max_shards=3, workers=2, **KW)
    assert checksums(tmp_path) == checksums(reference)


def test_verify_names_damaged_shard(reference, tmp_path):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(reference, root)
    assert verify(root) == []
    chunk = max((root / "shard-00001.zarr" / "rgb").rglob("*"), key=lambda p: p.stat().st_size if p.is_file() else 0)
    data = chunk.read_bytes()
    chunk.write_bytes(data[: len(data) // 2])               # truncate
    problems = verify(root)
    assert len(problems) == 1 and problems[0].startswith("shard-00001.zarr")
    r = subprocess.run([sys.executable, "-m", "entl", "data", "verify", str(root)], capture_output=True, text=True)
    assert r.returncode == 1 and "shard-00001.zarr" in r.stderr


def test_opening_a_damaged_dataset_names_the_shard(reference, tmp_path):
    """zarr reads a missing chunk as zeros: opening the dataset checks each shard's files by stat,
    and a chunk that fails to decode is named by its shard."""
    import shutil

    for damage in ("delete", "truncate", "entry"):
        root = tmp_path / damage
        shutil.copytree(reference, root)
        shard = root / "shard-00001.zarr"
        chunk = next(p for p in sorted((shard / "action").rglob("*")) if p.is_file() and p.name != "zarr.json")
        if damage == "delete":
            chunk.unlink()
        elif damage == "truncate":
            chunk.write_bytes(chunk.read_bytes()[:3])
        else:
            (shard / "entl-shard.json").write_text('{"name": "shard-00001.zarr", "fra')  # torn by a kill
            assert any("entl-shard.json damaged" in p for p in verify(root))
            with pytest.raises(EntlError, match="shard-00001.zarr/entl-shard.json is damaged"):
                collect(root, frames=10**6, max_shards=3, **KW)
            continue
        with pytest.raises(EntlError, match="shard-00001.zarr is damaged"):
            Dataset(root)


def test_a_resume_keeps_the_shards_published_past_a_gap(reference, tmp_path, monkeypatch):
    """A parallel run killed after shards 0 and 2: the rerun makes shard 1 only."""
    import shutil

    from entl.data import collect as collect_mod

    shutil.copytree(reference, tmp_path / "r")
    shutil.rmtree(tmp_path / "r" / "shard-00001.zarr")
    made, real = [], collect_mod.make_shard
    monkeypatch.setattr(collect_mod, "make_shard", lambda root, settings, k, **kw: made.append(k) or
                        real(root, settings, k, **kw))
    collect(tmp_path / "r", frames=10**6, max_shards=3, **KW)
    assert made == [1] and checksums(tmp_path / "r") == checksums(reference)


def test_perturbed_expert_records_its_own_action_as_label(reference, tmp_path):
    ref = Dataset(reference)
    assert np.array_equal(ref.array("action"), ref.array("expert_action"))  # unperturbed: the same
    collect(tmp_path, frames=10**6, max_shards=1, perturb=0.25, **KW)
    ds = Dataset(tmp_path)
    taken, expert = ds.array("action"), ds.array("expert_action")
    off = taken != expert
    assert 0.05 < off.mean() < 0.5  # 0.25 per step, and MoveAhead perturbations run on
    assert set(taken[off].tolist()) <= {0, 2, 3}  # MoveAhead, RotateLeft, RotateRight
    pose = ds.array("pose")[:, :2]
    ahead = (taken[:-1] == 0) & (taken[1:] == 0) & off[1:]
    assert ahead.any()  # a MoveAhead perturbation keeps going where the expert would not ...
    blocked = (taken[:-1] == 0) & (np.abs(pose[1:] - pose[:-1]).max(1) < 1e-6)
    assert blocked.any()  # ... up to a wall, which blocks the move
    assert expert[-1] == taken[-1] == 6
    with pytest.raises(EntlError, match="perturb"):
        collect(tmp_path, frames=10, perturb=0.1, **KW)


def test_keep_clear_tours_stay_off_the_walls_and_are_a_setting(reference, tmp_path):
    from entl.data.collect import collection_settings
    from entl.envs.house import generate_house
    from entl.envs.tasks import HOUSE_POOL
    from entl.envs.world import HouseWorld

    collect(tmp_path, frames=10**6, max_shards=3, keep_clear=0.3, **KW)
    assert json.loads((tmp_path / "collection.json").read_text())["keep_clear"] == 0.3
    assert "keep_clear" not in collection_settings("train", 64, "none", 3)  # older datasets still match

    world = HouseWorld(64)  # the same three houses, on the plain grid: how far from the walls?

    def clearance(root):
        ds, out = Dataset(root), []
        for e in range(ds.num_episodes):
            ep = ds.episode(e)
            house = int(np.random.default_rng(ep["episode_seed"]).integers(HOUSE_POOL["train"]))  # as collect draws it
            world.load(generate_house("train", house))
            xz = np.stack([ep["pose"][:, 0], -ep["pose"][:, 1]], 1)
            out.append(world.occupancy.clearance()[tuple(world.occupancy.to_cell(xz).T)])
        return np.concatenate(out)

    plain, kept = clearance(reference), clearance(tmp_path)
    assert (kept < 0.05).mean() < 0.5 * (plain < 0.05).mean()  # far fewer steps beside a wall
    with pytest.raises(EntlError, match="collected with keep_clear=0.3, and this run asks for no keep_clear"):
        collect(tmp_path, frames=10, **KW)  # resuming needs the same setting
    with pytest.raises(ValueError, match="keep-clear"):
        collect(tmp_path / "bad", frames=10, keep_clear=-0.1, **KW)


def test_randomized_appearance_keeps_the_tours_and_changes_the_pixels(reference, tmp_path):
    collect(tmp_path, frames=10**6, max_shards=3, randomize_appearance=True, **KW)
    assert json.loads((tmp_path / "collection.json").read_text())["randomize_appearance"] is True
    plain, varied = Dataset(reference), Dataset(tmp_path)
    assert varied.num_episodes == plain.num_episodes
    for e in range(plain.num_episodes):
        a, b = plain.episode(e), varied.episode(e)
        assert np.array_equal(a["action"], b["action"]) and np.array_equal(a["pose"], b["pose"])
        assert np.array_equal(a["visible"], b["visible"])  # what is in view does not depend on colours
        assert np.abs(a["rgb"].astype(int) - b["rgb"].astype(int)).mean() > 5
    with pytest.raises(EntlError, match="randomize_appearance"):
        collect(tmp_path, frames=10, **KW)  # resuming needs the same setting


def test_a_republished_shard_replaces_the_old_one_whole(tmp_path, monkeypatch, make_dataset):
    import shutil

    from entl.data.store import EpisodeBuffer, publish_shard, read_shard_entry

    root, _ = make_dataset(tmp_path / "ds", episodes=2, length=12)
    first = read_shard_entry(root, 0)
    n = 7
    buf = EpisodeBuffer()
    buf.add_episode({"rgb": np.zeros((n, 4, 4, 3), np.uint8), "action": np.full(n, 6, np.int8),
                     "expert_action": np.full(n, 6, np.int8), "pose": np.zeros((n, 4), np.float32),
                     "visible": np.zeros((n, 3), bool), "target": np.zeros(n, np.int16)},
                    scene_seed=9, episode_seed=9, target_order=[0])
    # killed while the old shard is being deleted: by then it has been moved aside whole
    real_rmtree, seen = shutil.rmtree, []

    def killed(path, *args, **kwargs):
        seen.append(str(path))
        if str(path).endswith(".stale") and Path(path).exists():
            raise KeyboardInterrupt
        return real_rmtree(path, *args, **kwargs)

    monkeypatch.setattr(shutil, "rmtree", killed)
    with pytest.raises(KeyboardInterrupt):
        publish_shard(root, 0, buf, {"split": "train"})
    monkeypatch.undo()
    entry = read_shard_entry(root, 0)
    assert entry["frames"] == n and entry["checksum"] != first["checksum"]  # the new shard, published whole
    assert (root / "shard-00000.zarr.stale").is_dir()  # the old one, aside; the next collect run removes it


def test_a_damaged_manifest_or_settings_file(reference, tmp_path):
    """A torn manifest is written again from the shards by the collect command the error names; torn
    settings are read from a published shard's attributes, and written again by the collect run that
    resumes it; with no shard to read them from they are a clear error wherever they are read."""
    import shutil

    root = tmp_path / "m"
    shutil.copytree(reference, root)
    (root / "manifest.json").write_text('{"shards": [')
    with pytest.raises(EntlError, match="re-run"):
        Dataset(root)
    collect(root, frames=10**6, max_shards=3, **KW)
    assert checksums(root) == checksums(reference) and Dataset(root).frames == Dataset(reference).frames

    root = tmp_path / "s"
    shutil.copytree(reference, root)
    (root / "collection.json").write_text('{"split": "tr')
    settings = json.loads((reference / "collection.json").read_text())
    assert Dataset(root).settings == settings and info(root)["frames"] == Dataset(reference).frames
    collect(root, frames=10**6, max_shards=3, **KW)
    assert json.loads((root / "collection.json").read_text()) == settings
    assert checksums(root) == checksums(reference)

    for shard in root.glob("shard-*.zarr"):  # no published shard left to hold them
        (shard / "entl-shard.json").unlink()
    (root / "collection.json").write_text('{"split": "tr')
    for opener in (Dataset, info):
        with pytest.raises(EntlError, match="collection.json is damaged.*no published shard"):
            opener(root)
    with pytest.raises(EntlError, match="collection.json is damaged.*cannot be resumed"):
        collect(root, frames=10**6, max_shards=3, **KW)


def test_settings_under_which_no_episode_succeeds_stop_with_a_message(tmp_path, monkeypatch):
    from entl.data import collect as collect_mod

    calls, real = [], collect_mod._episode

    def episode(*a):  # empty but for the 50th, which resets the count
        calls.append(1)
        return real(*a) if len(calls) == collect_mod.MAX_FAILED else None

    monkeypatch.setattr(collect_mod, "_episode", episode)
    with pytest.raises(EntlError, match="50 episodes in a row came back empty.*split=train.*--keep-clear.*new --out"):
        collect(tmp_path, frames=10**6, max_shards=2, **KW)  # shard 0 gets the one episode, shard 1 none
    assert len(calls) == 2 * collect_mod.MAX_FAILED
    for bad, kw in (("--episodes-per-shard", dict(KW, episodes_per_shard=0)),
                    ("max_shards", dict(KW, max_shards=0))):
        with pytest.raises(ValueError, match=bad):
            collect(tmp_path / "b", frames=10, **kw)


def test_a_shard_is_on_disk_before_it_is_published(tmp_path, monkeypatch):
    """Every file of a shard, and its directories, are fsynced under the temporary name (a power
    loss after the rename cannot leave empty files in a published shard)."""
    import entl.fileio as fileio

    synced, real = [], os.fsync
    monkeypatch.setattr(fileio.os, "fsync", lambda fd: synced.append(os.readlink(f"/proc/self/fd/{fd}")) or real(fd))
    collect(tmp_path, frames=10**6, max_shards=1, **KW)
    shard = tmp_path / "shard-00000.zarr"
    files = {str(p.relative_to(shard)) for p in shard.rglob("*")}
    tmp = str(shard) + ".tmp"
    done = {os.path.relpath(p, tmp) for p in synced if p.startswith(tmp + os.sep)}
    assert files and files <= done
    # the directory that holds the rename is fsynced after it
    import entl.data.store as store

    real_rename = os.rename
    monkeypatch.setattr(store.os, "rename", lambda a, b: synced.append(("rename", str(b))) or real_rename(a, b))
    synced.clear()
    collect(tmp_path, frames=10**6, max_shards=2, **KW)
    i = synced.index(("rename", str(tmp_path / "shard-00001.zarr")))
    assert synced[i + 1] == str(tmp_path)  # straight after, before the manifest names the shard
