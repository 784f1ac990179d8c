"""The words HA's configs, flags and ROS parameters choose from, each declared once here, beside
the env registry's ``ENV_NAMES`` (:mod:`ha_msgs_py.envs`). Plain Python.

The first word of each is the default (the paper's choice, where the paper makes one), but for
the nodes' ``entities``: a node runs on ``dslate`` unless told otherwise (``ha eval``, ``ha graph
build`` and the stack runner take ``oracle``).
"""
from __future__ import annotations

__all__ = ["ENTITY_SOURCES", "SETTINGS", "PRESETS", "SAMPLES", "EDGE_ACTIONS", "FALLBACKS"]

#: who makes the slot states: ``oracle`` (ground truth from the simulator) or ``dslate`` (learned
#: perception, ha_perception)
ENTITY_SOURCES: tuple[str, ...] = ("oracle", "dslate")
#: which objects a task constrains: ``complete`` every one, ``partial`` a random subset (the goal
#: image shows only those)
SETTINGS: tuple[str, ...] = ("complete", "partial")
#: Alg. 2's choices (``ha_planner.control.ControlConfig.for_env``): ``paper`` as published,
#: ``extended`` with this project's filters, edge actions and fallback
PRESETS: tuple[str, ...] = ("paper", "extended")
#: select-constraint sampling: ``categorical`` over state distances (paper), ``argmax`` (the
#: alternative Appx. B.3 discusses)
SAMPLES: tuple[str, ...] = ("categorical", "argmax")
#: an edge's action: ``last`` (paper: the overwritten a_t), ``mean`` of its transitions,
#: ``factored`` (node i's pick, node j's place), ``regressed`` (factored, with per-node maps)
EDGE_ACTIONS: tuple[str, ...] = ("last", "mean", "factored", "regressed")
#: when no transition is possible: a ``random`` action (paper), ``shortest_path``, ``make_room``
FALLBACKS: tuple[str, ...] = ("random", "shortest_path", "make_room")
