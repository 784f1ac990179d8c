"""The model config of spatial slots, the ``cpu`` preset's model
(:class:`.model.SpatialSlots`, the shipped checkpoints)."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..core.config import ConfigError, ModelConfig
from ..core.dynamics import DynamicsConfig
from ..core.slot_attention import SlotAttentionConfig
from .attention import STATE_DIM, SpatialConfig
from .decoder import RelativeDecoderConfig

__all__ = ["SpatialSlotsConfig"]

Z_DIM = 64  #: the slot vector z of the cpu preset


@dataclass(frozen=True)
class SpatialSlotsConfig(ModelConfig):
    """Spatial slots: a conv encoder of the frame and its difference from the background, slot
    attention seeded at foreground blobs (s = the slot's position, width :data:`STATE_DIM`) and
    the slot-relative decoder. The defaults are the ``cpu`` preset's on the block envs, sized to
    train on a 2-core CPU within an hour (``config.named_config`` sets the per-env values)."""

    kind: str = field(default="spatial", init=False)
    image_size: int = 32
    patch: int = 1
    token_dim: int = 64
    conv_hidden: int = 32  #: channels of the conv encoder
    conv_layers: int = 2  #: its convs on the token grid after the downsampling
    conv_kernel: int = 3  #: the kernel side of its convs (odd)
    slots: SlotAttentionConfig = field(default_factory=lambda: SlotAttentionConfig(
        num_slots=5, iterations=3, slot_dim=Z_DIM + STATE_DIM, z_dim=Z_DIM, mlp_hidden=128,
        implicit=True))
    decoder: RelativeDecoderConfig = field(default_factory=lambda: RelativeDecoderConfig(
        hidden=32, layers=2))
    dynamics: DynamicsConfig = field(default_factory=lambda: DynamicsConfig(
        layers=2, heads=4, hidden=64))
    #: the foreground prior that seeds the slots, and the inference settings
    spatial: SpatialConfig = field(default_factory=lambda: SpatialConfig(
        rel_hidden=0, appearance_weight=0.1))

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.slots.s_dim != STATE_DIM:
            raise ConfigError(f"spatial slots need a state of width {STATE_DIM} (slot_dim = "
                              f"z_dim + {STATE_DIM}), got {self.slots.s_dim}")
        if self.conv_kernel % 2 == 0:
            raise ConfigError(f"conv_kernel must be odd, got {self.conv_kernel}")
        if self.spatial.sigma_min / self.grid > self.spatial.sigma_max:
            raise ConfigError(f"spatial.sigma_min ({self.spatial.sigma_min} tokens of a "
                              f"{self.grid}-token grid) exceeds spatial.sigma_max "
                              f"({self.spatial.sigma_max} of the image)")
