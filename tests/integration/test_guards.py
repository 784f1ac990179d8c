"""Guards that a one-line bug would silently remove: each test fails when its guard goes.

Codec layout checks, the status level, per-episode dataset seeds, atomic shard writes, and the
checkpoint loader's refusal of pickles and of missing or unexpected tensors.
"""
import array
import pickle

import h5py
import numpy as np
import pytest
import torch
from sensor_msgs.msg import PointField

from ha_msgs_py.codecs import EpisodeStatus, entities_to_msg, msg_to_entities, status_to_msg
from ha_msgs_py.entities import Entities
from ha_msgs_py.errors import CodecError


def _entities(k: int = 3) -> Entities:
    rng = np.random.default_rng(0)
    return Entities(rng.normal(size=(k, 4)).astype(np.float32),
                    rng.normal(size=(k, 2)).astype(np.float32),
                    rng.uniform(size=(k, 6)).astype(np.float32))


def test_slot_states_with_shifted_field_offsets_are_refused():
    msg = entities_to_msg(_entities(), 5)
    msg.fields[4] = PointField(name="state", offset=msg.fields[4].offset + 4,
                               datatype=PointField.FLOAT32, count=msg.fields[4].count)
    with pytest.raises(CodecError, match="contiguous"):
        msg_to_entities(msg)


def test_slot_states_must_be_one_row():
    msg = entities_to_msg(_entities(4), 5)
    msg.height, msg.width = 2, 2
    with pytest.raises(CodecError, match="1 x K"):
        msg_to_entities(msg)


def test_big_endian_slot_states_decode_to_the_same_values():
    ent = _entities()
    msg = entities_to_msg(ent, 5)
    table = np.concatenate([ent.centroids(), np.zeros((3, 1)), ent.z, ent.s, ent.attn],
                           axis=1).astype(">f4")
    msg.is_bigendian = True
    msg.data = array.array("B", table.tobytes())
    back = msg_to_entities(msg)
    assert np.array_equal(back.z, ent.z) and np.array_equal(back.attn, ent.attn)


@pytest.mark.parametrize("action_status, truncated, level", [
    ("moved", False, 0), ("rejected: stale stamp", False, 1), ("moved", True, 1)])
def test_status_level_warns_after_a_refusal_or_a_truncation(action_status, truncated, level):
    s = EpisodeStatus("block-rearrange", 0, 3, 10, "task", 1, 2, action_status, False, truncated,
                      4, (0,), 0.25)
    assert status_to_msg(s, 9).status[0].level == bytes([level])


def test_every_episode_has_its_own_seed_and_shards_follow_them(tmp_path):
    from ha_sim_bridge.dataset import episode_seed, generate
    from ha_sim_bridge.envs import make_env

    ds = generate("block-rearrange", tmp_path / "d", episodes=6, num_objects=3, episode_length=2,
                  shard_size=3, seed=5, progress=False)
    first = ds.load(["images"])["images"][:, 0]
    env = make_env("block-rearrange", num_objects=3)
    # across both shards: the reset seed of episode i, computed independently
    for i in (0, 2, 3, 5):
        obs, _ = env.reset(seed=int(np.random.SeedSequence([5, i]).generate_state(1, np.uint32)[
            0]))
        assert np.array_equal(first[i], obs["image"]), f"episode {i}"
        assert (episode_seed(5, i)
                == int(np.random.SeedSequence([5, i]).generate_state(1, np.uint32)[0]))
    env.close()
    assert not np.array_equal(first[0], first[3])  # shard 1 does not repeat shard 0


def test_a_shard_write_that_fails_leaves_no_shard_behind(tmp_path, monkeypatch):
    from ha_sim_bridge import dataset

    real = h5py.File

    class Failing(real):
        def create_dataset(self, name, *a, **kw):
            if name == "positions":
                raise OSError("disk full")
            return super().create_dataset(name, *a, **kw)

    monkeypatch.setattr(dataset.h5py, "File", Failing)
    with pytest.raises(OSError, match="disk full"):
        dataset.generate("block-rearrange", tmp_path / "d", episodes=2, num_objects=2,
                         episode_length=2, progress=False)
    assert not (tmp_path / "d" / "shard-00000.h5").exists()  # only the temporary file was touched


class _Evil:
    def __reduce__(self):
        import os

        return (os.mkdir, (str(_Evil.target),))


def test_a_pickled_checkpoint_is_refused_without_running_it(tmp_path):
    from ha_perception.checkpoint import CheckpointError, load_payload

    _Evil.target = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:
        pickle.dump({"model": _Evil()}, f)
    with pytest.raises(CheckpointError, match="not a tensor file"):
        load_payload(path)
    torch.save({"model": _Evil()}, tmp_path / "evil2.pt")  # torch's zip format, same pickle inside
    with pytest.raises(CheckpointError):
        load_payload(tmp_path / "evil2.pt")
    assert not _Evil.target.exists()


@pytest.mark.parametrize("change", ["missing", "unexpected"])
def test_weights_with_missing_or_unexpected_tensors_are_refused(tmp_path, change):
    import json

    from ha_perception import checkpoint as ckpt
    from ha_perception.config import config_to_dict, named_config
    from ha_perception.model import build_model

    cfg, _ = named_config("cpu")
    state = build_model(cfg).state_dict()
    if change == "missing":
        state.pop(next(iter(state)))
    else:
        state["extra.weight"] = torch.zeros(2)
    (tmp_path / ckpt.CONFIG).write_text(json.dumps({"format": ckpt.FORMAT,
                                                    "model": config_to_dict(cfg)}))
    torch.save(state, tmp_path / ckpt.WEIGHTS)
    with pytest.raises(ckpt.CheckpointError, match="does not match its config"):
        ckpt.load_model(tmp_path)
