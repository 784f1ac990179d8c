"""dSLATE configuration: the model config, the named presets and their JSON form (Table 5).

Two presets:

* ``paper``: Table 5 exactly. SLATE (dVAE, vocabulary 4096, slot attention over token
  embeddings, a 4-layer 4-head autoregressive transformer decoder of width 192), 5 slots of
  width 192 split 96/96 into (z, s), 3 iterations, a 4-layer transformer dynamics of width 96,
  batch 32, 30k warmup steps, 64x64 images and peak lr 2e-4 (96x96 and 3e-4 for block-stack).
* ``cpu``: the same filter (slot attention with learned Gaussian slots, the z/s split, the
  transformer dynamics with z copied) sized to train on a 2-core CPU within an hour, with the
  spatial-broadcast mixture decoder of :mod:`ha_perception.mixture` (see its docstring for why).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from .decoder import TransformerDecoderConfig
from .dvae import DVAEConfig
from .dynamics import DynamicsConfig
from .mixture import MixtureDecoderConfig
from .slot_attention import SlotAttentionConfig

__all__ = ["ConfigError", "ModelConfig", "CONFIG_NAMES", "named_config", "config_to_dict", "model_config_from_dict"]

CONFIG_NAMES = ("paper", "cpu")
PATCH = 4  #: "Image Tokens = Image Size / 4" (Table 5): the dVAE's patch side


class ConfigError(ValueError):
    """A configuration is inconsistent or cannot be parsed."""


@dataclass(frozen=True)
class ModelConfig:
    """The whole dSLATE model."""

    image_size: int = 64  #: model input side; inputs of other sizes are resized to it
    patch: int = PATCH  #: pixels per token side; G = image_size / patch (4 for the dVAE)
    encoder: str = "dvae"  #: "dvae" (SLATE token embeddings) or "conv" (a small CNN)
    token_dim: int = 192  #: width of the slot-attention inputs (and of SLATE's decoder)
    dropout: float = 0.1  #: after the token embedding (Table 5)
    conv_hidden: int = 64  #: "conv" encoder: channels
    conv_layers: int = 1  #: "conv" encoder: 5x5 conv layers on the token grid after the downsampling
    dvae: DVAEConfig = field(default_factory=DVAEConfig)
    slots: SlotAttentionConfig = field(default_factory=SlotAttentionConfig)
    decoder: TransformerDecoderConfig | MixtureDecoderConfig = field(default_factory=TransformerDecoderConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    infer_iterations: int = 7  #: slot-attention iterations when building the buffer (App. B.2)

    def __post_init__(self) -> None:
        if self.patch < 1 or self.image_size % self.patch or self.patch & (self.patch - 1):
            raise ConfigError(f"patch must be a power of two dividing image_size, got {self.patch} "
                              f"for {self.image_size}")
        if self.encoder == "dvae" and self.patch != PATCH:
            raise ConfigError(f"the dVAE tokenises {PATCH}x{PATCH} patches; got patch={self.patch}")
        if self.encoder not in ("dvae", "conv"):
            raise ConfigError(f"encoder must be 'dvae' or 'conv', got {self.encoder!r}")
        needs_tokens = self.decoder.kind == "transformer" or getattr(self.decoder, "target", "") == "tokens"
        if needs_tokens and self.encoder != "dvae":
            raise ConfigError("a token-level decoder needs the dVAE encoder")

    @property
    def grid(self) -> int:
        """Token grid side G = image_size / patch."""
        return self.image_size // self.patch

    @property
    def num_tokens(self) -> int:
        return self.grid * self.grid

    @property
    def uses_dvae(self) -> bool:
        return self.encoder == "dvae"


def _paper(env: str) -> tuple[ModelConfig, dict[str, Any]]:
    stack = env == "block-stack"
    model = ModelConfig(image_size=96 if stack else 64)
    train = dict(batch_size=32, lr=3e-4 if stack else 2e-4, warmup_steps=30000, lr_decay="none",
                 grad_clip=1.0, pred_weight=1.0, consistency_weight=1.0, epochs=200)
    return model, train


#: input side of the ``cpu`` preset per env (default 32)
CPU_IMAGE_SIZE = {"block-stack": 48, "tabletop-rearrange": 64}


def _cpu(env: str) -> tuple[ModelConfig, dict[str, Any]]:
    # Half-resolution input with 2x2 tokens keeps the paper's token grid (the camera image / 4,
    # 16x16 at 64x64) at a quarter of the encoder cost; the mixture decoder reconstructs the
    # frame at token resolution (out_patch=1), and slot attention is differentiated implicitly,
    # which escaped the symmetric plateau where backpropagating through the iterations did not
    # (probes on block-rearrange, see the checkpoint's README). The side is set per env so that an
    # object covers a few tokens: block-rearrange's cubes are ~5 px at 32x32; tabletop's objects
    # are half that size, and at 32x32 no slot broke symmetry (held-out FG-ARI 0.12 after 3750
    # steps), so tabletop keeps the camera's 64x64 (a 32x32 token grid, ~4x the cost per step).
    model = ModelConfig(
        image_size=CPU_IMAGE_SIZE.get(env, 32),
        patch=2,
        encoder="conv",
        token_dim=64,
        dropout=0.0,
        conv_hidden=64,
        conv_layers=1,
        slots=SlotAttentionConfig(num_slots=5, iterations=3, slot_dim=64, z_dim=32, mlp_hidden=128,
                                  implicit=True),
        decoder=MixtureDecoderConfig(hidden=64, layers=2, kernel=3, target="pixels", out_patch=1),
        dynamics=DynamicsConfig(layers=2, heads=4, hidden=64),
    )
    train = dict(batch_size=8, lr=4e-4, warmup_steps=500, lr_decay="cosine", grad_clip=1.0,
                 pred_weight=0.0, consistency_weight=1.0, independent_steps=1500, minutes=60.0,
                 eval_interval=250)
    return model, train


def named_config(name: str, env: str = "block-rearrange") -> tuple[ModelConfig, dict[str, Any]]:
    """(model config, training overrides) of the preset ``name`` for ``env``."""
    presets = {"paper": _paper, "cpu": _cpu}
    if name not in presets:
        raise ConfigError(f"unknown config {name!r}; choose one of {', '.join(CONFIG_NAMES)}")
    return presets[name](env)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A (nested) config dataclass as a JSON-ready dict."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _build(cls: type, data: dict[str, Any]):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown fields {sorted(unknown)}")
    try:
        return cls(**data)
    except TypeError as exc:
        raise ConfigError(f"{cls.__name__}: {exc}") from None


def model_config_from_dict(data: dict[str, Any]) -> ModelConfig:
    """Inverse of :func:`config_to_dict` for :class:`ModelConfig`; raises ConfigError."""
    if not isinstance(data, dict):
        raise ConfigError("model config must be a JSON object")
    data = dict(data)
    try:
        decoder = dict(data.pop("decoder", {}))
        kind = decoder.get("kind", "transformer")
        decoder_cls = {"transformer": TransformerDecoderConfig, "mixture": MixtureDecoderConfig}.get(kind)
        if decoder_cls is None:
            raise ConfigError(f"unknown decoder kind {kind!r}")
        parts = dict(
            dvae=_build(DVAEConfig, dict(data.pop("dvae", {}))),
            slots=_build(SlotAttentionConfig, dict(data.pop("slots", {}))),
            decoder=_build(decoder_cls, decoder),
            dynamics=_build(DynamicsConfig, dict(data.pop("dynamics", {}))),
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"bad model config: {exc}") from None
    return _build(ModelConfig, {**data, **parts})
