"""Bad files and inputs: each refused with a clear error naming the file or field; nothing
poisoned.

One test per failure found by probing (a NaN dataset, incomplete configs and metadata, a
truncated shard, an impossible cube count, stray exceptions in the CLI, a graph off the table).
"""
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from ha_msgs_py.errors import HAError, UsageError
from ha_sim_bridge.dataset import DatasetError, OfflineDataset, generate

HA = [str(Path(sys.executable).with_name("ha"))]

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _ha(*args):
    return subprocess.run(HA + [str(a) for a in args], capture_output=True, text=True, timeout=300)


def _last_line(out) -> str:
    lines = [ln for ln in out.stderr.splitlines()
             if ln.strip() and "argv[0]" not in ln and "pybullet build" not in ln]
    return lines[-1] if lines else ""


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A 2-shard, 32x32 block-rearrange dataset (made once; tests copy it before breaking it)."""
    root = tmp_path_factory.mktemp("data") / "ds"
    generate("block-rearrange", root, episodes=8, num_objects=2, episode_length=3, shard_size=4,
             image_size=32, progress=False)
    return root


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_nan_in_a_shard_is_refused_where_it_is_read_naming_shard_and_key(small, tmp_path):
    ds = _copy(small, tmp_path / "nan")
    with h5py.File(ds / "shard-00001.h5", "a") as f:
        f["actions"][...] = np.nan
    data = OfflineDataset(ds)
    data.load(["actions"], 0, 4)  # shard 0 is fine
    with pytest.raises(DatasetError, match=r"shard-00001\.h5: 'actions' holds non-finite values"):
        data.load(["actions"])


def test_train_on_a_nan_dataset_exits_nonzero_and_writes_no_weights(small, tmp_path):
    ds = _copy(small, tmp_path / "nan")
    with h5py.File(ds / "shard-00000.h5", "a") as f:
        f["actions"][...] = np.nan
    out = _ha("train", "--env", "block-rearrange", "--data", ds, "--out", tmp_path / "run",
              "--steps", 2, "--eval-interval", 2, "--no-progress")
    assert (out.returncode == 2 and "shard-00000.h5" in _last_line(out)
            and "actions" in _last_line(out))
    assert not (tmp_path / "run" / "model.pt").exists()
    out = _ha("graph", "build", "--env", "block-rearrange", "--data", ds, "--out", tmp_path / "g")
    assert out.returncode == 2 and "shard-00000.h5" in _last_line(out), out.stderr[-2000:]


def test_a_wrong_shape_or_dtype_names_the_key(small, tmp_path):
    ds = _copy(small, tmp_path / "shape")
    with h5py.File(ds / "shard-00000.h5", "a") as f:
        moved = f["moved"][...]
        del f["moved"]
        f["moved"] = moved.astype(np.float64)
    with pytest.raises(DatasetError, match=r"'moved' is float64 .* expected int8"):
        OfflineDataset(ds).load(["moved"])


def test_a_nonfinite_loss_stops_training_and_keeps_the_last_good_checkpoint(
    small, tmp_path, monkeypatch):
    from ha_perception import checkpoint as ckpt
    from ha_perception.spatial.model import SpatialSlots
    from ha_perception.training.train import train

    from tiny_models import OPTS, TINY

    run = lambda steps: train(small, tmp_path / "run", "cpu", "block-rearrange",  # noqa: E731
                              {**OPTS, "steps": steps},
                              val=str(small), gen=str(small), progress=False, model_config=TINY)
    run(2)
    good = torch.load(tmp_path / "run" / ckpt.TRAINING_STATE, weights_only=True)
    real = SpatialSlots.losses

    def poisoned(self, *a, **kw):
        out = real(self, *a, **kw)
        out["recon"] = out["recon"] * float("nan")
        out["total"] = out["total"] + out["recon"]
        return out

    monkeypatch.setattr(SpatialSlots, "losses", poisoned)
    with pytest.raises(HAError, match=r"step 2: non-finite loss recon, total"):
        run(4)
    kept = torch.load(tmp_path / "run" / ckpt.TRAINING_STATE, weights_only=True)
    assert kept["step"] == good["step"] == 2
    assert all(torch.isfinite(t).all() for t in kept["model"].values() if t.is_floating_point())


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.pop("image_size"), r"missing field\(s\) \['image_size'\]"),
    (lambda m: m["slots"].pop("implicit"),
     r"SlotAttentionConfig: missing field\(s\) \['implicit'\]"),
    (lambda m: m.update(image_size="abc"),
     r"SpatialSlotsConfig.image_size must be int, got 'abc'"),
    (lambda m: m["slots"].update(implicit=1), r"SlotAttentionConfig.implicit must be bool, got 1"),
    (lambda m: m.pop("spatial"), r"missing section\(s\) \['spatial'\]"),
])
def test_an_incomplete_or_mistyped_model_config_is_refused_by_name(tmp_path, edit, message):
    from ha_perception import checkpoint as ckpt
    from ha_perception.config import config_to_dict, named_config
    from ha_perception.model import build_model

    cfg, _ = named_config("cpu", "block-rearrange")
    run = tmp_path / "ckpt"
    run.mkdir()
    torch.save(build_model(cfg).state_dict(), run / ckpt.WEIGHTS)
    model = config_to_dict(cfg)
    edit(model)
    (run / ckpt.CONFIG).write_text(json.dumps({"format": ckpt.FORMAT, "model": model}))
    with pytest.raises(ckpt.CheckpointError, match=message) as info:
        ckpt.load_model(run)
    assert "config.json" in str(info.value)
    image = tmp_path / "img.png"
    import imageio.v3 as iio

    iio.imwrite(image, np.zeros((64, 64, 3), np.uint8))
    out = _ha("perceive", "--checkpoint", run, "--image", image, "--out", tmp_path / "o.png")
    assert out.returncode == 2 and "config.json" in _last_line(out)


def test_a_format_1_config_takes_the_stated_defaults_of_later_fields(tmp_path):
    from ha_perception import checkpoint as ckpt
    from ha_perception.config import ADDED_FIELDS
    from ha_perception.model import build_model

    from tiny_models import format_4, tiny

    old = format_4(tiny("slate"))  # format-1 files describe models without spatial slots
    for name in ADDED_FIELDS[1]["ModelConfig"]:
        old.pop(name)
    run = tmp_path / "v1"
    run.mkdir()
    (run / ckpt.CONFIG).write_text(json.dumps({"format": "ha-dslate/1", "model": old}))
    from ha_perception.config import model_config_from_dict

    legacy = model_config_from_dict(old, 1)
    assert legacy == tiny("slate")
    torch.save(build_model(legacy).state_dict(), run / ckpt.WEIGHTS)
    assert ckpt.load_model(run)[0].cfg == legacy
    # the current format: refused (a model config names its kind and holds every field)
    (run / ckpt.CONFIG).write_text(json.dumps({"format": ckpt.FORMAT, "model": old}))
    with pytest.raises(ckpt.CheckpointError, match="missing"):
        ckpt.load_model(run)


@pytest.mark.parametrize("key", ["episodes", "shard_size", "image_size"])
def test_meta_json_without_a_key_names_it(small, tmp_path, key):
    ds = _copy(small, tmp_path / "meta")
    meta = json.loads((ds / "meta.json").read_text())
    del meta[key]
    (ds / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=f"has no '{key}' field"):
        OfflineDataset(ds)
    for args in (("data", "info", ds),
                 ("train", "--env", "block-rearrange", "--data", ds, "--out", tmp_path / "r",
                  "--steps", 1)):
        out = _ha(*args)
        assert out.returncode == 2 and f"'{key}'" in _last_line(out), out.stderr[-1500:]


def test_meta_json_with_a_wrong_type_names_field_and_type(small, tmp_path):
    ds = _copy(small, tmp_path / "meta")
    meta = json.loads((ds / "meta.json").read_text())
    meta["num_objects"] = "two"
    (ds / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"'num_objects' must be int, got 'two'"):
        OfflineDataset(ds)


def test_rerunning_generate_repairs_a_truncated_shard(small, tmp_path):
    ds = _copy(small, tmp_path / "trunc")
    shard = ds / "shard-00001.h5"
    whole = OfflineDataset(small).load()
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    with pytest.raises(DatasetError, match="shard-00001.h5"):
        OfflineDataset(ds).load()
    before = (ds / "shard-00000.h5").stat().st_mtime_ns
    generate("block-rearrange", ds, episodes=8, num_objects=2, episode_length=3, shard_size=4,
             image_size=32, progress=False)
    repaired = OfflineDataset(ds).load()
    assert all(np.array_equal(repaired[k], whole[k]) for k in whole)
    assert (ds / "shard-00000.h5").stat().st_mtime_ns == before  # the good shard was only read


def test_a_cube_count_without_a_task_is_refused_everywhere(tmp_path):
    for args in (("rollout", "--env", "block-rearrange", "--policy", "oracle", "--objects", 16),
                 ("data", "generate", "--env", "block-rearrange", "--objects", 16, "--episodes", 1,
                  "--out", tmp_path / "d16"),
                 ("eval", "--env", "block-rearrange", "--method", "rand", "--objects", 16,
                  "--episodes", 1, "--seeds", 1, "--out", tmp_path / "e16")):
        out = _ha(*args)
        want = "error: num_objects: block-rearrange holds 1..15 objects, got 16"
        assert out.returncode == 2 and _last_line(out).endswith(want), (args, out.stderr[-1500:])


def _parser_raising(exc):
    """A stand-in for ``ha_lab.cli.build_parser``: its one subcommand, ``boom``, raises ``exc``."""
    import argparse

    def build():
        parser = argparse.ArgumentParser(prog="ha")
        sub = parser.add_subparsers(dest="command")

        def run(args):
            raise exc
        sub.add_parser("boom").set_defaults(func=run)
        return parser
    return build


def test_the_cli_reports_project_errors_and_lets_bugs_show_their_traceback(monkeypatch, capsys):
    from ha_lab import cli

    monkeypatch.setattr(cli, "build_parser",
                        _parser_raising(UsageError("--data: no such dataset")))
    assert cli.main(["boom"]) == 2
    assert "ha boom: error: --data: no such dataset" in capsys.readouterr().err
    monkeypatch.setattr(cli, "build_parser", _parser_raising(OSError("disk full")))
    assert cli.main(["boom"]) == 2
    monkeypatch.setattr(cli, "build_parser",
                        _parser_raising(ValueError("setting an array element")))
    # numpy's words mean a bug here
    with pytest.raises(ValueError, match="setting an array element"):
        cli.main(["boom"])


def test_the_cli_says_disk_full_with_exit_1_and_other_os_errors_keep_2(monkeypatch, capsys):
    import errno

    from ha_lab import cli

    monkeypatch.setattr(cli, "build_parser", _parser_raising(
        OSError(errno.ENOSPC, "No space left on device", "run/model.pt")))
    assert cli.main(["boom"]) == 1
    assert capsys.readouterr().err == ("ha boom: error: disk full: [Errno 28] No space left on "
                                       "device: 'run/model.pt'\n")
    monkeypatch.setattr(cli, "build_parser", _parser_raising(
        OSError(errno.EACCES, "Permission denied", "run")))
    assert cli.main(["boom"]) == 2


def test_a_graph_off_the_table_is_refused_when_loaded_for_an_env(tmp_path):
    from ha_lab.eval.synthetic import GridWorld
    from ha_planner.build import build_graph_from_arrays
    from ha_planner.graph import GraphError
    from ha_planner.graph_files import load_graph, save_graph
    from ha_planner.graph_meta import GraphConfig

    w = GridWorld()
    ent, actions, _ = w.videos(60, 3)
    meta = {"env": "block-rearrange", "data_meta": {"workspace_low": [-0.2, -0.2, 0.0],
                                                     "workspace_high": [0.2, 0.2, 0.08]}}
    good = build_graph_from_arrays(ent, np.clip(actions, -0.2, 0.2), GraphConfig(), meta=meta)
    save_graph(good, tmp_path / "good")
    load_graph(tmp_path / "good", "block-rearrange")
    with pytest.raises(GraphError, match="built for block-rearrange, not block-stack"):
        load_graph(tmp_path / "good", "block-stack")
    off = actions.copy()
    off[..., 3] = 50.0  # every place point 50 m away
    bad = build_graph_from_arrays(ent, off, GraphConfig(), meta=meta)
    save_graph(bad, tmp_path / "bad")
    load_graph(tmp_path / "bad")  # no env: the file itself is sound
    with pytest.raises(GraphError, match=r"place point .* lies off the block-rearrange workspace"):
        load_graph(tmp_path / "bad", "block-rearrange")
