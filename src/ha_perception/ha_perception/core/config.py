"""What both dSLATE model configs share (:class:`ModelConfig`), and the error a bad one raises.

A model is described by one of two typed configs, each next to its model:

* :class:`ha_perception.slate.config.SlateConfig`, the ``paper`` preset's, for
  :class:`ha_perception.slate.model.Slate`;
* :class:`ha_perception.spatial.config.SpatialSlotsConfig`, the ``cpu`` preset's, for
  :class:`ha_perception.spatial.model.SpatialSlots`.

:func:`ha_perception.model.build_model` picks the model by the config's type, and config.json
names it by ``kind``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ha_msgs_py.errors import HAError

from .dynamics import DynamicsConfig
from .slot_attention import SlotAttentionConfig

__all__ = ["ConfigError", "ModelConfig", "PATCH"]

PATCH = 4  #: "Image Tokens = Image Size / 4" (Table 5): the dVAE's patch side


class ConfigError(HAError, ValueError):
    """A configuration is inconsistent or cannot be parsed."""


@dataclass(frozen=True)
class ModelConfig:
    """The fields of every dSLATE model config (the subclasses' defaults are their presets')."""

    #: which model: set by each subclass, written to config.json, never given
    kind: str = field(default="", init=False)
    image_size: int = 64  #: model input side; inputs of other sizes are resized to it
    patch: int = PATCH  #: pixels per token side; G = image_size / patch
    token_dim: int = 192  #: width of the slot-attention inputs
    slots: SlotAttentionConfig = field(default_factory=SlotAttentionConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    #: slot-attention iterations outside training: building the buffer (App. B.2) and control
    infer_iterations: int = 7

    def __post_init__(self) -> None:
        if self.patch < 1 or self.image_size % self.patch or self.patch & (self.patch - 1):
            raise ConfigError(f"patch must be a power of two dividing image_size, got "
                              f"{self.patch} for {self.image_size}")

    @property
    def grid(self) -> int:
        """Token grid side G = image_size / patch."""
        return self.image_size // self.patch

    @property
    def num_tokens(self) -> int:
        return self.grid * self.grid
