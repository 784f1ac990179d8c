"""dSLATE configuration: the model config, the named presets and their JSON form (Table 5).

Two presets:

* ``paper``: Table 5 exactly. SLATE (dVAE, vocabulary 4096, slot attention over token
  embeddings, a 4-layer 4-head autoregressive transformer decoder of width 192), 5 slots of
  width 192 split 96/96 into (z, s), 3 iterations, a 4-layer transformer dynamics of width 96,
  batch 32, 30k warmup steps, 64x64 images and peak lr 2e-4 (96x96 and 3e-4 for block-stack).
  The model is :class:`ha_perception.slate.Slate`.
* ``cpu``: the same filter (slot attention, the z/s split, the transformer dynamics with z
  copied) with spatial slots seeded at foreground blobs (a conv encoder of the frame and its
  difference from the background, s the slot's position, the slot-relative decoder), sized to
  train on a 2-core CPU within an hour; the shipped checkpoints. The model is
  :class:`ha_perception.spatial_filter.SpatialSlots`.

:func:`ha_perception.model.build_model` builds the model a config describes.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from ha_msgs_py.envs import DEFAULT_ENV, env_spec
from ha_msgs_py.errors import HAError

from .decoder import TransformerDecoderConfig
from .dvae import DVAEConfig
from .dynamics import DynamicsConfig
from .relative_decoder import RelativeDecoderConfig
from .slot_attention import SlotAttentionConfig
from .spatial import STATE_DIM, SpatialConfig

__all__ = ["ConfigError", "ModelConfig", "CONFIG_NAMES", "named_config", "config_to_dict",
           "model_config_from_dict", "override_model"]

CONFIG_NAMES = ("paper", "cpu")
PATCH = 4  #: "Image Tokens = Image Size / 4" (Table 5): the dVAE's patch side


class ConfigError(HAError, ValueError):
    """A configuration is inconsistent or cannot be parsed."""


@dataclass(frozen=True)
class ModelConfig:
    """The whole dSLATE model."""

    image_size: int = 64  #: model input side; inputs of other sizes are resized to it
    patch: int = PATCH  #: pixels per token side; G = image_size / patch (4 for the dVAE)
    encoder: str = "dvae"  #: "dvae" (SLATE's token embeddings) or "conv" (spatial slots' CNN)
    token_dim: int = 192  #: width of the slot-attention inputs (and of SLATE's decoder)
    dropout: float = 0.1  #: after the token embedding (Table 5)
    conv_hidden: int = 64  #: "conv" encoder: channels
    #: "conv" encoder: 5x5 conv layers on the token grid after the downsampling
    conv_layers: int = 1
    conv_kernel: int = 5  #: "conv" encoder: kernel side of its convolutions
    dvae: DVAEConfig = field(default_factory=DVAEConfig)
    slots: SlotAttentionConfig = field(default_factory=SlotAttentionConfig)
    decoder: TransformerDecoderConfig | RelativeDecoderConfig = field(
        default_factory=TransformerDecoderConfig)
    #: spatial slots seeded at foreground blobs
    spatial: SpatialConfig = field(default_factory=SpatialConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    infer_iterations: int = 7  #: slot-attention iterations when building the buffer (App. B.2)

    def __post_init__(self) -> None:
        if self.patch < 1 or self.image_size % self.patch or self.patch & (self.patch - 1):
            raise ConfigError(f"patch must be a power of two dividing image_size, got "
                              f"{self.patch} "
                              f"for {self.image_size}")
        if self.encoder == "dvae" and self.patch != PATCH:
            raise ConfigError(f"the dVAE tokenises {PATCH}x{PATCH} patches; got "
                              f"patch={self.patch}")
        if self.encoder not in ("dvae", "conv"):
            raise ConfigError(f"encoder must be 'dvae' or 'conv', got {self.encoder!r}")
        if self.decoder.kind == "transformer" and self.encoder != "dvae":
            raise ConfigError("SLATE's transformer decoder needs the dVAE encoder")
        if self.spatial.enabled != (self.decoder.kind == "relative"):
            raise ConfigError("spatial slots and the relative decoder go together")
        if self.spatial.enabled and (self.encoder != "conv" or self.slots.s_dim != STATE_DIM):
            raise ConfigError(f"spatial slots need the conv encoder and a state of width "
                              f"{STATE_DIM} "
                              f"(slot_dim = z_dim + {STATE_DIM}), got {self.encoder} and "
                              f"{self.slots.s_dim}")
        if self.conv_kernel % 2 == 0:
            raise ConfigError(f"conv_kernel must be odd, got {self.conv_kernel}")
        if self.spatial.enabled and self.spatial.sigma_min / self.grid > self.spatial.sigma_max:
            raise ConfigError(f"spatial.sigma_min ({self.spatial.sigma_min} tokens of a "
                              f"{self.grid}-token grid) "
                              f"exceeds spatial.sigma_max ({self.spatial.sigma_max} of the image)")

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
    spec = env_spec(env)
    stack = spec.name == "block-stack"  # Table 5's lr differs on it
    model = ModelConfig(image_size=spec.image_size)
    train = dict(batch_size=32, lr=3e-4 if stack else 2e-4, warmup_steps=30000, lr_decay="none",
                 grad_clip=1.0, pred_weight=1.0, consistency_weight=1.0, epochs=200)
    return model, train


#: input side and token patch of the ``cpu`` preset per env (an env's ``checkpoint_env``: envs
#: that look alike share one): objects span a few tokens
CPU_INPUT = {"block-rearrange": (32, 1), "block-stack": (32, 1), "tabletop-rearrange": (64, 2)}


def _cpu(env: str) -> tuple[ModelConfig, dict[str, Any]]:
    # The paper's filter (slot attention, h = (z, s) with z copied, a transformer dynamics
    # predicting s from the action) with spatial slots seeded at foreground blobs (spatial.py):
    # the background is the training frames' median, each object slot has a position and a
    # spread, z is read in slot-relative coordinates and s is the position. The masks are at
    # the input's pixel resolution on the block tasks (patch 1; a token is 2 camera pixels) and
    # at 2x2 input pixels on tabletop, whose 64x64 input keeps its ~5-pixel objects a few tokens
    # wide. Reconstruction runs through slot attention's own masks, so it trains them directly.
    side, patch = CPU_INPUT.get(env_spec(env).checkpoint_env, (32, 1))
    z_dim = 64
    model = ModelConfig(
        image_size=side,
        patch=patch,
        encoder="conv",
        token_dim=64,
        dropout=0.0,
        conv_hidden=32,
        conv_layers=2,
        conv_kernel=3,
        slots=SlotAttentionConfig(num_slots=5, iterations=3, slot_dim=z_dim + STATE_DIM,
                                  z_dim=z_dim, mlp_hidden=128, implicit=True),
        decoder=RelativeDecoderConfig(hidden=32, layers=2),
        dynamics=DynamicsConfig(layers=2, heads=4, hidden=64),
        spatial=SpatialConfig(enabled=True, rel_hidden=0, appearance_weight=0.1),
    )
    train = dict(batch_size=8, lr=4e-4, warmup_steps=250, lr_decay="cosine", grad_clip=1.0,
                 pred_weight=0.0, consistency_weight=1.0, independent_steps=0, identity_weight=1.0,
                 identity_temperature=1.0, track_weight=1.0, minutes=60.0, eval_interval=250)
    return model, train


def named_config(name: str, env: str = DEFAULT_ENV) -> tuple[ModelConfig, dict[str, Any]]:
    """(model config, training overrides) of the preset ``name`` for ``env``."""
    presets = {"paper": _paper, "cpu": _cpu}
    if name not in presets:
        raise ConfigError(f"unknown config {name!r}; choose one of {', '.join(CONFIG_NAMES)}")
    return presets[name](env)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A (nested) config dataclass as a JSON-ready dict."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


#: fields added after the first checkpoint format, with the value every format-1 file implies
ADDED_FIELDS = {1: {"ModelConfig": {"conv_kernel": 5,
                                    "spatial": dataclasses.asdict(SpatialConfig())}},
                2: {"SpatialConfig": {"object_mass": 0.0, "split_min": 0.75}},
                3: {"SpatialConfig": {"infer_appearance": 1.0, "infer_reseed": False}}}

_SCALARS = {"int": (int,), "float": (int, float), "bool": (bool,), "str": (str,)}


def _check_type(cls: type, name: str, annotation: str, value: Any) -> None:
    """Refuse a scalar field of the wrong JSON type, naming it and the expected type."""
    kinds = [k.strip() for k in str(annotation).split("|")]
    if value is None and "None" in kinds:
        return
    allowed = tuple(t for k in kinds for t in _SCALARS.get(k, ()))
    if not allowed:
        return  # a nested config, checked by its own _build
    if isinstance(value, bool) and bool not in allowed:
        ok = False
    else:
        ok = isinstance(value, allowed)
    if not ok:
        raise ConfigError(f"{cls.__name__}.{name} must be {' or '.join(kinds)}, got {value!r}")


def _build(cls: type, data: dict[str, Any], version: int = 5):
    """``cls(**data)``, refusing unknown and missing fields and wrong scalar types by name.

    Format-1 configs lack the fields added since (:data:`ADDED_FIELDS`); they take the values
    those files were written with.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__} must be a JSON object, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(fields)
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown fields {sorted(unknown)}")
    data = dict(data)
    for old, added in ADDED_FIELDS.items():
        if version <= old:
            for name, value in added.get(cls.__name__, {}).items():
                data.setdefault(name, value)
    missing = [n for n in fields if n not in data]
    if missing:
        raise ConfigError(f"{cls.__name__}: missing field(s) {missing}")
    for name, value in data.items():
        _check_type(cls, name, fields[name].type, value)
    try:
        return cls(**data)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{cls.__name__}: {exc}") from None


def model_config_from_dict(data: dict[str, Any], version: int = 5) -> ModelConfig:
    """Inverse of :func:`config_to_dict` for :class:`ModelConfig`; raises ConfigError.

    ``version`` is the checkpoint format's number: every field must be present (format 1 files
    may lack the fields added since, :data:`ADDED_FIELDS`).
    """
    if not isinstance(data, dict):
        raise ConfigError("model config must be a JSON object")
    data = dict(data)
    for old, added in ADDED_FIELDS.items():
        if version <= old:
            for name, value in added.get("ModelConfig", {}).items():
                data.setdefault(name, value)
    sections = {"dvae": DVAEConfig, "slots": SlotAttentionConfig, "decoder": None,
                "dynamics": DynamicsConfig, "spatial": SpatialConfig}
    missing = [k for k in sections if k not in data]
    if missing:
        raise ConfigError(f"ModelConfig: missing section(s) {missing}")
    decoder = data.pop("decoder")
    kind = decoder.get("kind") if isinstance(decoder, dict) else None
    decoder_cls = {"transformer": TransformerDecoderConfig,
                   "relative": RelativeDecoderConfig}.get(kind)
    if decoder_cls is None:
        raise ConfigError(f"unknown decoder kind {kind!r}; choose 'transformer' (SLATE) or "
                          f"'relative' (spatial slots)")
    parts = {"decoder": _build(decoder_cls, decoder, version)}
    for name, cls in sections.items():
        if cls is not None:
            parts[name] = _build(cls, data.pop(name), version)
    return _build(ModelConfig, {**data, **parts}, version)


def override_model(cfg: ModelConfig, assignments: list[str]) -> ModelConfig:
    """``cfg`` with ``KEY=VALUE`` assignments applied, KEY a dotted field path
    (``spatial.rel_hidden``).

    VALUE is parsed as JSON (``0``, ``0.5``, ``true``, ``"pixels"``), a bare word as a string;
    the result is checked like a loaded config. Raises ConfigError naming the key.
    """
    data = config_to_dict(cfg)
    for item in assignments:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"model override {item!r} is not KEY=VALUE")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        node, parts = data, key.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                raise ConfigError(f"model override {key!r}: {part!r} is not a config section")
            node = node[part]
        if parts[-1] not in node:
            raise ConfigError(f"model override {key!r}: no such field")
        old = node[parts[-1]]
        if isinstance(old, bool) != isinstance(value, bool) or (
                isinstance(old, (int, float)) and not isinstance(value, (int, float))):
            raise ConfigError(f"model override {key!r}: expected {type(old).__name__}, got "
                              f"{value!r}")
        node[parts[-1]] = float(value) if isinstance(old, float) else value
    return model_config_from_dict(data)
