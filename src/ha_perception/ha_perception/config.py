"""dSLATE configuration: the named presets and the JSON form of the model configs (Table 5).

Two presets, each of one model, described by its typed config (:mod:`.core.config`):

* ``paper``: Table 5 exactly, a :class:`.slate.config.SlateConfig`. SLATE (dVAE, vocabulary 4096,
  slot attention over token embeddings, a 4-layer 4-head autoregressive transformer decoder of
  width 192), 5 slots of width 192 split 96/96 into (z, s), 3 iterations, a 4-layer transformer
  dynamics of width 96, batch 32, 30k warmup steps, 64x64 images and peak lr 2e-4 (96x96 and
  3e-4 for block-stack). The model is :class:`ha_perception.slate.model.Slate`.
* ``cpu``: a :class:`.spatial.config.SpatialSlotsConfig`, the same filter (slot attention, the
  z/s split, the transformer dynamics with z copied) with spatial slots seeded at foreground
  blobs (a conv encoder of the frame and its difference from the background, s the slot's
  position, the slot-relative decoder), sized to train on a 2-core CPU within an hour; the
  shipped checkpoints. Per env it sets the input (:data:`CPU_INPUT`) and the inference settings
  chosen on the shipped checkpoint (:data:`CPU_INFERENCE`), so that the training command in a
  checkpoint's COMMAND.md gives its config.json. The model is
  :class:`ha_perception.spatial.model.SpatialSlots`.

:func:`ha_perception.model.build_model` builds the model a config describes. In config.json a
model config is its fields plus ``kind`` (format 5; format 6 adds three inference settings);
older formats named the model by three flags that had to agree, read by
:func:`model_config_from_dict` as the model they describe.
"""
from __future__ import annotations

import dataclasses
import json
import typing
from typing import Any

from ha_msgs_py.envs import DEFAULT_ENV, env_spec

from .core.config import ConfigError, ModelConfig
from .slate.config import SlateConfig
from .spatial.config import SpatialSlotsConfig

__all__ = ["ConfigError", "ModelConfig", "SlateConfig", "SpatialSlotsConfig", "CONFIG_NAMES",
           "CPU_INPUT", "CPU_INFERENCE", "FORMAT_VERSION", "MODEL_KINDS", "named_config",
           "config_to_dict", "model_config_from_dict", "override_model"]

CONFIG_NAMES = ("paper", "cpu")
#: the typed model configs by the ``kind`` config.json names them with
MODEL_KINDS = {cls.kind: cls for cls in (SlateConfig, SpatialSlotsConfig)}
#: the number of today's checkpoint format (``checkpoint.FORMAT``): the model config's layout
FORMAT_VERSION = 7


def _paper(env: str) -> tuple[ModelConfig, dict[str, Any]]:
    spec = env_spec(env)
    stack = spec.name == "block-stack"  # Table 5's lr differs on it
    model = SlateConfig(image_size=spec.image_size)
    train = dict(batch_size=32, lr=3e-4 if stack else 2e-4, warmup_steps=30000, lr_decay="none",
                 grad_clip=1.0, pred_weight=1.0, consistency_weight=1.0, epochs=200)
    return model, train


#: input side and token patch of the ``cpu`` preset per env (an env's ``checkpoint_env``: envs
#: that look alike share one): objects span a few tokens
CPU_INPUT = {"block-rearrange": (32, 1), "block-stack": (32, 1), "tabletop-rearrange": (64, 2),
             "tabletop-rearrange-continuous": (64, 2)}
#: the ``cpu`` preset's inference settings per env where they differ from the config's defaults,
#: chosen on the shipped checkpoint (why, and the figures: its COMMAND.md, "Inference
#: settings"). Block-stack moves each slot's predicted position onto the frame's own blob seeds;
#: tabletop lets the Gaussian prior around each seed alone decide the attention, in 4 iterations,
#: and the fixed-grid env also seeds objects too small for a blob and aligns on colour and area
CPU_INFERENCE: dict[str, dict[str, Any]] = {
    "block-stack": {"spatial": {"infer_reseed": True}},
    "tabletop-rearrange": {"infer_iterations": 4, "spatial": {
        "infer_appearance": 0.0, "infer_small_seeds": 1.0, "align_colour": 10.0,
        "align_area": 2.0}},
    "tabletop-rearrange-continuous": {"infer_iterations": 4, "spatial": {"infer_appearance": 0.0}},
}


def _cpu(env: str) -> tuple[ModelConfig, dict[str, Any]]:
    # The paper's filter (slot attention, h = (z, s) with z copied, a transformer dynamics
    # predicting s from the action) with spatial slots seeded at foreground blobs (spatial.py):
    # the background is the training frames' median, each object slot has a position and a
    # spread, z is read in slot-relative coordinates and s is the position. The masks are at
    # the input's pixel resolution on the block tasks (patch 1; a token is 2 camera pixels) and
    # at 2x2 input pixels on tabletop, whose 64x64 input keeps its ~5-pixel objects a few tokens
    # wide. Reconstruction runs through slot attention's own masks, so it trains them directly.
    name = env_spec(env).checkpoint_env
    side, patch = CPU_INPUT.get(name, (32, 1))
    model = _replace(SpatialSlotsConfig(image_size=side, patch=patch),
                     CPU_INFERENCE.get(name, {}))
    train = dict(batch_size=8, lr=4e-4, warmup_steps=250, lr_decay="cosine", grad_clip=1.0,
                 pred_weight=0.0, consistency_weight=1.0, independent_steps=0, identity_weight=1.0,
                 identity_temperature=1.0, track_weight=1.0, minutes=60.0, eval_interval=250)
    return model, train


def _replace(cfg: Any, changes: dict[str, Any]) -> Any:
    """``cfg`` with ``changes``, a section's changes given as a nested dict."""
    return dataclasses.replace(cfg, **{k: _replace(getattr(cfg, k), v) if isinstance(v, dict)
                                       else v for k, v in changes.items()})


def named_config(name: str, env: str = DEFAULT_ENV) -> tuple[ModelConfig, dict[str, Any]]:
    """(model config, training overrides) of the preset ``name`` for ``env``."""
    presets = {"paper": _paper, "cpu": _cpu}
    if name not in presets:
        raise ConfigError(f"unknown config {name!r}; choose one of {', '.join(CONFIG_NAMES)}")
    return presets[name](env)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A (nested) config dataclass as a JSON-ready dict (a model config's with its ``kind``)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


#: fields added after the first checkpoint format, with the value every format-1 file implies
#: (format-1 files describe SLATE models)
ADDED_FIELDS = {1: {"ModelConfig": {"conv_kernel": 5, "spatial": {"enabled": False}}},
                2: {"SpatialConfig": {"object_mass": 0.0, "split_min": 0.75}},
                3: {"SpatialConfig": {"infer_appearance": 1.0, "infer_reseed": False}},
                5: {"SpatialConfig": {"infer_small_seeds": 0.0, "align_colour": 0.0,
                                      "align_area": 0.0}},
                6: {"SpatialConfig": {"infer_fill_seeds": False}}}
#: the model a format-4 (or older) config describes, by its three flags (``encoder``,
#: ``decoder.kind``, ``spatial.enabled``), and the fields it held for the other model
LEGACY_KINDS = {("dvae", "transformer", False): ("slate", ("conv_hidden", "conv_layers",
                                                           "conv_kernel", "spatial")),
                ("conv", "relative", True): ("spatial", ("dropout", "dvae"))}


_SCALARS = {"int": (int,), "float": (int, float), "bool": (bool,), "str": (str,)}


def _with_added(data: dict[str, Any], section: str, version: int) -> dict[str, Any]:
    """``data`` (changed in place) with the fields of ``section`` added since format ``version``
    (:data:`ADDED_FIELDS`), at the values files of that format imply."""
    for old, added in ADDED_FIELDS.items():
        if version <= old:
            for name, value in added.get(section, {}).items():
                data.setdefault(name, value)
    return data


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


def _build(cls: type, data: dict[str, Any], version: int = FORMAT_VERSION):
    """``cls(**data)`` with its sections (the fields that are configs) built alike, refusing
    unknown and missing fields and wrong scalar types by name.

    Configs of older formats lack the fields added since (:data:`ADDED_FIELDS`); they take the
    values those files were written with.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__} must be a JSON object, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = set(data) - set(fields)
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown fields {sorted(unknown)}")
    data = _with_added(dict(data), cls.__name__, version)
    hints = typing.get_type_hints(cls)
    sections = {n for n in fields if dataclasses.is_dataclass(hints[n])}
    missing = [n for n in fields if n not in data]
    if lacking := [n for n in missing if n in sections]:
        raise ConfigError(f"{cls.__name__}: missing section(s) {lacking}")
    if missing:
        raise ConfigError(f"{cls.__name__}: missing field(s) {missing}")
    values = {}
    for name, value in data.items():
        if name in sections:
            values[name] = _build(hints[name], value, version)
        else:
            _check_type(cls, name, fields[name].type, value)
            values[name] = value
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{cls.__name__}: {exc}") from None


def _from_format_4(data: dict[str, Any], version: int) -> dict[str, Any]:
    """A model config of format 4 or older in today's form: ``kind`` from the three flags that
    had to agree (:data:`LEGACY_KINDS`), which it no longer holds, nor the fields of the other
    model."""
    data = _with_added(data, "ModelConfig", version)
    flags = [data.pop("encoder", None)]
    for section, flag in (("decoder", "kind"), ("spatial", "enabled")):
        if isinstance(data.get(section), dict):
            data[section] = dict(data[section])
            flags.append(data[section].pop(flag, None))
        else:
            flags.append(None)
    if flags[1] not in ("transformer", "relative"):
        raise ConfigError(f"unknown decoder kind {flags[1]!r}; choose 'transformer' (SLATE) or "
                          f"'relative' (spatial slots)")
    if tuple(flags) not in LEGACY_KINDS:
        raise ConfigError(f"encoder {flags[0]!r}, decoder kind {flags[1]!r} and spatial.enabled "
                          f"{flags[2]!r} describe no model (SLATE: 'dvae', 'transformer', false; "
                          f"spatial slots: 'conv', 'relative', true)")
    kind, other = LEGACY_KINDS[tuple(flags)]
    return {"kind": kind, **{k: v for k, v in data.items() if k not in other}}


def model_config_from_dict(data: dict[str, Any], version: int = FORMAT_VERSION) -> ModelConfig:
    """Inverse of :func:`config_to_dict` for a model config (the type its ``kind`` names);
    raises ConfigError.

    ``version`` is the checkpoint format's number: every field must be present (older files
    may lack the fields added since, :data:`ADDED_FIELDS`, and name the model by the flags of
    :data:`LEGACY_KINDS`).
    """
    if not isinstance(data, dict):
        raise ConfigError("model config must be a JSON object")
    data = dict(data)
    if version <= 4:
        data = _from_format_4(data, version)
    if "kind" not in data:
        raise ConfigError("model config: missing field(s) ['kind']")
    kind = data.pop("kind")
    if kind not in MODEL_KINDS:
        raise ConfigError(f"unknown model kind {kind!r}; choose "
                          f"{' or '.join(map(repr, MODEL_KINDS))}")
    return _build(MODEL_KINDS[kind], data, version)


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
        if key == "kind":
            raise ConfigError("model override 'kind': the model is the preset's (--config)")
        old = node[parts[-1]]
        if isinstance(old, bool) != isinstance(value, bool) or (
                isinstance(old, (int, float)) and not isinstance(value, (int, float))):
            raise ConfigError(f"model override {key!r}: expected {type(old).__name__}, got "
                              f"{value!r}")
        node[parts[-1]] = float(value) if isinstance(old, float) else value
    return model_config_from_dict(data)
