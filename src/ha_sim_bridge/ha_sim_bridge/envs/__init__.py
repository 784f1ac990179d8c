"""HA's three simulated rearrangement environments, registered with Gymnasium.

=================== ============================ =======================================
CLI name            Gymnasium id                 class
=================== ============================ =======================================
block-rearrange     HA/BlockRearrange-v0         envs.block_rearrange.BlockRearrangeEnv
block-stack         HA/BlockStack-v0             envs.block_stack.BlockStackEnv
tabletop-rearrange  HA/TabletopRearrange-v0      envs.tabletop.TabletopRearrangeEnv
=================== ============================ =======================================

``make_env("block-rearrange", num_objects=5)`` accepts either name.
"""
from __future__ import annotations

import importlib

import gymnasium as gym

from ha_msgs_py.errors import UsageError

from .base import ACTION_STATUSES, InvalidActionError, RearrangeEnv, Task, fractional_success

__all__ = ["ENV_IDS", "ACTION_STATUSES", "InvalidActionError", "RearrangeEnv", "Task",
           "fractional_success", "make_env", "env_id", "oracle_state"]

ENV_IDS = {
    "block-rearrange": "HA/BlockRearrange-v0",
    "block-stack": "HA/BlockStack-v0",
    "tabletop-rearrange": "HA/TabletopRearrange-v0",
}
_ENTRY_POINTS = {
    "HA/BlockRearrange-v0": "ha_sim_bridge.envs.block_rearrange:BlockRearrangeEnv",
    "HA/BlockStack-v0": "ha_sim_bridge.envs.block_stack:BlockStackEnv",
    "HA/TabletopRearrange-v0": "ha_sim_bridge.envs.tabletop:TabletopRearrangeEnv",
}
for _id, _ep in _ENTRY_POINTS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_ep, disable_env_checker=True)


def env_id(name: str) -> str:
    """Map a CLI name (``block-rearrange``) or a Gymnasium id to the Gymnasium id."""
    if name in ENV_IDS:
        return ENV_IDS[name]
    if name in _ENTRY_POINTS:
        return name
    raise UsageError(f"unknown env {name!r}; choose one of {', '.join(ENV_IDS)}")


def oracle_state(name: str) -> str:
    """The layout of an env's oracle state s (its class's ``oracle_state``), without building it."""
    module, cls = gym.registry[env_id(name)].entry_point.split(":")
    return getattr(importlib.import_module(module), cls).oracle_state


def make_env(name: str, **kwargs) -> RearrangeEnv:
    """Build an env by CLI name or id and return the unwrapped instance (no wrappers)."""
    return gym.make(env_id(name), **kwargs).unwrapped
