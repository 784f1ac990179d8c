"""In-memory video sets for training and evaluation, read from ``ha_sim_bridge.dataset``.

Shapes (E episodes, T frames, H x W pixels, O objects):
    images        [E, T, H, W, 3] uint8
    actions       [E, T-1, 6]     float32
    segmentation  [E, T, H, W]    int8 (-1 background)
    moved         [E, T-1]        int8 (-1 none)
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["VideoSet", "dataset_env", "load_videos"]

TRAIN_KEYS = ("images", "actions")
EVAL_KEYS = ("images", "actions", "segmentation", "moved")


@dataclass
class VideoSet:
    """Arrays of one dataset split plus where it came from."""

    arrays: dict[str, np.ndarray]
    num_objects: int
    source: str

    def __len__(self) -> int:
        return len(self.arrays["images"])

    @property
    def image_size(self) -> int:
        return int(self.arrays["images"].shape[2])

    def batch(self, index: np.ndarray) -> dict[str, np.ndarray]:
        return {k: v[index] for k, v in self.arrays.items()}

    def subset(self, start: int, stop: int | None = None) -> "VideoSet":
        return VideoSet({k: v[start:stop] for k, v in self.arrays.items()}, self.num_objects,
                        f"{self.source}[{start}:{'' if stop is None else stop}]")


def load_videos(path: str | os.PathLike, keys=TRAIN_KEYS, start: int = 0,
                stop: int | None = None) -> VideoSet:
    """Load episodes [start, stop) of an ``ha data generate`` directory into memory.

    Raises ``ha_sim_bridge.dataset.DatasetError`` (a ValueError) for a missing or corrupt set.
    """
    from ha_sim_bridge.dataset import OfflineDataset

    ds = OfflineDataset(Path(path))
    arrays = ds.load(keys, start, stop)
    return VideoSet(arrays, int(ds.meta["num_objects"]), str(path))


def dataset_env(path: str | os.PathLike) -> str | None:
    """The env an ``ha data generate`` directory was generated on (its meta.json's ``env``).

    Raises ``ha_sim_bridge.dataset.DatasetError`` (a ValueError) for a missing or corrupt set.
    """
    from ha_sim_bridge.dataset import OfflineDataset

    env = OfflineDataset(Path(path)).meta.get("env")
    return None if env is None else str(env)
