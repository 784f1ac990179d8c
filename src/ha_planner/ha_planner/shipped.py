"""Where the transition graphs shipped with ha_planner live (``data/graphs/<env>-<entities>/``)."""
from __future__ import annotations

from pathlib import Path

__all__ = ["GRAPH_ROOT", "default_graph_dir"]

GRAPH_ROOT = Path(__file__).resolve().parent / "data" / "graphs"


def default_graph_dir(env: str, entities: str) -> Path:
    """The graph shipped for an env and entity kind: ``data/graphs/<env>-<entities>/``."""
    return GRAPH_ROOT / f"{env}-{entities}"
