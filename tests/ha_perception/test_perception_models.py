"""dSLATE's two models behind one factory: the shipped checkpoint gives the entities it gave
before SLATE and spatial slots became two classes, and both models train through the trainer.

The expected numbers were recorded with the single-class model (the commit before the split) on
the scene below: three squares over the checkpoint's own background, the first moving down.
"""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ha_perception import checkpoint as ckpt
from ha_perception.api import Perception, default_checkpoint
from ha_perception.config import ConfigError, ModelConfig, config_to_dict, model_config_from_dict
from ha_perception.core.slot_filter import LossWeights
from ha_perception.model import build_model
from ha_perception.slate.model import Slate
from ha_perception.spatial.model import SpatialSlots
from ha_perception.training.config import TrainConfig
from ha_perception.training.trainer import Trainer
from ha_perception.training.videos import VideoSet

from tiny_models import format_4, tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: (RGB, top row, left column) of the 8x8-pixel squares on the 64x64 frames
SQUARES = [((200, 40, 40), 10, 12), ((40, 180, 60), 36, 20), ((50, 70, 210), 24, 44)]
ACTIONS = np.array([[[0.1, -0.2, 0.3, 0.0, 0.5, -0.1], [0.2, 0.1, -0.3, 0.4, 0.0, 0.2]]],
                   np.float32)

#: recorded per call (recorded_entities.json): sum of z, sum of |z|, the position p = s[:2] of
#: every slot, the argmax token of every slot's attention and its mean token index under it
EXPECTED = json.loads((Path(__file__).with_name("recorded_entities.json")).read_text())
#: the training losses of the shipped weights on the scene (eval mode), per LossWeights
EXPECTED_LOSSES = [
    (LossWeights(), False, {"recon": 0.6267678141593933, "consistency": 1.9425166845321655,
                            "track": 0.02301044762134552, "total": 2.592294931411743}),
    (LossWeights(consistency=2.0, identity=1.0, identity_temperature=1.0, track=0.5), False,
     {"recon": 0.6267678141593933, "consistency": 1.9425166845321655,
      "track": 0.02301044762134552, "identity": 0.3815707564353943, "total": 4.904877185821533}),
    (LossWeights(), True, {"recon": 0.5365786552429199, "total": 0.5365786552429199}),
]


@pytest.fixture(scope="module")
def shipped():
    """The shipped block-rearrange checkpoint and a 3-frame video [1, 3, 64, 64, 3] over its
    background."""
    p = Perception.from_checkpoint(default_checkpoint("block-rearrange"))
    bg = (p.model.background.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    video = np.repeat(bg.repeat(2, 0).repeat(2, 1)[None, None], 3, 1).copy()
    for t in range(3):
        for i, (rgb, r, c) in enumerate(SQUARES):
            dr = 4 * t if i == 0 else 0
            video[0, t, r + dr:r + dr + 8, c:c + 8] = rgb
    return p, video


def test_the_shipped_checkpoint_is_spatial_slots(shipped):
    assert type(shipped[0].model) is SpatialSlots


@pytest.mark.parametrize("env", ["block-rearrange", "block-stack", "tabletop-rearrange",
                                 "tabletop-rearrange-continuous"])
def test_a_shipped_checkpoint_loads_bit_identically(env):
    """Every tensor of the shipped file is the model's, under today's names: the slot attention
    layers of a format-4 (or older) file are its core's since format 5 (tabletop-rearrange's
    weights of 2026-12-25 were saved under today's names)."""
    path = default_checkpoint(env)
    model, _ = ckpt.load_model(path)
    raw = torch.load(path / ckpt.WEIGHTS, weights_only=True)
    state = model.state_dict()
    assert "slot_attention.core.to_q.weight" in state
    assert ("slot_attention.to_q.weight" in raw) is (env != "tabletop-rearrange")
    renamed = ckpt.upgrade_state(raw, model)
    assert len(renamed) == len(raw) == len(state) and set(renamed) == set(state)
    for (old, tensor), new in zip(raw.items(), renamed):
        assert new == old or new == old.replace("slot_attention.", "slot_attention.core.", 1)
        assert state[new].dtype == tensor.dtype and torch.equal(state[new], tensor), old
    assert ckpt.upgrade_state(state, model) is state  # today's layout is left as it is


def test_a_config_of_the_removed_mixture_decoder_is_refused_by_name():
    data = format_4(tiny("slate"))
    data["decoder"] = {"hidden": 16, "layers": 1, "kind": "mixture"}
    with pytest.raises(ConfigError, match=r"unknown decoder kind 'mixture'; choose 'transformer'"):
        model_config_from_dict(data, 3)


@pytest.mark.parametrize("kind", ["slate", "spatial"])
def test_a_format_4_config_is_read_as_the_model_its_flags_name(kind):
    """Format 4 and older named the model by three flags that had to agree; the fields of the
    other model they held are dropped, and flags that disagree are refused by name."""
    cfg = tiny(kind)
    assert model_config_from_dict(format_4(cfg), 4) == cfg
    assert model_config_from_dict(config_to_dict(cfg)) == cfg  # today's form: kind and fields
    data = format_4(cfg)
    data["encoder"] = "conv" if kind == "slate" else "dvae"
    with pytest.raises(ConfigError, match=r"describe no model \(SLATE: 'dvae', 'transformer', "
                                          r"false; spatial slots: 'conv', 'relative', true\)"):
        model_config_from_dict(data, 4)


def test_a_config_of_an_unknown_kind_is_refused_by_name():
    data = config_to_dict(tiny("spatial"))
    data["kind"] = "mixture"
    with pytest.raises(ConfigError, match=r"unknown model kind 'mixture'; choose 'slate' or "
                                          r"'spatial'"):
        model_config_from_dict(data)
    with pytest.raises(ConfigError, match="no model is described by a ModelConfig"):
        build_model(ModelConfig())


def test_infer_appearance_defaults_for_older_formats_and_refuses_bad_values():
    """Format-3 files predate ``spatial.infer_appearance`` and keep the appearance term; the
    current format needs the field, and a negative or non-finite share is refused by name."""
    data = format_4(tiny("spatial"))
    del data["spatial"]["infer_appearance"]
    assert model_config_from_dict(data, 3).spatial.infer_appearance == 1.0
    data = config_to_dict(tiny("spatial"))
    del data["spatial"]["infer_appearance"]
    with pytest.raises(ConfigError, match=r"missing field\(s\) \['infer_appearance'\]"):
        model_config_from_dict(data)
    for bad in (-0.5, float("inf"), float("nan")):
        data["spatial"]["infer_appearance"] = bad
        with pytest.raises(ConfigError, match="infer_appearance must be finite and >= 0"):
            model_config_from_dict(data)


@pytest.mark.parametrize("kind", ["images", "video"])
def test_the_shipped_checkpoint_gives_the_recorded_entities(shipped, kind):
    p, video = shipped
    ent = p.encode(video[0]) if kind == "images" else p.encode(video, ACTIONS)
    want = EXPECTED[kind]
    z_sum, z_abs, positions, argmax, centres = (want[k] for k in ("z_sum", "z_abs", "positions",
                                                                  "argmax", "mean_token"))
    z = ent.z.astype(np.float64)
    assert z.sum() == pytest.approx(z_sum, rel=1e-5)
    assert np.abs(z).sum() == pytest.approx(z_abs, rel=1e-6)
    np.testing.assert_allclose(ent.s.reshape(-1, 4)[:, :2].reshape(-1), positions, atol=2e-6)
    np.testing.assert_allclose(ent.s[..., :2] + ent.s[..., 2:], 1.0, atol=1e-6)  # s = (p, 1 - p)
    attn = ent.attn.reshape(-1, ent.attn.shape[-1]).astype(np.float64)
    assert attn.argmax(-1).tolist() == argmax
    mean_token = (attn * np.arange(attn.shape[-1])).sum(-1) / attn.sum(-1)
    np.testing.assert_allclose(mean_token, centres, atol=1.5e-3)


def test_the_shipped_checkpoint_finds_the_squares(shipped):
    """Every square's centre is within a token (of 32) of an object slot on every frame."""
    p, video = shipped
    ent = p.encode(video[0])
    for t in range(3):
        for i, (_, r, c) in enumerate(SQUARES):
            centre = np.array([c + 4, r + 4 + (4 * t if i == 0 else 0)]) / 64
            assert np.abs(ent.s[t, :-1, :2] - centre).max(-1).min() < 2 / 32, (t, i)


@pytest.mark.parametrize("weights, independent, expected", EXPECTED_LOSSES)
def test_the_shipped_checkpoint_gives_the_recorded_losses(shipped, weights, independent, expected):
    p, video = shipped
    with torch.no_grad():
        losses = p.model.losses(torch.from_numpy(video), torch.from_numpy(ACTIONS), 0,
                                weights=weights, independent=independent)
    assert {k: float(v) for k, v in losses.items()} == pytest.approx(expected, rel=1e-5)


def _videos() -> VideoSet:
    """Four 3-frame videos of two squares on a grey background (one moves), with actions."""
    rng = np.random.default_rng(0)
    images = np.full((4, 3, 16, 16, 3), 40, np.uint8)
    for e in range(4):
        for t in range(3):
            images[e, t, 2:6, 2 + 2 * t:6 + 2 * t] = (200, 30, 30)
            images[e, t, 9:13, 8:12] = (30, 200, 30)
    actions = rng.normal(size=(4, 2, 6)).astype(np.float32)
    return VideoSet({"images": images, "actions": actions}, 2, "made up")


@pytest.mark.parametrize("kind, model_cls, terms", [
    ("slate", Slate, {"recon", "dvae_mse", "consistency", "pred", "identity"}),
    ("spatial", SpatialSlots, {"recon", "consistency", "track", "identity"})])
def test_both_models_train_a_step_through_the_trainer(tmp_path, kind, model_cls, terms):
    """The trainer builds the model the config names and passes its loss weights whole."""
    tc = TrainConfig(batch_size=2, steps=1, warmup_steps=1, device="cpu", pred_weight=0.5,
                     consistency_weight=2.0, identity_weight=0.25, identity_temperature=1.0,
                     track_weight=3.0)
    trainer = Trainer(tiny(kind), tc, _videos(), {}, tmp_path, progress=False)
    assert type(trainer.model) is model_cls
    before = [p.detach().clone() for p in trainer.model.parameters()]
    losses = trainer._train_step()
    assert set(losses) == terms | {"total"} and trainer.step == 1
    weights = {"recon": 1.0, "dvae_mse": 1.0, "consistency": 2.0, "pred": 0.5, "identity": 0.25,
               "track": 3.0}
    assert losses["total"] == pytest.approx(sum(weights[k] * losses[k] for k in terms), rel=1e-5)
    assert any(not torch.equal(a, b) for a, b in zip(before, trainer.model.parameters()))
