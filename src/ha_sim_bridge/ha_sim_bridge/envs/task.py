"""What a rearrangement task is and how it is scored, for every env (paper §3 and App. D).

A :class:`Task` is one sampled problem (objects, their states and goals, which are constrained);
fractional success and the newly-satisfied share score an episode of it; an action's outcome is
one of :data:`ACTION_STATUSES`, and an action that cannot be read at all raises
:class:`InvalidActionError`. :mod:`.base` holds the Gymnasium env built on them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ha_msgs_py.errors import HAError

__all__ = ["ACTION_STATUSES", "InvalidActionError", "Task", "fractional_success",
           "newly_satisfied"]

#: What ``info["action_status"]`` can say about the last action.
ACTION_STATUSES = (
    "reset",  # no action yet
    "moved",  # an object was picked and placed
    "missed",  # no (pickable) object within pick_threshold of w
    "out_of_workspace",  # w + Δw lies off the workspace
    "occupied",  # the place is taken by another object
    "unchanged",  # the place is where the object already is
)


class InvalidActionError(HAError, ValueError):
    """An action that cannot be interpreted at all (wrong shape, NaN, inf, or absurdly large)."""


def fractional_success(satisfied_start: int, satisfied_now: int, num_constraints: int) -> float:
    """(satisfied now − satisfied at the start) / (unsatisfied at the start) (paper §3)."""
    unsatisfied = num_constraints - satisfied_start
    if unsatisfied <= 0:
        return 1.0
    return float(satisfied_now - satisfied_start) / float(unsatisfied)


def newly_satisfied(unsatisfied_start: np.ndarray, satisfied_now: np.ndarray) -> float:
    """Share of the constraints unsatisfied at the start [N] bool that hold now [N]; 1.0 if
    none."""
    n = int(np.sum(unsatisfied_start))
    return 1.0 if n == 0 else float(np.sum(unsatisfied_start & satisfied_now)) / n


@dataclass
class Task:
    """One sampled rearrangement problem; arrays are indexed by object.

    ``positions`` [N, 3] are object centres in the table frame (metres); ``heights`` [N] are
    stack levels (0 on the table; always 0 in the rearrange envs).
    """

    colors: np.ndarray  # [N, 3] float in [0, 1]
    mesh_ids: np.ndarray  # [N] int
    positions: np.ndarray  # [N, 3]
    goal_positions: np.ndarray  # [N, 3]
    constrained: np.ndarray  # [N] bool
    heights: np.ndarray = field(default=None)  # [N] int
    goal_heights: np.ndarray = field(default=None)  # [N] int
    min_steps: int = 0  # the fewest actions that solve the task (or an upper bound, documented)

    def __post_init__(self) -> None:
        n = len(self.colors)
        if self.heights is None:
            self.heights = np.zeros(n, dtype=np.int64)
        if self.goal_heights is None:
            self.goal_heights = np.zeros(n, dtype=np.int64)
