"""Where the data shipped with ha_planner lives: the transition graphs and the baselines' checkpoints.

The planner node needs :func:`default_graph_dir` alone, so this module imports nothing of the
evaluation harness or the baselines.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["DATA_ROOT", "GRAPH_ROOT", "BASELINE_ROOT", "default_graph_dir", "default_baseline_dir"]

DATA_ROOT = Path(__file__).resolve().parent / "data"
GRAPH_ROOT = DATA_ROOT / "graphs"
BASELINE_ROOT = DATA_ROOT / "baselines"


def default_graph_dir(env: str, entities: str) -> Path:
    """The graph shipped for an env and entity kind: ``data/graphs/<env>-<entities>/``."""
    return GRAPH_ROOT / f"{env}-{entities}"


def default_baseline_dir(env: str, name: str) -> Path:
    """A baseline's shipped checkpoint or graph: ``data/baselines/<env>/<name>/`` (``bc``, ``mgs-oracle``...)."""
    return BASELINE_ROOT / env / name
