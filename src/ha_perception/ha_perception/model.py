"""dSLATE's two models and the one place that picks between them (§2.1, Eq. 1).

* :class:`.slate.model.Slate`, the ``paper`` preset: SLATE as in Table 5 (dVAE tokens, Gaussian
  initial slots, an autoregressive transformer decoder) under the transformer dynamics.
* :class:`.spatial.model.SpatialSlots`, the ``cpu`` preset (the shipped checkpoints): slots
  seeded at foreground blobs, each with a position, and a slot-relative pixel decoder.

Both are a :class:`.core.slot_filter.SlotFilter` (the filter of Eq. 1, ``encode``, ``losses``),
each described by its own typed config.
"""
from __future__ import annotations

from .core.config import ConfigError, ModelConfig
from .core.slot_filter import SlotFilter
from .slate.config import SlateConfig
from .slate.model import Slate
from .spatial.config import SpatialSlotsConfig
from .spatial.model import SpatialSlots

__all__ = ["MODELS", "build_model"]

#: the model of each config type
MODELS = {SlateConfig: Slate, SpatialSlotsConfig: SpatialSlots}


def build_model(cfg: ModelConfig) -> SlotFilter:
    """The model ``cfg`` describes: :class:`Slate` for a :class:`SlateConfig`,
    :class:`SpatialSlots` for a :class:`SpatialSlotsConfig`; ConfigError for another type."""
    model = MODELS.get(type(cfg))
    if model is None:
        raise ConfigError(f"no model is described by a {type(cfg).__name__}; give a "
                          f"{' or a '.join(c.__name__ for c in MODELS)}")
    return model(cfg)
