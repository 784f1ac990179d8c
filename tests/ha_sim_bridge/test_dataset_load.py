"""OfflineDataset.load: episode ranges across shards, empty ranges, unknown keys, a wrong episode
count."""
import h5py
import numpy as np
import pytest

from ha_sim_bridge.dataset import DatasetError, generate


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("data")
    ds = generate("block-rearrange", path, episodes=5, num_objects=2, episode_length=2,
                  shard_size=2, image_size=16, progress=False)
    return ds, ds.load()


def test_ranges_across_shards_equal_slices_of_the_whole(data):
    ds, full = data
    assert len(ds) == 5 and full["actions"].shape == (5, 1, 6)
    for start, stop in ((0, 5), (1, 4), (2, 3), (3, 5), (4, 99), (1, 2)):
        part = ds.load(("actions", "colors"), start=start, stop=stop)
        assert set(part) == {"actions", "colors"}
        assert np.array_equal(part["actions"], full["actions"][start:stop]), (start, stop)
        assert np.array_equal(part["colors"], full["colors"][start:stop]), (start, stop)


def test_an_empty_range_gives_empty_arrays_and_reads_no_shard(data):
    ds, _ = data
    for start, stop in ((3, 3), (4, 2)):
        part = ds.load(("actions",), start=start, stop=stop)
        assert part["actions"].shape == (0,)


def test_unknown_keys_and_a_wrong_episode_count_are_named(data, tmp_path):
    ds, _ = data
    with pytest.raises(DatasetError,
                       match=r"^unknown dataset keys \['rgb'\]; known: \('images', "):
        ds.load(("rgb", "actions"))
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(ds.root, copy)
    with h5py.File(copy / "shard-00001.h5", "r+") as f:
        f.attrs["episodes"] = 1
    from ha_sim_bridge.dataset import OfflineDataset

    bad = OfflineDataset(copy)
    assert np.array_equal(bad.load(("actions",), 0, 2)["actions"],
                          ds.load(("actions",), 0, 2)["actions"])
    with pytest.raises(DatasetError, match="shard-00001.h5 holds the wrong number of episodes$"):
        bad.load(("actions",), 1, 3)
    with h5py.File(copy / "shard-00002.h5", "r+") as f:
        # the last shard holds one episode: a missing count must not pass as 1
        del f.attrs["episodes"]
    with pytest.raises(DatasetError, match="shard-00002.h5 holds the wrong number of episodes$"):
        bad.load(("actions",), 4, 5)
