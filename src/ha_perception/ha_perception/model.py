"""dSLATE's two models and the one place that picks between them (§2.1, Eq. 1).

* :class:`.slate.Slate`, the ``paper`` preset: SLATE as in Table 5 (dVAE tokens, Gaussian
  initial slots, an autoregressive transformer decoder) under the transformer dynamics.
* :class:`.spatial_filter.SpatialSlots`, the ``cpu`` preset (the shipped checkpoints): slots
  seeded at foreground blobs, each with a position, and a slot-relative pixel decoder.

Both are a :class:`.slot_filter.SlotFilter` (the filter of Eq. 1, ``encode``, ``losses``);
the model config says which one it describes (``spatial.enabled``).
"""
from __future__ import annotations

from .config import ModelConfig
from .slate import Slate
from .slot_filter import SlotFilter
from .spatial_filter import SpatialSlots

__all__ = ["build_model"]


def build_model(cfg: ModelConfig) -> SlotFilter:
    """The model ``cfg`` describes: :class:`SpatialSlots` where ``cfg.spatial.enabled``, else
    :class:`Slate`."""
    return SpatialSlots(cfg) if cfg.spatial.enabled else Slate(cfg)
