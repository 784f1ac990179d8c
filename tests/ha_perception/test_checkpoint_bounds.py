"""Bounded checkpoint loading (issue 28): an archive that would inflate past 10x the config's
parameter bytes, or holds compressed entries, is refused from its zip directory before torch
reads it; no refusal passes on torch's advice to load unsafely."""
import json
import zipfile

import pytest
import torch

from ha_perception import checkpoint as ckpt
from ha_perception.config import config_to_dict
from ha_perception.model import build_model

from tiny_models import TINY, train_tiny


@pytest.fixture
def run(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"format": ckpt.FORMAT,
                                                      "model": config_to_dict(TINY)}))
    ckpt.atomic_save({"model": build_model(TINY).state_dict()}, tmp_path / "model.pt")
    return tmp_path


def _repack(path, name, data, compression):
    """The archive at ``path`` with one more entry ``name``."""
    with zipfile.ZipFile(path) as src:
        entries = [(i, src.read(i.filename)) for i in src.infolist()]
    with zipfile.ZipFile(path, "w") as dst:
        for info, body in entries:
            dst.writestr(info, body)
        dst.writestr(zipfile.ZipInfo(f"model/{name}"), data, compress_type=compression)


@pytest.fixture
def no_torch_load(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("torch.load ran on an archive that should have been refused")
    monkeypatch.setattr(torch, "load", refuse)


def test_a_sound_checkpoint_loads_and_its_limit_follows_its_config(run):
    model, _ = ckpt.load_model(run)
    params = sum(t.numel() * t.element_size() for t in model.state_dict().values())
    assert ckpt.byte_limit(model) == 10 * params + (1 << 20)


def test_a_zip_bomb_is_refused_from_its_directory_without_inflating(run, no_torch_load):
    weights = run / "model.pt"
    _repack(weights, "data/bomb", bytes(64 << 20), zipfile.ZIP_DEFLATED)
    assert weights.stat().st_size < 1 << 20  # 64 MiB of zeros in a small file
    with pytest.raises(ckpt.CheckpointError) as err:
        ckpt.load_model(run)
    assert str(err.value) == (f"checkpoint {weights} holds compressed entries (model/data/bomb, "
                              f"...), which torch.save never writes; refused before inflating it")


def test_an_archive_declaring_more_than_its_config_allows_is_refused(run, no_torch_load):
    weights = run / "model.pt"
    limit = ckpt.byte_limit(build_model(TINY))
    _repack(weights, "data/huge", bytes(limit), zipfile.ZIP_STORED)
    with pytest.raises(ckpt.CheckpointError) as err:
        ckpt.load_model(run)
    message = str(err.value)
    assert message.startswith(f"checkpoint {weights} declares ")
    assert message.endswith(f" bytes, more than the {limit} allowed; refused before inflating it")
    with pytest.raises(ckpt.CheckpointError, match="more than the 1000 allowed"):
        ckpt.load_payload(weights, max_bytes=1000)  # the bound of a caller without a config


def test_a_pickled_object_is_refused_without_torchs_advice_to_load_unsafely(tmp_path):
    path = tmp_path / "object.pt"
    torch.save({"model": zipfile.ZipInfo("x")}, path)  # any non-tensor object
    with pytest.raises(ckpt.CheckpointError) as err:
        ckpt.load_payload(path)
    assert str(err.value) == (f"checkpoint {path} is not a tensor file: it holds objects other "
                              f"than tensors, which HA never loads")
    assert "weights_only" not in str(err.value) and "trust" not in str(err.value)


def _flipped(path, count=256):
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid:mid + count] = bytes(b ^ 0xFF for b in data[mid:mid + count])
    path.write_bytes(bytes(data))


def test_flipped_bytes_fail_their_crc_and_are_refused_not_loaded(run):
    """torch's reader does not check the CRC-32 the archive stores: the flipped bytes used to
    load as weights (issue 40)."""
    weights = run / "model.pt"
    _flipped(weights)
    with pytest.raises(ckpt.CheckpointError) as err:
        ckpt.load_model(run)
    message = str(err.value)
    assert message.startswith(f"checkpoint {weights} is corrupt: the bytes of archive/data/")
    assert message.endswith(" fail their CRC-32 check")


def test_a_run_whose_training_state_is_damaged_is_refused_not_resumed(dataset, tmp_path,
                                                                     monkeypatch):
    from ha_perception.training.trainer import Trainer

    run = tmp_path / "run"
    train_tiny(dataset, run, 2)
    _flipped(run / ckpt.TRAINING_STATE)
    monkeypatch.setattr(Trainer, "run", lambda self: pytest.fail("resumed from flipped bytes"))
    with pytest.raises(ckpt.CheckpointError, match="fail their CRC-32 check"):
        train_tiny(dataset, run, 4)
