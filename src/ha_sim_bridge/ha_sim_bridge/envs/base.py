"""The shared shape of HA's rearrangement environments (paper Appendix D).

Every env here is a pick-and-place world seen by one camera:

* **Observation** ``{"image": uint8[H, W, 3], "goal": uint8[H, W, 3]}``: the current view and
  the goal view. The goal image shows the constrained objects at their goal states (in the
  *partial* setting the unconstrained ones are absent from it).
* **Action** ``(w, Δw)`` in R^6: pick the object within ``pick_threshold`` of the point
  ``w = (x, y, z)``, place it at ``w + Δw``. What "place" means (snap to a cell, fall onto a
  stack, continuous placement) is each env's rule; so is ``goal_threshold``, how near its goal
  an object's centre must be to count as there.
* **info** is the ground truth: object identities (``colors``, ``mesh_ids``), states
  (``positions``, ``heights``), the per-pixel ``segmentation`` (-1 background, else the object
  index), the goal (``goal_positions``, ``goal_heights``, ``goal_segmentation``, ``constrained``),
  the constraint bookkeeping, the last action's result (``action_status``), ``oracle_state``.
* **Metric**: fractional success = (satisfied now − satisfied at reset) / (unsatisfied at reset),
  1.0 when none was (paper §4); below 0 when actions break constraints that held at reset.
  ``newly_satisfied``, the share of the constraints unsatisfied at reset that hold now, cannot be;
  the tables report it beside.
* **Episode end**: ``terminated`` when every constraint holds, ``truncated`` once
  ``horizon = ceil(horizon_factor * min_steps)`` steps have been taken.
* **Bad actions**: a wrong shape, a non-finite value or one beyond :data:`MAX_ACTION_METRES`
  raises :class:`InvalidActionError` before anything changes. A finite action that picks nothing,
  or places off the workspace or onto an occupied place, is a no-op that still counts as a step;
  ``info["action_status"]`` says which (see :data:`ACTION_STATUSES`).

Subclasses implement the world: ``_build_world``, ``_sample_task``, ``_apply``,
``_render``, ``random_move_action`` and ``oracle_action``.
"""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ha_msgs_py.envs import HORIZON_FACTOR, check_image_size
from ha_msgs_py.errors import UsageError
from ha_msgs_py.vocabulary import SETTINGS

from .task import ACTION_STATUSES, InvalidActionError, Task, fractional_success, newly_satisfied

__all__ = ["EDGE_TOLERANCE", "MAX_ACTION_METRES", "RearrangeEnv"]

#: |action| beyond this many metres is refused like NaN: no workspace is that large, and w + Δw
#: of such values overflows
MAX_ACTION_METRES = 1e6
#: m a point may lie past a workspace edge: float32 actions round 0.2 m by 1.5e-8
EDGE_TOLERANCE = 1e-6


class RearrangeEnv(gym.Env):
    """Base class; see the module docstring for the contract every env keeps."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    #: workspace bounds of w (and of w + Δw) in metres, set by subclasses: [3] each
    workspace_low: np.ndarray
    workspace_high: np.ndarray
    #: pick tolerance in metres: how far w may be from an object's centre
    pick_threshold: float
    #: goal tolerance in metres: how far an object's centre may be from its goal and count as there
    goal_threshold: float
    #: layout of the oracle's s (``oracle.STATE_LAYOUTS``): x-y, the paper's rearrange states are
    #: locations
    oracle_state: str

    def __init__(self, num_objects: int = 4, setting: str = "complete", image_size: int = 64,
                 horizon_factor: float = HORIZON_FACTOR, render_mode: str | None = None) -> None:
        if setting not in SETTINGS:
            raise UsageError(f"setting must be {' or '.join(map(repr, SETTINGS))}, got "
                             f"{setting!r}")
        if num_objects < 1:
            raise UsageError(f"num_objects must be >= 1, got {num_objects}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise UsageError(f"unsupported render_mode {render_mode!r}")
        if not (horizon_factor > 0 and math.isfinite(horizon_factor)):  # NaN too
            raise UsageError(f"horizon_factor must be a finite number > 0, got {horizon_factor}")
        check_image_size(image_size)  # the rule the nodes' image_size shares (ha_msgs_py.envs)
        self.num_objects = int(num_objects)
        self.setting = setting
        self.image_size = int(image_size)
        self.horizon_factor = float(horizon_factor)
        self.render_mode = render_mode

        img = spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8)
        self.observation_space = spaces.Dict({"image": img, "goal": img})
        span = (self.workspace_high - self.workspace_low).astype(np.float32)
        self.action_space = spaces.Box(
            low=np.concatenate([self.workspace_low, -span]).astype(np.float32),
            high=np.concatenate([self.workspace_high, span]).astype(np.float32),
            dtype=np.float32,
        )
        self.task: Task | None = None
        self._build_world()

    # ---- to implement --------------------------------------------------------------------
    def _build_world(self) -> None:
        """Create the simulator and the object bodies (called once, in __init__)."""
        raise NotImplementedError

    def _sample_task(self) -> Task:
        """Draw a task with ``self.np_random``; positions/heights are the initial state."""
        raise NotImplementedError

    def _apply(self, pick: np.ndarray, place: np.ndarray) -> str:
        """Execute pick at ``pick`` [3] and place at ``place`` [3]; return an ACTION_STATUSES
        entry.

        Must leave the state untouched unless it returns ``"moved"``.
        """
        raise NotImplementedError

    def _render(self, positions: np.ndarray, heights: np.ndarray, visible: np.ndarray):
        """Render the scene with objects at ``positions`` (hiding those not ``visible``).

        Returns ``(rgb uint8[H, W, 3], segmentation int16[H, W])`` with -1 for background.
        """
        raise NotImplementedError

    def random_move_action(self) -> np.ndarray:
        """An action that moves one random (pickable) object to a different valid place.

        Used to generate the offline dataset; draws only from ``self.np_random``.
        """
        raise NotImplementedError

    def oracle_action(self) -> np.ndarray:
        """A scripted action from ground truth that makes progress on the current task."""
        raise NotImplementedError

    def satisfied(self) -> np.ndarray:
        """[N] bool: which objects are at their goal (only meaningful where constrained)."""
        t = self.task
        close = np.linalg.norm(t.positions[:, :2] - t.goal_positions[:, :2], axis=1)
        return (close <= self.goal_threshold) & (t.heights == t.goal_heights)

    # ---- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.task = self._sample_task()
        self._steps = 0
        self._sat_start = int(self._constraint_hits())
        self._unsat_start = self.task.constrained & ~self.satisfied()
        t, visible = self.task, np.ones(self.num_objects, dtype=bool)
        self._goal_image, self._goal_segmentation = self._render(
            t.goal_positions, t.goal_heights, t.constrained)
        self._image, self._segmentation = self._render(t.positions, t.heights, visible)
        self._status = "reset"
        return self._obs(), self._info()

    def step(self, action):
        if self.task is None:
            raise RuntimeError("call reset() before step()")
        action = self.check_action(action)
        before = int(self._constraint_hits())
        status = self._apply(action[:3].astype(np.float64),
                             (action[:3] + action[3:]).astype(np.float64))
        if status not in ACTION_STATUSES:
            raise RuntimeError(f"env returned unknown action status {status!r}")
        self._status = status
        self._steps += 1
        if status == "moved":
            t, visible = self.task, np.ones(self.num_objects, dtype=bool)
            self._image, self._segmentation = self._render(t.positions, t.heights, visible)
        hits = int(self._constraint_hits())
        num_c = max(1, self.num_constraints)
        reward = float(hits - before) / num_c
        terminated = hits == self.num_constraints
        truncated = (not terminated) and self._steps >= self.horizon
        return self._obs(), reward, terminated, truncated, self._info()

    def render(self):
        return (self._image.copy() if self.render_mode == "rgb_array" and self.task is not None
                else None)

    # ---- helpers -------------------------------------------------------------------------
    def check_action(self, action) -> np.ndarray:
        """Validate an action's form; raise InvalidActionError, never touch the state."""
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InvalidActionError(f"action is not numeric: {exc}") from None
        if a.shape != (6,):
            raise InvalidActionError(f"action must have shape (6,) = (w, Δw), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InvalidActionError(f"action has non-finite values: {a.tolist()}")
        if np.any(np.abs(a) > MAX_ACTION_METRES):
            raise InvalidActionError(f"action has values beyond {MAX_ACTION_METRES:g} m: "
                                     f"{a.tolist()}")
        return a

    def in_workspace(self, point: np.ndarray, tol: float = EDGE_TOLERANCE) -> bool:
        return bool(np.all(point >= self.workspace_low - tol)
                    and np.all(point <= self.workspace_high + tol))

    def make_action(self, pick: np.ndarray, place: np.ndarray) -> np.ndarray:
        """(w, Δw) for picking at ``pick`` and placing at ``place``, as float32."""
        pick = np.asarray(pick, dtype=np.float64)
        return np.concatenate([pick,
                               np.asarray(place, dtype=np.float64) - pick]).astype(np.float32)

    @property
    def num_constraints(self) -> int:
        return int(self.task.constrained.sum())

    @property
    def horizon(self) -> int:
        return max(1, int(math.ceil(self.horizon_factor * max(1, self.task.min_steps))))

    def _constraint_hits(self) -> int:
        return int((self.satisfied() & self.task.constrained).sum())

    def fractional_success(self) -> float:
        return fractional_success(self._sat_start, self._constraint_hits(), self.num_constraints)

    def _obs(self) -> dict:
        return {"image": self._image.copy(), "goal": self._goal_image.copy()}

    def _info(self) -> dict:
        t = self.task
        sat = self.satisfied()
        return {
            "colors": t.colors.astype(np.float32).copy(),
            "mesh_ids": t.mesh_ids.astype(np.int64).copy(),
            "positions": t.positions.astype(np.float32).copy(),
            "heights": t.heights.astype(np.int64).copy(),
            "segmentation": self._segmentation.copy(),
            "goal_positions": t.goal_positions.astype(np.float32).copy(),
            "goal_heights": t.goal_heights.astype(np.int64).copy(),
            "goal_segmentation": self._goal_segmentation.copy(),
            "constrained": t.constrained.copy(),
            "satisfied": sat & t.constrained,
            "num_satisfied": int((sat & t.constrained).sum()),
            "num_constraints": self.num_constraints,
            "fractional_success": self.fractional_success(),
            "newly_satisfied": newly_satisfied(self._unsat_start, sat),
            "is_success": bool((sat | ~t.constrained).all()),
            "steps": self._steps,
            "horizon": self.horizon,
            "min_steps": int(t.min_steps),
            "action_status": self._status,
            "workspace_low": self.workspace_low.astype(np.float32).copy(),
            "workspace_high": self.workspace_high.astype(np.float32).copy(),
            "pick_threshold": float(self.pick_threshold),
            "goal_threshold": float(self.goal_threshold),
            "oracle_state": self.oracle_state,
        }

    def _choose_constrained(self, n: int) -> np.ndarray:
        """complete: all objects; partial: a random non-empty proper subset (all when n == 1)."""
        mask = np.ones(n, dtype=bool)
        if self.setting == "partial" and n > 1:
            k = int(self.np_random.integers(1, n))
            mask[:] = False
            mask[self.np_random.choice(n, size=k, replace=False)] = True
        return mask
