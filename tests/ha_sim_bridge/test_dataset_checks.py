"""Checked data: every shard carries fletcher32 checksums, verified in full by a rerun of generate
and by `ha data info`; meta.json is bounded; stray temporaries and a shard_size mismatch are
named (issue 28)."""
import json
import math
import os
import shutil

import h5py
import numpy as np
import pytest

from ha_sim_bridge.dataset import KEYS, DatasetError, OfflineDataset, generate

ARGS = {"episodes": 6, "num_objects": 2, "episode_length": 3, "shard_size": 3, "image_size": 16,
        "progress": False}


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    root = tmp_path_factory.mktemp("checks") / "ref"
    generate("block-rearrange", root, **ARGS)
    return root


def _copy(ref, dest):
    shutil.copytree(ref, dest)
    return dest


def _flip_byte(shard, key, chunk=0):
    """Flip one byte in the middle of chunk ``chunk`` of ``key`` (the file stays valid HDF5)."""
    with h5py.File(shard, "r") as f:
        info = f[key].id.get_chunk_info(chunk)
    with open(shard, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        byte = fh.read(1)
        fh.seek(-1, os.SEEK_CUR)
        fh.write(bytes([byte[0] ^ 0x5A]))


def _info(path, capsys):
    from ha_lab import cli

    rc = cli.main(["data", "info", str(path)])
    return rc, capsys.readouterr()


@pytest.mark.parametrize("key, chunk", [("positions", 0), ("images", 1), ("actions", 0)])
def test_a_byte_flipped_mid_shard_is_caught_named_and_repaired_by_a_rerun(ref, tmp_path, capsys,
                                                                          key, chunk):
    ds = _copy(ref, tmp_path / "ds")
    shard = ds / "shard-00001.h5"
    _flip_byte(shard, key, chunk)
    with pytest.raises(DatasetError, match="shard-00001.h5 is corrupt or unreadable"):
        OfflineDataset(ds).load()
    rc, out = _info(ds, capsys)
    err = out.err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "1 of 2 shards broken" in err[0]
    assert f"{shard} is corrupt or unreadable ({key!r})" in err[0]
    kept = (ds / "shard-00000.h5").stat().st_mtime_ns
    generate("block-rearrange", ds, **ARGS)
    whole, repaired = OfflineDataset(ref).load(), OfflineDataset(ds).load()
    assert all(np.array_equal(whole[k], repaired[k]) for k in KEYS)
    assert (ds / "shard-00000.h5").stat().st_mtime_ns == kept  # the intact shard was only read
    rc, out = _info(ds, capsys)
    assert rc == 0 and "2 shards verified in full (fletcher32 checksums)" in out.err
    assert json.loads(out.out)["episodes"] == 6


def test_shards_written_before_checksums_stay_readable_and_are_said_to_be_unchecked(
        ref, tmp_path, capsys):
    ds = _copy(ref, tmp_path / "old")
    shard = ds / "shard-00000.h5"
    with h5py.File(shard, "r") as f:  # as the writer did before checksums: no filter
        arrays, held = {k: f[k][...] for k in KEYS}, int(f.attrs["episodes"])
    shard.unlink()
    with h5py.File(shard, "w") as f:
        for k, v in arrays.items():
            f.create_dataset(k, data=v)
        f.attrs["episodes"] = held
    images = OfflineDataset(ref).load()["images"]
    assert np.array_equal(OfflineDataset(ds).load()["images"], images)
    assert OfflineDataset(ds).verify() == ["shard-00000.h5"]
    rc, out = _info(ds, capsys)
    assert rc == 0 and "1 written before checksums (layout and values checked only)" in out.err
    before = shard.stat().st_mtime_ns
    generate("block-rearrange", ds, **ARGS)  # an intact old shard is kept, not regenerated
    assert shard.stat().st_mtime_ns == before


def _meta_line(ref, tmp_path, capsys, **change):
    ds = _copy(ref, tmp_path / "meta")
    meta = json.loads((ds / "meta.json").read_text()) | change
    (ds / "meta.json").write_text(json.dumps(meta))  # json writes NaN as bare NaN: a hostile file
    rc, out = _info(ds, capsys)
    lines = out.err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and out.out == ""
    return lines[0].removeprefix("ha data: error: ")


@pytest.mark.parametrize("change, says", [
    ({"episodes": 10**30}, "'episodes' must be in [1, 1000000000], got 1" + "0" * 30),
    ({"episodes": 10**9, "shard_size": 1},
     "'episodes' / 'shard_size' make 1000000000 shards, more than 100000"),
    ({"workspace_low": ["a", "b"]}, "'workspace_low' must be 3 finite numbers, got ['a', 'b']"),
    ({"workspace_high": [1.0, math.inf, 0.0]},
     "'workspace_high' must be 3 finite numbers, got [1.0, inf, 0.0]"),
    ({"workspace_low": [9.0, 9.0, 9.0]}, "'workspace_low' must not exceed 'workspace_high'"),
    ({"pick_threshold": math.nan}, "'pick_threshold' must be a finite number > 0, got nan"),
    ({"pick_threshold": 0}, "'pick_threshold' must be a finite number > 0, got 0"),
    ({"num_objects": 65}, "'num_objects' must be in [1, 64], got 65"),
    ({"image_size": 0}, "'image_size' must be in [1, 4096], got 0"),
    ({"seed": -1}, "'seed' must be in [0, 9223372036854775807], got -1"),
    ({"env": "foo"}, "'env' must be one of block-rearrange, block-stack, tabletop-rearrange, "
                     "tabletop-rearrange-continuous, got 'foo'"),
    ({"collector": 3}, "'collector' must be str, got 3"),
    ({"collector": "teleop"}, "'collector' must be one of random, demonstration, got 'teleop'"),
])
def test_meta_json_out_of_bounds_is_one_line_naming_the_field(ref, tmp_path, capsys, change, says):
    where = tmp_path / "meta" / "meta.json"
    assert _meta_line(ref, tmp_path, capsys, **change) == f"{where}: {says}"


def test_the_optional_collector_is_read_when_present(ref, tmp_path):
    ds = _copy(ref, tmp_path / "c")
    assert "collector" not in OfflineDataset(ds).meta  # random moves write none
    meta = json.loads((ds / "meta.json").read_text()) | {"collector": "demonstration"}
    (ds / "meta.json").write_text(json.dumps(meta))
    assert OfflineDataset(ds).meta["collector"] == "demonstration"


def test_a_rerun_removes_stray_temporaries_of_dead_writers_only(ref, tmp_path):
    ds = _copy(ref, tmp_path / "tmp")
    dead = ds / "shard-00001.h5.999999999-0badcafe.tmp"  # above any pid_max: no such process
    live = ds / f"shard-00001.h5.{os.getppid()}-0badcafe.tmp"  # a live writer's: kept
    for tmp in (dead, live):
        tmp.write_bytes(b"half a shard")
    generate("block-rearrange", ds, **ARGS)
    assert not dead.exists() and live.exists()


def test_a_shard_size_mismatch_is_named_as_such(ref, tmp_path):
    ds = _copy(ref, tmp_path / "size")
    meta = json.loads((ds / "meta.json").read_text())
    for size, extra in ((2, ""), (6, " and shard-00001.h5 exists")):
        (ds / "meta.json").write_text(json.dumps(meta | {"shard_size": size}))
        with pytest.raises(DatasetError) as err:
            OfflineDataset(ds)
        assert str(err.value) == (f"{ds / 'meta.json'} says shard_size {size} but shard-00000.h5 "
                                  f"holds 3 episodes{extra}; the shards were written with another "
                                  f"shard_size")
