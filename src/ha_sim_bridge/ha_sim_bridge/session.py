"""The sim bridge's episode bookkeeping, free of ROS (the node in ``node.py`` is a thin adapter).

A :class:`SimSession` owns one env and the running episode:

* ``reset`` samples a new task (the first reset of a session, and the first after a change of
  world or seed, uses ``seed``; later ones go on with the env's own generator, so a session's
  task sequence is reproducible);
* ``execute`` runs one pick-and-place action after checking it: the episode must still run, the
  action must be stamped with the newest observation (never act on a stale observation), be 6
  finite numbers, and both pick w and place w + Δw must lie in the workspace. A refused action
  raises :class:`ActionRejected` and changes nothing (it does not count as a step);
* ``adopt_goal`` lets a goal image submitted from outside drive the episode: the scene stays,
  the episode restarts at step 0 with horizon ceil(horizon_factor * objects), and since the
  sim cannot tell which of its objects the picture constrains, the status then carries no
  constraint bookkeeping (``num_constraints``, ``satisfied``, ``fractional_success`` are None)
  and the episode ends only by its horizon.

Stamps (integer nanoseconds) come from the caller's clock: they name the observation and the goal.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ha_msgs_py.errors import UsageError

from .envs import InvalidActionError, make_env
from .node_params import SimBridgeConfig

__all__ = ["ActionRejected", "SimSession"]


class ActionRejected(ValueError):
    """An action the sim bridge refuses to execute; the message says why."""


class SimSession:
    """One env and its running episode (see the module docstring)."""

    def __init__(self, config: SimBridgeConfig) -> None:
        self.config = config
        self._pending: SimBridgeConfig | None = None
        self._env = None
        self._next_env = None  # built for the pending config's world, for the next reset
        self._seeded = False
        self.episode = -1
        self.goal_source = "task"
        self.observation_stamp = 0
        self.goal_stamp = 0
        self._obs: dict = {}
        self.info: dict = {}
        self._terminated = self._truncated = False
        self._step = 0
        self._horizon = 1
        self.last_status = "reset"

    # ---- configuration -----------------------------------------------------------------------
    def reconfigure(self, config: SimBridgeConfig) -> None:
        """Use ``config`` from the next reset on (a running episode keeps its world).

        A config whose world (env, objects, setting, image size, horizon factor) differs from the
        running one has its env built now, so that a config the env refuses (e.g. more objects
        than it holds) raises here, a one-line ValueError, and changes nothing; the built env
        waits for the next reset.
        """
        if self._env is not None and config.world() == self.config.world():
            env = None  # the running env serves
        elif self._next_env is not None and config.world() == self._pending.world():
            env = self._next_env  # built already
        else:
            env = self._make(config)  # raises: nothing changes
        if self._next_env is not None and self._next_env is not env:
            self._next_env.close()
        self._next_env, self._pending = env, config

    @staticmethod
    def _make(c: SimBridgeConfig):
        return make_env(c.env, num_objects=c.objects, setting=c.setting, image_size=c.image_side,
                        horizon_factor=c.horizon_factor)

    # ---- episode -------------------------------------------------------------------------------
    def reset(self, clock: Callable[[], int]) -> None:
        """Start a new task; raises ValueError when the env cannot be built with the config.

        ``clock()`` stamps the goal and then the observation, once both images exist.
        """
        if self._pending is not None:
            new, self._pending = self._pending, None
            built, self._next_env = self._next_env, None
            if built is not None:
                if self._env is not None:
                    self._env.close()
                self._env = built
                # a new world's env starts at the seed too: unseeded, its first task came from
                # fresh OS entropy, a different one each run (issue 40, a loaded suite run)
                self._seeded = False
            if new.seed != self.config.seed:
                self._seeded = False
            self.config = new
        if self._env is None:
            self._env = self._make(self.config)
        self._obs, self.info = self._env.reset(seed=None if self._seeded else self.config.seed)
        self._seeded = True
        self.episode += 1
        self.goal_source, self.last_status = "task", "reset"
        self._step, self._horizon = 0, int(self.info["horizon"])
        self._terminated, self._truncated = bool(self.info["is_success"]), False
        self.goal_stamp = int(clock())
        self.observation_stamp = int(clock())

    def adopt_goal(self, goal_stamp: int, observation_stamp: int, goal_image: np.ndarray) -> None:
        """An external goal image drives a new episode on the current scene (module doc)."""
        if self._env is None:
            raise UsageError("no scene yet: reset first")
        if self.config.entities == "oracle":
            raise UsageError("oracle entities need the task's ground truth; an external goal has "
                             "none")
        self.episode += 1
        self.goal_source, self.last_status = "external", "reset"
        self._obs = {"image": self._obs["image"], "goal": np.array(goal_image, np.uint8)}
        self._step = 0
        self._horizon = max(1, math.ceil(self.config.horizon_factor * self.config.objects))
        self._terminated = self._truncated = False
        self.goal_stamp, self.observation_stamp = int(goal_stamp), int(observation_stamp)

    def check(self, action: np.ndarray, action_stamp: int) -> np.ndarray:
        """Validate an action against the running episode; raise ActionRejected (module doc)."""
        if self._env is None:
            raise ActionRejected("no episode: reset first")
        if self.done:
            raise ActionRejected(f"episode {self.episode} is over; reset for a new task")
        if int(action_stamp) != self.observation_stamp:
            raise ActionRejected(
                f"stale action: chosen for observation {action_stamp}, newest is "
                f"{self.observation_stamp}"
            )
        try:
            a = self._env.check_action(action)
        except InvalidActionError as exc:
            raise ActionRejected(str(exc)) from None
        for name, point in (("pick", a[:3]), ("place", a[:3] + a[3:])):
            if not self._env.in_workspace(point):
                raise ActionRejected(
                    f"{name} {np.round(point, 4).tolist()} is off the workspace "
                    f"{self.info['workspace_low'].tolist()}"
                    f"..{self.info['workspace_high'].tolist()}"
                )
        return a.astype(np.float32)

    def execute(self, action: np.ndarray, action_stamp: int, clock: Callable[[], int]) -> str:
        """Check and run one action; returns the env's action status (e.g. "moved").

        ``clock()`` stamps the new observation once its image exists.
        """
        a = self.check(action, action_stamp)
        goal = self._obs["goal"]
        self._obs, _, terminated, _, self.info = self._env.step(a)
        self._obs["goal"] = goal  # an adopted external goal stays the episode's goal
        self._step += 1
        self.last_status = str(self.info["action_status"])
        self._terminated = bool(terminated) and self.goal_source == "task"
        self._truncated = not self._terminated and self._step >= self._horizon
        self.observation_stamp = int(clock())
        return self.last_status

    def reject(self, reason: str) -> None:
        """Record a refused action for the status (the episode itself is unchanged)."""
        self.last_status = f"rejected: {reason}"

    # ---- views ---------------------------------------------------------------------------------
    @property
    def env(self):
        """The env of the running episode (None before the first reset)."""
        return self._env

    @property
    def next_env(self):
        """The env built for the next reset's new world (None: the running one goes on)."""
        return self._next_env

    @property
    def done(self) -> bool:
        return self._terminated or self._truncated

    @property
    def image(self) -> np.ndarray:
        return self._obs["image"]

    @property
    def goal_image(self) -> np.ndarray:
        return self._obs["goal"]

    def status_fields(self) -> dict:
        """Keyword arguments of ha_msgs_py.codecs.EpisodeStatus for the running episode."""
        out = dict(env=self.config.env, episode=self.episode, step=self._step,
                   horizon=self._horizon,
                   goal_source=self.goal_source, observation_stamp_ns=self.observation_stamp,
                   goal_stamp_ns=self.goal_stamp, action_status=self.last_status,
                   terminated=self._terminated, truncated=self._truncated,
                   objects=len(self.info["colors"]), image_size=self.config.image_side)
        if self.goal_source == "task":
            out.update(num_constraints=int(self.info["num_constraints"]),
                       satisfied=tuple(int(i) for i in np.flatnonzero(self.info["satisfied"])),
                       fractional_success=float(self.info["fractional_success"]))
        return out

    def close(self) -> None:
        for env in (self._env, self._next_env):
            if env is not None:
                env.close()
        self._env = self._next_env = None
