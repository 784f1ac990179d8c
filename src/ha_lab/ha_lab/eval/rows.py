"""The one schema of an evaluation row: the fields every row has, what makes two rows the same
measurement, and what sets a row apart beyond its method and entities (for labels and tables).

:mod:`ha_lab.eval.harness` writes the rows; :mod:`.report`, :mod:`.plots` and
:mod:`ha_lab.reports.comparison` read them through this module.
"""
from __future__ import annotations

import json

from ha_msgs_py.envs import HORIZON_FACTOR

__all__ = ["ROW_KEYS", "IDENTITY", "PROVENANCE", "row_key", "measurement", "merge_rows",
           "row_extras", "method_label", "newly_differs"]

#: the fields every row has (the harness adds more)
ROW_KEYS = ("env", "method", "entities", "setting", "objects", "mean", "se", "episodes", "seeds",
            "horizon", "wall_s")
#: the fields that make two rows the same measurement
IDENTITY = ("env", "method", "entities", "setting", "objects", "preset", "variant", "horizon",
            "action_noise", "sweep", "value")


#: the fields that say how and where a row was measured, not what: they may differ between two
#: runs of one measurement (on other executors, worker counts, machines or commits)
PROVENANCE = ("wall_s", "workers", "executor", "episode_cpu_s", "git_commit", "git_dirty",
              "command")


def measurement(row: dict) -> dict:
    """A row without its :data:`PROVENANCE` fields: equal for every run of one measurement."""
    return {k: v for k, v in row.items() if k not in PROVENANCE}


def row_key(row: dict) -> tuple:
    """What makes two rows the same measurement (a rerun replaces it when appending)."""
    return tuple(json.dumps(row.get(k), sort_keys=True) for k in IDENTITY)


def merge_rows(old: list[dict], new: list[dict]) -> list[dict]:
    keep = {row_key(r): r for r in old}
    keep.update({row_key(r): r for r in new})
    return list(keep.values())


def newly_differs(row: dict) -> bool:
    """Whether a row's ``newly_satisfied`` tells more than its fractional success at the tables'
    two decimals (block-stack, where a constraint can hold at reset and be broken; a random move
    that knocks a rearranged object off its goal 1 time in 1,000 does not show); rows without the
    field never do."""
    return "newly_satisfied" in row and f"{row['newly_satisfied']:.2f}" != f"{row['mean']:.2f}"


def row_extras(row: dict) -> dict:
    """What sets a row apart beyond its method and entities, only where not the default: a control
    ``preset`` other than the paper's, the harness's ``variant``, ``action_noise``, a ``horizon``
    other than 2x."""
    horizon = row.get("horizon", HORIZON_FACTOR)
    extras = {"preset": None if row.get("preset") in (None, "paper") else row["preset"],
              "variant": row.get("variant") or None,
              "action_noise": row.get("action_noise") or None,
              "horizon": None if horizon == HORIZON_FACTOR else horizon}
    return {k: v for k, v in extras.items() if v is not None}


def method_label(row: dict) -> str:
    """A row's curve name: method, entities, preset and setting where they vary."""
    extras = row_extras(row)
    label = f"{row['method']} ({row['entities']})"
    if "preset" in extras:
        label += f" [{extras['preset']}]"
    if "variant" in extras:
        label += f" {{{extras['variant']}}}"
    if "action_noise" in extras:
        label += f" noise={extras['action_noise']}"
    if "horizon" in extras:
        label += f" horizon={extras['horizon']}x"
    return label
