"""HA's three simulated rearrangement environments, registered with Gymnasium.

The names, Gymnasium ids and per-env constants are the registry's (:mod:`ha_msgs_py.envs`); this
package owns the classes:

============================= ===============================================
CLI name                      class
============================= ===============================================
block-rearrange               envs.block_rearrange.BlockRearrangeEnv
block-stack                   envs.block_stack.BlockStackEnv
tabletop-rearrange            envs.tabletop.TabletopRearrangeEnv
tabletop-rearrange-continuous envs.tabletop.TabletopRearrangeContinuousEnv
============================= ===============================================

``make_env("block-rearrange", num_objects=5)`` accepts either name. This package's face hands on
the task's names (``Task``, ``fractional_success``, ...) from :mod:`.task` on purpose: they are
what an env user needs beside ``make_env``.
"""
from __future__ import annotations

import gymnasium as gym

from ha_msgs_py.envs import ENVS, env_spec

from .base import RearrangeEnv
from .task import ACTION_STATUSES, InvalidActionError, Task, fractional_success

__all__ = ["ENTRY_POINTS", "ACTION_STATUSES", "InvalidActionError", "RearrangeEnv", "Task",
           "fractional_success", "make_env", "env_id"]

#: the class of each registered env (a test checks that every name of the registry has one)
ENTRY_POINTS = {
    "block-rearrange": "ha_sim_bridge.envs.block_rearrange:BlockRearrangeEnv",
    "block-stack": "ha_sim_bridge.envs.block_stack:BlockStackEnv",
    "tabletop-rearrange": "ha_sim_bridge.envs.tabletop:TabletopRearrangeEnv",
    "tabletop-rearrange-continuous": "ha_sim_bridge.envs.tabletop:TabletopRearrangeContinuousEnv",
}
for _name, _ep in ENTRY_POINTS.items():
    if ENVS[_name].gym_id not in gym.registry:
        gym.register(id=ENVS[_name].gym_id, entry_point=_ep, disable_env_checker=True)


def env_id(name: str) -> str:
    """Map a CLI name (``block-rearrange``) or a Gymnasium id to the Gymnasium id."""
    return env_spec(name).gym_id


def make_env(name: str, **kwargs) -> RearrangeEnv:
    """Build an env by CLI name or id and return the unwrapped instance (no wrappers)."""
    return gym.make(env_id(name), **kwargs).unwrapped
