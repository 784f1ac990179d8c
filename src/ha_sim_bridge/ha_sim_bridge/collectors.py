"""The dataset collectors: how each transition of an offline dataset episode is chosen.

``"random"`` moves a random object to a random free place (``env.random_move_action()``);
``"demonstration"`` (tabletop-rearrange, the paper fork's ``collect_robogym_data.py``) moves
object t straight to its goal at transition t (``env.demonstration_action(t)``). Every
transition must move an object; one that does not is an error, not a silent no-op frame.
"""
from __future__ import annotations

import numpy as np

from ha_msgs_py.errors import OperationError

__all__ = ["collect_action", "record_episode"]


def collect_action(env, collector: str, t: int) -> np.ndarray:
    """The action of transition ``t`` of a dataset episode."""
    if collector == "demonstration":
        return env.demonstration_action(t)
    return env.random_move_action()


def record_episode(env, seed: int, length: int, collector: str = "random") -> dict:
    """One dataset episode: reset with ``seed``, then ``length - 1`` moves of ``collector``;
    the arrays of the layout in :mod:`.dataset`, without the episode axis."""
    obs, info = env.reset(seed=seed)
    frames = {k: [] for k in ("images", "segmentation", "positions", "heights")}

    def snap(obs, info):
        frames["images"].append(obs["image"])
        frames["segmentation"].append(info["segmentation"].astype(np.int8))
        frames["positions"].append(info["positions"])
        frames["heights"].append(info["heights"].astype(np.int8))

    snap(obs, info)
    actions, moved = [], []
    for _ in range(length - 1):
        before = info["positions"]
        action = collect_action(env, collector, len(actions))
        obs, _, _, _, info = env.step(action)
        if info["action_status"] != "moved":
            raise OperationError(f"the {collector} collector did not move an object "
                                 f"({info['action_status']})")
        changed = np.flatnonzero(np.any(np.abs(info["positions"] - before) > 1e-6, axis=1))
        actions.append(action.astype(np.float32))
        moved.append(int(changed[0]) if len(changed) else -1)
        snap(obs, info)
    ep = {k: np.stack(v) for k, v in frames.items()}
    ep["actions"] = np.stack(actions)
    ep["moved"] = np.asarray(moved, np.int8)
    ep["colors"] = info["colors"].astype(np.float32)
    ep["mesh_ids"] = info["mesh_ids"].astype(np.int16)
    return ep
