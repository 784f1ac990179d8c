"""dSLATE training runs on a tiny generated dataset: checkpoints, resume, API, CLI, bad
checkpoints."""
import csv
import dataclasses
import json

import numpy as np
import pytest
import torch

from ha_msgs_py.entities import Entities
from ha_perception import checkpoint as ckpt
from ha_perception.api import Perception, PerceptionInputError, default_checkpoint
from ha_perception.config import model_config_from_dict
from ha_perception.training.train import train
from ha_perception.training.trainer import Trainer

from tiny_models import OPTS, TINY, format_4, tiny, train_tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def run_dir(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    train_tiny(dataset, out, 4)
    return out


def test_run_dir_contents(run_dir):
    meta = json.loads((run_dir / "config.json").read_text())
    assert meta["format"] == ckpt.FORMAT and meta["model"]["slots"]["slot_dim"] == 12
    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    assert [int(r["step"]) for r in rows] == [0, 2, 4]
    assert all(0.0 <= float(r["fg_ari"]) <= 1.0 and 0.0 <= float(r["fg_ari_tok"]) <= 1.0
               for r in rows)
    assert rows[-1]["loss_total"] and rows[-1]["isolate"] and rows[-1]["gen_align"]
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert state["step"] == 4 and set(state) == {"model", "optimizer", "step", "elapsed"}
    weights = torch.load(run_dir / "model.pt", weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in weights.values())


def test_api_encode_images_and_videos(run_dir):
    p = Perception.from_checkpoint(run_dir)
    # resized to 16
    images = np.random.default_rng(0).integers(0, 256, (2, 40, 40, 3), dtype=np.uint8)
    ent = p.encode(images)
    assert isinstance(ent, Entities)
    assert ent.z.shape == (2, 3, 8) and ent.s.shape == (2, 3, 4) and ent.attn.shape == (2, 3, 256)
    np.testing.assert_allclose(ent.attn.sum(1), 1.0, atol=1e-5)
    again = p.encode(images)
    np.testing.assert_array_equal(again.z, ent.z)  # seeded initial slots: reproducible
    assert p.encode(images, num_slots=6, iterations=1).z.shape == (2, 6, 8)
    videos = np.repeat(images[:, None], 3, axis=1)
    ent_v = p.encode(videos, np.zeros((2, 2, 6), np.float32))
    assert ent_v.z.shape == (2, 3, 3, 8) and ent_v.attn.shape == (2, 3, 3, 256)
    with pytest.raises(PerceptionInputError):
        p.encode(images.astype(np.float32))
    with pytest.raises(PerceptionInputError):
        p.encode(videos)  # actions missing
    with pytest.raises(PerceptionInputError):
        p.encode(videos, np.zeros((2, 3, 6), np.float32))


def test_default_checkpoint_path():
    path = default_checkpoint("block-rearrange")
    assert path.parts[-4:] == ("ha_perception", "data", "checkpoints", "block-rearrange")


@pytest.mark.parametrize("kind", ["spatial", "slate"])
def test_interrupted_run_resumes_to_the_same_weights(kind, dataset, tmp_path, monkeypatch):
    model = TINY if kind == "spatial" else tiny("slate")  # the cpu and paper presets' models
    train_tiny(dataset, tmp_path / "full", 6, model)
    original = Trainer._train_step

    def dies_at_step_4(self):
        if self.step == 4:
            raise KeyboardInterrupt  # killed mid-run, after the step-4 checkpoint
        return original(self)

    monkeypatch.setattr(Trainer, "_train_step", dies_at_step_4)
    with pytest.raises(KeyboardInterrupt):
        train_tiny(dataset, tmp_path / "cut", 6, model, checkpoint_minutes=0.0)
    assert torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=True)["step"] == 4
    monkeypatch.setattr(Trainer, "_train_step", original)
    torch.manual_seed(123)  # whatever the caller's generators hold (issue 40: byte for byte)
    np.random.seed(123)
    train_tiny(dataset, tmp_path / "cut", 6, model)
    # each step draws from generators seeded by (seed, step, rank): nothing else to restore
    assert (tmp_path / "cut" / "model.pt").read_bytes() == (
        tmp_path / "full" / "model.pt").read_bytes()
    full = torch.load(tmp_path / "full" / "checkpoint.pt", weights_only=True)
    cut = torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=True)
    for key, value in full["optimizer"]["state"].items():  # Adam's moments too
        assert all(torch.equal(v, cut["optimizer"]["state"][key][k]) for k, v in value.items())
    steps = [int(r["step"]) for r in csv.DictReader((tmp_path / "cut" / "metrics.csv").open())]
    assert steps == [0, 2, 4, 6]
    rows = [{k: v for k, v in r.items() if k not in ("minutes", "eval_seconds")}
            for d in ("full", "cut")
            for r in csv.DictReader((tmp_path / d / "metrics.csv").open())]
    assert rows[:4] == rows[4:]  # the same losses and metrics, row for row


def test_resume_with_another_config_is_refused(dataset, run_dir):
    with pytest.raises(ckpt.CheckpointError, match="different configuration"):
        train_tiny(dataset, run_dir, 8, lr=1e-2)


def test_init_fine_tunes_from_another_runs_weights(dataset, run_dir, tmp_path, monkeypatch):
    seen = {}
    original = Trainer._train_step

    def record_first(self):
        seen.setdefault("start", {k: v.clone() for k, v in self.model.state_dict().items()})
        return original(self)

    monkeypatch.setattr(Trainer, "_train_step", record_first)
    train_tiny(dataset, tmp_path / "ft", 2, init=str(run_dir), identity_weight=1.0,
           independent_steps=0)
    source = torch.load(run_dir / "model.pt", weights_only=True)
    for key in source:
        torch.testing.assert_close(seen["start"][key], source[key], msg=key)
    rows = list(csv.DictReader((tmp_path / "ft" / "metrics.csv").open()))
    assert rows[-1]["loss_identity"] != ""  # the identity term trained
    with pytest.raises(ckpt.CheckpointError, match="different configuration"):
        other = dataclasses.replace(TINY, conv_hidden=4)
        train(dataset, tmp_path / "bad", "cpu", "block-rearrange",
              {**OPTS, "steps": 1, "init": str(run_dir)}, progress=False, model_config=other)


def _copy_run(run_dir, dest):
    dest.mkdir()
    for name in ("config.json", "model.pt"):
        (dest / name).write_bytes((run_dir / name).read_bytes())
    return dest


def test_corrupt_checkpoints_raise_clear_errors(run_dir, tmp_path):
    bad = _copy_run(run_dir, tmp_path / "garbage")
    (bad / "model.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ckpt.CheckpointError, match="corrupt"):
        Perception.from_checkpoint(bad)
    cut = _copy_run(run_dir, tmp_path / "truncated")
    data = (cut / "model.pt").read_bytes()
    (cut / "model.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(ckpt.CheckpointError):
        Perception.from_checkpoint(cut)
    pickled = _copy_run(run_dir, tmp_path / "pickled")
    # arbitrary pickle: refused by weights_only
    torch.save({"model": object()}, pickled / "model.pt")
    with pytest.raises(ckpt.CheckpointError):
        Perception.from_checkpoint(pickled)
    with pytest.raises(ckpt.CheckpointError, match="does not exist"):
        Perception.from_checkpoint(tmp_path / "nowhere.pt")
    assert issubclass(ckpt.CheckpointError, ValueError)


def test_mismatched_config_raises_clear_error(run_dir, tmp_path):
    other = _copy_run(run_dir, tmp_path / "mismatch")
    meta = json.loads((other / "config.json").read_text())
    meta["model"]["slots"]["slot_dim"] = 20  # z_dim + 4: a valid config, other weights
    meta["model"]["slots"]["z_dim"] = 16
    (other / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ckpt.CheckpointError, match="does not match"):
        Perception.from_checkpoint(other)
    (other / "config.json").write_text("{broken")
    with pytest.raises(ckpt.CheckpointError, match="corrupt"):
        Perception.from_checkpoint(other)
    (other / "config.json").unlink()
    with pytest.raises(ckpt.CheckpointError, match="config.json"):
        Perception.from_checkpoint(other)


def test_cli_train_and_perceive(dataset, run_dir, tmp_path):
    import imageio.v3 as iio

    from ha_lab.cli import main

    out = tmp_path / "cli-run"
    rc = main(["train", "--env", "block-rearrange", "--data", str(dataset), "--config", "cpu",
               "--out", str(out),
               "--steps", "1", "--batch-size", "1", "--eval-episodes", "2", "--no-progress"])
    assert rc == 0 and (out / "model.pt").is_file()
    assert json.loads((out / "config.json").read_text())["command"].startswith("ha train")
    assert main(["train", "--env", "block-stack", "--data", str(dataset), "--out", str(out)]) == 2
    image = np.zeros((32, 32, 3), np.uint8)
    image[4:12, 4:12] = (200, 30, 30)
    iio.imwrite(tmp_path / "x.png", image)
    rc = main(["perceive", "--checkpoint", str(run_dir), "--image", str(tmp_path / "x.png"),
               "--out", str(tmp_path / "masks.png"), "--scale", "2"])
    assert rc == 0
    assert iio.imread(tmp_path / "masks.png").shape == (64, (3 + 2) * 64, 3)
    assert main(["perceive", "--checkpoint", str(tmp_path / "none"), "--image",
                 str(tmp_path / "x.png"), "--out", str(tmp_path / "m.png")]) == 2


def test_recorded_train_command_keeps_zero_values():
    import argparse

    from ha_perception.cli.train import _command_line

    args = argparse.Namespace(env="block-rearrange", independent_steps=0, lr=None,
                              no_progress=False, init="out/run", func=print)
    assert (_command_line(args)
            == "ha train --env block-rearrange --independent-steps 0 --init out/run")


def test_spatial_preset_trains_sets_the_background_and_resumes(dataset, tmp_path):
    """The cpu preset (spatial slots) end to end on a tiny size: the median background is saved
    with the weights, the track and identity terms are logged, and a rerun resumes."""
    out = tmp_path / "spatial"
    train_tiny(dataset, out, 2)
    model, _ = ckpt.load_model(out)
    from ha_perception.training.videos import load_videos

    frames = torch.from_numpy(load_videos(dataset).arrays["images"].reshape(-1, 32, 32, 3))
    median = model.prepare(frames).median(0).values
    # all 18 frames: fewer than the sample size
    assert torch.allclose(model.background, median, atol=1 / 255)
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert rows[-1]["loss_track"] != "" and rows[-1]["loss_identity"] != ""
    train_tiny(dataset, out, 4)
    assert torch.load(out / "checkpoint.pt", weights_only=True)["step"] == 4


def test_a_run_started_by_an_older_format_resumes(dataset, tmp_path):
    """A format-2 run dir (the model named by its flags, fewer training options, the layers of
    slot attention under their old names) resumes with what it implies."""
    out = tmp_path / "old"
    train_tiny(dataset, out, 2)
    meta = json.loads((out / "config.json").read_text())
    meta["format"] = "ha-dslate/2"
    meta["model"] = format_4(model_config_from_dict(meta["model"]))
    for key in ("device", "precision", "track_weight"):
        meta["train"].pop(key)
    (out / "config.json").write_text(json.dumps(meta))
    # and its slot attention's layers at their format-2 names (not yet those of the core)
    state = torch.load(out / ckpt.TRAINING_STATE, weights_only=True)
    state["model"] = {k.replace("slot_attention.core.", "slot_attention."): v
                      for k, v in state["model"].items()}
    ckpt.atomic_save(state, out / ckpt.TRAINING_STATE)
    train_tiny(dataset, out, 4)
    assert torch.load(out / "checkpoint.pt", weights_only=True)["step"] == 4
    meta = json.loads((out / "config.json").read_text())
    meta["train"]["lr"] = 1.0  # a real change is still refused
    (out / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ckpt.CheckpointError, match="different configuration"):
        train_tiny(dataset, out, 6)
