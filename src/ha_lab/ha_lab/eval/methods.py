"""Methods under evaluation: a small protocol and the one method table, so baselines plug in by
name.

A **method** is built once per worker process from a picklable :class:`MethodSpec` (it may
load a graph or a checkpoint); it makes one **agent** per episode, which sees only what the
paper's agents see: ``act(obs, info) -> action [6]`` (``info`` carries the ground truth that
oracle entities need; pixel methods must ignore it).

:data:`METHODS` maps each name to its builder ``builder(spec) -> Method``, given as
``"module:function"`` and imported on first use (so spawned workers find every method without
any set-up, and torch loads only with the methods that need it), in the paper's row order.
``ha`` (Alg. 2) and ``rand`` (Appx. C: uniform ``action_space.sample()``) live here; the
baselines in :mod:`ha_lab.baselines`. :func:`register_method` adds a builder at run time::

    @register_method("mine")
    def build_mine(spec: MethodSpec) -> Method: ...
"""
from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Protocol

import numpy as np

from ha_msgs_py.envs import ENV_NAMES, env_spec
from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import check_fields, described
from ha_msgs_py.vocabulary import ENTITY_SOURCES
from ha_planner.shipped import default_graph_dir

__all__ = ["Agent", "Method", "MethodSpec", "METHODS", "METHOD_ORDER", "BASELINES",
           "SPEED_OPTIONS", "register_method", "get_method", "build_method", "available_methods"]

#: method name -> its builder (``"module:function"``, imported on first use, or a callable), in the
#: paper's row order
METHODS: dict[str, str | Callable] = {
    "ha": "ha_lab.eval.methods:build_ha",
    "rand": "ha_lab.eval.methods:build_rand",
    "mpc": "ha_lab.baselines.mpc:build_mpc",
    "mgs": "ha_lab.baselines.mgs:build_mgs",
    "iql": "ha_lab.baselines.offline_rl:build_iql",
    "bc": "ha_lab.baselines.offline_rl:build_bc",
}
#: the paper's row order (Tables 1-4)
METHOD_ORDER = tuple(METHODS)
#: the paper's five baselines (Appendix C)
BASELINES = tuple(m for m in METHOD_ORDER if m != "ha")
#: method options that change how fast a method runs, not what it does: a row's variant omits them
SPEED_OPTIONS = ("threads", "compile")


class Agent(Protocol):
    """One episode's controller."""

    def reset(self, obs: dict, info: dict) -> None: ...

    def act(self, obs: dict, info: dict) -> np.ndarray: ...


class Method(Protocol):
    """A method, loaded once per process; ``make_agent`` is called once per episode."""

    def make_agent(self, env, seed: int) -> Agent: ...


@dataclass(frozen=True)
class MethodSpec:
    """What any worker needs to rebuild a method (plain, picklable values only); ``ha eval``'s
    flags of the same names derive from the fields (``name`` is ``--method``, ``options``
    ``--option`` and the control flags)."""

    name: str = described(MISSING, "the method (a registered name)")
    env: str = described(MISSING, "the env to evaluate on", choices=ENV_NAMES)
    entities: str = described(ENTITY_SOURCES[0], "where the planner's entities come from",
                              choices=ENTITY_SOURCES)
    num_slots: int | None = described(
        None, "slots K (default: objects + 1 / training K)", range=(1, 128))
    graph: str | None = described(
        None, "ha/mgs: graph directory (default: the shipped one for env/entities)")
    checkpoint: str | None = described(None, "dSLATE / learned-baseline checkpoint")
    options: dict = described(
        MISSING, 'method options; ha: {"preset": "paper"|"extended", "control": {...}}',
        default_factory=dict)
    device: str = described(
        "auto", "dSLATE entities and MPC's dynamics: auto (CUDA when there is one) | cpu | cuda "
                "| cuda:N")

    def __post_init__(self) -> None:
        env_spec(self.env)  # an unknown env is named as such (not as a graph to build for it)
        check_fields(self)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def register_method(name: str) -> Callable:
    """Decorator: add ``builder(spec) -> Method`` to :data:`METHODS` under ``name``."""
    def deco(builder: Callable[[MethodSpec], Method]) -> Callable[[MethodSpec], Method]:
        METHODS[name] = builder
        return builder
    return deco


def get_method(name: str) -> Callable[[MethodSpec], Method]:
    """The builder of ``name`` (imported on first use)."""
    if name not in METHODS:
        raise UsageError(f"unknown method {name!r}; available: {', '.join(available_methods())}")
    builder = METHODS[name]
    if isinstance(builder, str):
        module, attr = builder.split(":")
        builder = getattr(importlib.import_module(module), attr)
    return builder


def available_methods() -> list[str]:
    return sorted(METHODS)


def build_method(spec: MethodSpec) -> Method:
    return get_method(spec.name)(spec)


# ---- rand (Appx. C) ---------------------------------------------------------------------
class RandomAgent:
    """Uniform ``action_space.sample()``, seeded per episode."""

    def __init__(self, env, seed: int) -> None:
        self.space = env.action_space
        self.space.seed(int(seed))

    def reset(self, obs: dict, info: dict) -> None:
        pass

    def act(self, obs: dict, info: dict) -> np.ndarray:
        return self.space.sample()


class RandomMethod:
    def make_agent(self, env, seed: int) -> Agent:
        return RandomAgent(env, seed)


def build_rand(spec: MethodSpec) -> Method:
    return RandomMethod()


# ---- ha (Alg. 2) ------------------------------------------------------------------------
class HAAgent:
    """Entities from the source, then :class:`ha_planner.control.HAPolicy`; the random fallback
    draws from the env's action space seeded per episode. ``last`` keeps the last Decision."""

    def __init__(self, policy, source, env, seed: int) -> None:
        self.policy, self.source = policy, source
        env.action_space.seed(int(seed))
        self.policy.random_action = env.action_space.sample
        self.last = None

    def reset(self, obs: dict, info: dict) -> None:
        self.source.reset()

    def act(self, obs: dict, info: dict) -> np.ndarray:
        current, goal = self.source(obs, info)
        action, self.last = self.policy.act(current, goal)
        return action


class HAMethod:
    """The graph, the control config and the entity source, loaded once per process."""

    def __init__(self, spec: MethodSpec) -> None:
        from ha_planner.control import ControlConfig
        from ha_planner.graph_files import load_graph

        from .entity_sources import CheckedSource, make_entity_source

        path = spec.graph if spec.graph is not None else default_graph_dir(spec.env, spec.entities)
        if not Path(path).exists():
            raise UsageError(f"no graph at {path}; build one with `ha graph build --env "
                             f"{spec.env} "
                             f"--entities {spec.entities} ...` or pass --graph")
        self.graph = load_graph(path, spec.env)
        self.env, self.path, self._checked = spec.env, path, False
        self.control = ControlConfig.for_env(spec.env, spec.options.get("preset", "paper"),
                                             spec.entities,
                                             **dict(spec.options.get("control", {})))
        # the planner node's gate: a graph of other entities at once (before dSLATE loads), then
        # the source's slot states (other weights or widths)
        CheckedSource.check_graph(self.graph, spec.entities, str(path))
        source = make_entity_source(spec.entities, spec.env, spec.num_slots, spec.checkpoint,
                                    device=spec.device)
        self.source = CheckedSource(source, self.graph, spec.entities, str(path))

    def make_agent(self, env, seed: int) -> Agent:
        from ha_planner.control import HAPolicy
        from ha_planner.graph import check_for_env

        if not self._checked:  # against the env's own workspace, once
            check_for_env(self.graph, self.env, env.workspace_low, env.workspace_high,
                          source=str(self.path))
            self._checked = True
        return HAAgent(HAPolicy(self.graph, self.control, seed=seed), self.source, env, seed)


def build_ha(spec: MethodSpec) -> Method:
    return HAMethod(spec)
