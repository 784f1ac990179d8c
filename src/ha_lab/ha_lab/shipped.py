"""Where the baselines' trained checkpoints and MGS graphs shipped with ha_lab live.

Their evaluation reports are not shipped: they are results, under ``results/baselines/<env>/``.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["BASELINE_ROOT", "default_baseline_dir"]

BASELINE_ROOT = Path(__file__).resolve().parent / "data" / "baselines"


def default_baseline_dir(env: str, name: str) -> Path:
    """A baseline's shipped checkpoint or graph: ``data/baselines/<env>/<name>/`` (``bc``,
    ``mgs-oracle``...)."""
    return BASELINE_ROOT / env / name
