"""The LeRobotDataset v3.0 layout as HA writes and reads it (:mod:`.lerobot_export`,
:mod:`.lerobot_import`), with pyarrow alone (no ``lerobot`` package).

A folder of::

    meta/info.json                         codebase_version "v3.0", fps, features, counts, paths
    meta/stats.json                        per feature: min, max, mean, std, count, q01..q99
    meta/tasks.parquet                     the task strings (the index) and their task_index
    meta/episodes/chunk-000/file-000.parquet   per episode: length, tasks, where its rows are
    meta/ha_dataset.json                   HA's meta.json as it was (an import restores it)
    data/chunk-CCC/file-FFF.parquet        the frames, one row each: HA's shard i is file i

One row per frame, T per episode. ``observation.image`` is an ``image`` feature: PNG bytes
(lossless: dSLATE trains on exact pixels) in the struct {bytes, path} that Hugging Face
``datasets`` reads as an Image. ``action`` is HA's (w, Δw): the pick point and the place offset
in the table frame, metres, named by :data:`ACTION_NAMES` (a dataset whose action has other
names means something else and is refused by name); frame t holds the action taken at frame t,
the last frame of an episode zeros. The ground truth of a generated dataset travels as
``observation.segmentation`` / ``positions`` / ``heights`` / ``colors`` / ``mesh_ids`` and
``moved`` (a frame's colours and mesh ids repeat the episode's).
"""
from __future__ import annotations

import numpy as np

__all__ = ["ACTION_NAMES", "CODEBASE_VERSION", "IMAGE", "TRUTH", "data_path", "features",
           "stats"]

CODEBASE_VERSION = "v3.0"
#: HA's action (w, Δw), element by element
ACTION_NAMES = ["pick_x", "pick_y", "pick_z", "place_dx", "place_dy", "place_dz"]
IMAGE = "observation.image"
#: HA's ground-truth arrays -> their features (frame-wise)
TRUTH = {"segmentation": "observation.segmentation", "positions": "observation.positions",
         "heights": "observation.heights", "colors": "observation.colors",
         "mesh_ids": "observation.mesh_ids", "moved": "moved"}
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
#: the columns every LeRobot frame has, besides its features
INDEX_FEATURES = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64",
                  "index": "int64", "task_index": "int64"}
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)


def data_path(file: int) -> str:
    """The data file that holds HA shard ``file``."""
    return DATA_PATH.format(chunk_index=file // CHUNKS_SIZE, file_index=file % CHUNKS_SIZE)


def features(meta: dict, truth: bool = True) -> dict:
    """info.json's features of an HA dataset (``meta``: its meta.json)."""
    h, n = int(meta["image_size"]), int(meta["num_objects"])
    out = {IMAGE: {"dtype": "image", "shape": [h, h, 3], "names": ["height", "width",
                                                                  "channels"]},
           "action": {"dtype": "float32", "shape": [6], "names": list(ACTION_NAMES)}}
    if truth:
        out |= {
            TRUTH["segmentation"]: {"dtype": "int8", "shape": [h, h], "names": ["height",
                                                                               "width"]},
            TRUTH["positions"]: {"dtype": "float32", "shape": [n, 3], "names": ["object",
                                                                               "xyz"]},
            TRUTH["heights"]: {"dtype": "int8", "shape": [n], "names": None},
            TRUTH["colors"]: {"dtype": "float32", "shape": [n, 3], "names": ["object", "rgb"]},
            TRUTH["mesh_ids"]: {"dtype": "int16", "shape": [n], "names": None},
            TRUTH["moved"]: {"dtype": "int8", "shape": [1], "names": None},
        }
    out["next.done"] = {"dtype": "bool", "shape": [1], "names": None}
    return out | {k: {"dtype": d, "shape": [1], "names": None} for k, d in INDEX_FEATURES.items()}


def stats(values: np.ndarray, image: bool = False) -> dict:
    """stats.json's entry of one feature over frames ``values [F, ...]``: per element (an image:
    per channel, over [0, 1], shaped [3, 1, 1]) min, max, mean, std, count and quantiles."""
    v = values.astype(np.float64)
    if image:
        v = (v / 255.0).reshape(-1, 3)
    else:
        v = v.reshape(len(v), -1) if v.ndim > 1 else v.reshape(-1, 1)
    out = {"min": v.min(0), "max": v.max(0), "mean": v.mean(0), "std": v.std(0)}
    out |= {f"q{round(q * 100):02d}": np.quantile(v, q, axis=0) for q in QUANTILES}
    shape = (3, 1, 1) if image else values.shape[1:] or (1,)
    result = {k: np.asarray(a).reshape(shape).tolist() for k, a in out.items()}
    result["count"] = [int(len(values))]
    return result
