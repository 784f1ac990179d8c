"""Registers ``iql`` (pixel goal-conditioned implicit Q-learning, App. C Eq. 1-3) with the harness.

The model, training and checkpoints are in :mod:`.offline_rl`; ``ha eval --method iql`` loads
``ha_planner/data/baselines/<env>/iql/`` unless a checkpoint directory is given.
"""
from __future__ import annotations

from ..methods import MethodSpec, register_method
from .offline_rl import OfflineRLMethod


@register_method("iql")
def build_iql(spec: MethodSpec) -> OfflineRLMethod:
    return OfflineRLMethod(spec, "iql")
