"""The offline dataset: contents, round trip, resume after a kill, bad directories."""
import json
import multiprocessing as mp
import os
import signal

import numpy as np
import pytest

from ha_sim_bridge.dataset import DatasetError, OfflineDataset, generate


def test_round_trip_contents(tmp_path):
    ds = generate("block-rearrange", tmp_path / "d", episodes=6, num_objects=4, shard_size=4,
                  progress=False)
    a = ds.load()
    assert a["images"].shape == (6, 5, 64, 64, 3) and a["images"].dtype == np.uint8
    assert a["segmentation"].shape == (6, 5, 64, 64)
    assert a["actions"].shape == (6, 4, 6) and a["moved"].shape == (6, 4)
    assert a["positions"].shape == (6, 5, 4, 3) and a["colors"].shape == (6, 4, 3)
    # each transition moves exactly the recorded object, and only it
    delta = np.abs(np.diff(a["positions"], axis=1)).sum(-1) > 1e-6  # [E, T-1, N]
    assert np.all(delta.sum(-1) == 1)
    assert np.array_equal(np.argmax(delta, -1), a["moved"])
    # the action's pick point is on the moved object and its place point on its new cell
    e, t = 2, 1
    k = a["moved"][e, t]
    w, dw = a["actions"][e, t, :3], a["actions"][e, t, 3:]
    assert np.linalg.norm(w[:2] - a["positions"][e, t, k, :2]) < 0.05
    assert np.linalg.norm((w + dw)[:2] - a["positions"][e, t + 1, k, :2]) < 0.05
    # slices across shard borders agree with the whole
    part = ds.load(("images", "moved"), 3, 6)
    assert np.array_equal(part["images"], a["images"][3:6])


def _generate_slowly(path):
    generate("block-rearrange", path, episodes=12, num_objects=4, shard_size=2, progress=False)


def test_resume_after_kill_matches_uninterrupted(tmp_path):
    ref = generate("block-rearrange", tmp_path / "ref", episodes=12, num_objects=4, shard_size=2,
                   progress=False).load()
    path = tmp_path / "killed"
    ctx = mp.get_context("spawn")
    proc = ctx.Process(target=_generate_slowly, args=(path,))
    proc.start()
    # kill as soon as the first shard has landed (poll the directory, bounded)
    for _ in range(6000):
        if (path / "shard-00000.h5").exists() or not proc.is_alive():
            break
        proc.join(0.01)
    if proc.is_alive():
        os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    done = sorted(p.name for p in path.glob("shard-*.h5"))
    assert done, "the first shard never appeared"
    got = generate(
        "block-rearrange", path, episodes=12, num_objects=4, shard_size=2, progress=False).load()
    for key in ref:
        assert np.array_equal(ref[key], got[key]), key
    assert not list(path.glob("*.tmp"))


def test_mismatched_foreign_and_corrupt_dirs(tmp_path):
    generate("block-rearrange", tmp_path / "d", episodes=2, num_objects=4, progress=False)
    with pytest.raises(DatasetError, match="different dataset"):
        generate("block-rearrange", tmp_path / "d", episodes=3, num_objects=4, progress=False)
    foreign = tmp_path / "f"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("hello")
    with pytest.raises(DatasetError, match="not an HA dataset"):
        generate("block-rearrange", foreign, episodes=2, progress=False)
    with pytest.raises(DatasetError, match="no meta.json"):
        OfflineDataset(foreign)
    (tmp_path / "d" / "shard-00000.h5").write_bytes(b"garbage")
    with pytest.raises(DatasetError, match="corrupt"):
        OfflineDataset(tmp_path / "d").load()
    (tmp_path / "d" / "meta.json").write_text("{not json")
    with pytest.raises(DatasetError, match="corrupt"):
        OfflineDataset(tmp_path / "d")


def test_incomplete_dataset_says_how_to_finish(tmp_path):
    generate("block-rearrange", tmp_path / "d", episodes=4, num_objects=4, shard_size=2,
             progress=False)
    (tmp_path / "d" / "shard-00001.h5").unlink()
    with pytest.raises(DatasetError, match="rerun"):
        OfflineDataset(tmp_path / "d")
    meta = json.loads((tmp_path / "d" / "meta.json").read_text())
    assert meta["episodes"] == 4
