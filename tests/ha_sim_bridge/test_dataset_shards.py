"""Resuming a dataset regenerates every shard that is not what the meta says (one bad shard of each
kind)."""
import shutil

import h5py
import numpy as np
import pytest

from ha_msgs_py.entities_info import EntitiesInfo
from ha_msgs_py.errors import CodecError
from ha_sim_bridge.dataset import generate


def _args():
    return {"episodes": 4, "num_objects": 2, "episode_length": 2, "shard_size": 1,
            "image_size": 16, "progress": False}


def test_resume_regenerates_shards_with_a_wrong_count_dtype_or_shape(tmp_path):
    ref = generate("block-rearrange", tmp_path / "ref", **_args()).load()
    bad = tmp_path / "bad"
    shutil.copytree(tmp_path / "ref", bad)
    with h5py.File(bad / "shard-00000.h5", "r+") as f:  # the episode count is missing
        del f.attrs["episodes"]
        f["images"][...] = 0
    with h5py.File(bad / "shard-00001.h5", "r+") as f:  # a wrong episode count
        f.attrs["episodes"] = 7
        f["images"][...] = 0
    with h5py.File(bad / "shard-00002.h5", "r+") as f:  # actions stored as float64 (same shape)
        del f["actions"]
        f["actions"] = np.zeros((1, 1, 6), np.float64)
    with h5py.File(bad / "shard-00003.h5", "r+") as f:  # one frame of images too few (same dtype)
        del f["images"]
        f["images"] = np.zeros((1, 1, 16, 16, 3), np.uint8)
    got = generate("block-rearrange", bad, **_args()).load()
    for key in ref:
        assert np.array_equal(ref[key], got[key]), key
    for i in range(4):
        with h5py.File(bad / f"shard-{i:05d}.h5", "r") as f:
            assert int(f.attrs["episodes"]) == 1 and f["actions"].dtype == np.float32


def test_entity_widths_must_be_positive_and_the_message_names_them():
    with pytest.raises(CodecError, match="^entity widths must be >= 1, got 0, 2, 16$"):
        EntitiesInfo("dslate", 0, 2, 16)
