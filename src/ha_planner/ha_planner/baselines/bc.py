"""Registers ``bc`` (pixel goal-conditioned behaviour cloning, App. C) with the harness.

The model, training and checkpoints are in :mod:`.offline_rl`; ``ha eval --method bc`` loads
``ha_planner/data/baselines/<env>/bc/`` unless a checkpoint directory is given.
"""
from __future__ import annotations

from ..methods import MethodSpec, register_method
from .offline_rl import OfflineRLMethod


@register_method("bc")
def build_bc(spec: MethodSpec) -> OfflineRLMethod:
    return OfflineRLMethod(spec, "bc")
