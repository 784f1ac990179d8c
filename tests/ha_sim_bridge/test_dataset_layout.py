"""The dataset's documented storage layout and generate()'s defaults (those of `ha data
generate`)."""
import inspect

import h5py
import numpy as np

from ha_sim_bridge.dataset import KEYS, generate


def test_images_and_masks_are_gzip_level_1_one_episode_per_chunk_the_rest_one_chunk_all_checked(
        tmp_path):
    generate("block-rearrange", tmp_path, episodes=3, num_objects=2, episode_length=3,
             shard_size=3, image_size=16, progress=False)
    with h5py.File(tmp_path / "shard-00000.h5", "r") as f:
        assert int(f.attrs["episodes"]) == 3
        for key in KEYS:
            ds = f[key]
            if key in ("images", "segmentation"):
                assert ds.compression == "gzip" and ds.compression_opts == 1, key
                assert ds.chunks == (1, *ds.shape[1:]), key
            else:
                assert ds.compression is None and ds.chunks == ds.shape, key
            assert ds.fletcher32, key  # a checksum per chunk, verified on every read
        moved = f["moved"][...]
        # every transition moved one
        assert moved.dtype == np.int8 and np.all((moved >= 0) & (moved < 2))


def test_generate_defaults_are_the_cli_defaults():
    p = inspect.signature(generate).parameters
    assert (p["episodes"].default, p["num_objects"].default, p["episode_length"].default,
            p["seed"].default,
            p["shard_size"].default, p["image_size"].default,
            p["progress"].default) == (5000, 4, 5, 0, 250, None, True)
