"""Checks of the offline dataset (:mod:`.dataset`): its layout, ``meta.json``'s bounds and each
shard read in full.

Checksums: every array is written with HDF5's ``fletcher32`` filter, a checksum per chunk that
the library verifies on every read (here, in h5py, h5dump or any other reader), so a flipped
byte, even finite garbage in an uncompressed array, fails the read that touches it instead of
passing as data. It was chosen over a per-shard sha256 in meta.json because it needs no second
file kept in step with the shards (meta.json stays as it was, written once before the first
shard), it checks partial reads (``load(start, stop)`` verifies the chunks it reads, not the whole
shard) and it travels with a shard that is copied alone. Shards written before checksums (no
filter on their arrays) stay readable: reading and :meth:`OfflineDataset.verify` then check what
they can (HDF5's own structure, dtypes, shapes, finite floats) and ``ha data info`` says the
shards carry no checksums; regenerate such a dataset to get them.

``meta.json`` is bounded (:data:`META_LIMITS`: counts, sizes and the shard count inside sane
ranges, the workspace three finite numbers per corner, a finite positive pick threshold); a value
outside them is refused with one line naming the field, before any shard is opened. An optional
``collector`` names how the moves were chosen (:data:`COLLECTORS`; absent: ``"random"``), an
optional ``source`` that the dataset was imported (:data:`SOURCES`: from a rosbag2 bag or a
LeRobot dataset, its frames without ground truth; absent: generated here).
"""
from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np

from ha_msgs_py.envs import ENV_NAMES
from ha_msgs_py.errors import HAError
from ha_msgs_py.files import read_versioned_json

__all__ = ["FORMAT", "KEYS", "META_FIELDS", "META_LIMITS", "META_OPTIONAL", "MAX_SHARDS",
           "COLLECTORS", "SOURCES",
           "DatasetError", "check_array", "read_meta", "check_request", "check_shard",
           "shard_ok", "shard_len"]

FORMAT = "ha-offline-dataset/1"
KEYS = ("images", "segmentation", "actions", "moved", "positions", "heights", "colors", "mesh_ids")
_META = "meta.json"
#: meta.json fields and their types (ints may not be bools; floats may be ints)
META_FIELDS = {"format": str, "env": str, "num_objects": int, "episodes": int,
               "episode_length": int,
               "image_size": int, "seed": int, "shard_size": int, "workspace_low": list,
               "workspace_high": list, "pick_threshold": float}
#: inclusive bounds of meta.json's counts (and of ``generate``'s arguments)
META_LIMITS = {"num_objects": (1, 64), "episodes": (1, 10**9), "episode_length": (2, 10_000),
               "image_size": (1, 4096), "seed": (0, 2**63 - 1), "shard_size": (1, 10**6)}
#: the most shards a dataset may hold, so that no reader lists more
MAX_SHARDS = 100_000
#: optional meta.json fields and their types
META_OPTIONAL = {"collector": str, "source": str}
#: the dataset collectors: how each transition's move is chosen (ha_sim_bridge.dataset)
COLLECTORS = ("random", "demonstration")
#: where an imported dataset came from (``ha data import``): its frames carry no ground truth
SOURCES = ("bag", "lerobot")
#: per key: dtype and the shape after the episode axis, from (T frames, N objects, H image side)
_LAYOUT = {
    "images": (np.uint8, lambda t, n, h: (t, h, h, 3)),
    "segmentation": (np.int8, lambda t, n, h: (t, h, h)),
    "actions": (np.float32, lambda t, n, h: (t - 1, 6)),
    "moved": (np.int8, lambda t, n, h: (t - 1,)),
    "positions": (np.float32, lambda t, n, h: (t, n, 3)),
    "heights": (np.int8, lambda t, n, h: (t, n)),
    "colors": (np.float32, lambda t, n, h: (n, 3)),
    "mesh_ids": (np.int16, lambda t, n, h: (n,)),
}


class DatasetError(HAError, ValueError):
    """A dataset directory is missing, foreign, corrupt or does not match the request."""


def shard_len(meta: dict, index: int) -> int:
    return min(meta["shard_size"], meta["episodes"] - index * meta["shard_size"])

def check_request(episodes, episode_length, shard_size, seed, image_size) -> None:
    """Refuse ``generate`` arguments outside :data:`META_LIMITS` before anything is written."""
    asked = {"episodes": episodes, "episode_length": episode_length, "shard_size": shard_size,
             "seed": seed} | ({} if image_size is None else {"image_size": image_size})
    for key, value in asked.items():
        lo, hi = META_LIMITS[key]
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise DatasetError(f"{key} must be an integer in [{lo}, {hi}], got {value!r}")
    if image_size is not None and image_size % 4:
        raise DatasetError(f"image_size must be a multiple of 4 (dSLATE's token grid is image / 4)"
                           f", got {image_size}")
    shards = -(-episodes // shard_size)
    if shards > MAX_SHARDS:
        raise DatasetError(f"{episodes} episodes in shards of {shard_size} make {shards} shards, "
                           f"more than {MAX_SHARDS}; raise shard_size")

def read_meta(root: Path) -> dict:
    meta = read_versioned_json(root / _META, (FORMAT,), DatasetError,
                               wrong_format=f"{root} is not an {FORMAT} dataset",
                               missing=f"{root} is not an HA dataset: no {_META}")
    path = root / _META
    for key, kind in (META_FIELDS | META_OPTIONAL).items():
        if key not in meta:
            if key in META_OPTIONAL:
                continue
            raise DatasetError(f"{path} has no {key!r} field")
        if not _is(meta[key], kind):
            raise DatasetError(f"{path}: {key!r} must be {kind.__name__}, got {meta[key]!r}")
    for key, (lo, hi) in META_LIMITS.items():
        if not lo <= meta[key] <= hi:
            raise DatasetError(f"{path}: {key!r} must be in [{lo}, {hi}], got {meta[key]}")
    shards = -(-meta["episodes"] // meta["shard_size"])
    if shards > MAX_SHARDS:
        raise DatasetError(f"{path}: 'episodes' / 'shard_size' make {shards} shards, more than "
                           f"{MAX_SHARDS}")
    if meta.get("collector", "random") not in COLLECTORS:
        raise DatasetError(f"{path}: 'collector' must be one of {', '.join(COLLECTORS)}, got "
                           f"{meta['collector']!r}")
    if meta.get("source", SOURCES[0]) not in SOURCES:
        raise DatasetError(f"{path}: 'source' must be one of {', '.join(SOURCES)}, got "
                           f"{meta['source']!r}")
    if meta["env"] not in ENV_NAMES:
        raise DatasetError(f"{path}: 'env' must be one of {', '.join(ENV_NAMES)}, got "
                           f"{meta['env']!r}")
    for key in ("workspace_low", "workspace_high"):
        corner = meta[key]
        if len(corner) != 3 or not all(_is(v, float) and math.isfinite(v) for v in corner):
            raise DatasetError(f"{path}: {key!r} must be 3 finite numbers, got {corner!r}")
    if not all(lo <= hi for lo, hi in zip(meta["workspace_low"], meta["workspace_high"])):
        raise DatasetError(f"{path}: 'workspace_low' must not exceed 'workspace_high'")
    if not (math.isfinite(meta["pick_threshold"]) and meta["pick_threshold"] > 0):
        raise DatasetError(f"{path}: 'pick_threshold' must be a finite number > 0, got "
                           f"{meta['pick_threshold']!r}")
    return meta


def _is(value, kind: type) -> bool:
    """JSON typing: bools are neither ints nor floats; floats may be ints."""
    if isinstance(value, bool):
        return kind is bool
    return isinstance(value, (int, float)) if kind is float else isinstance(value, kind)


def check_array(path: Path, key: str, data: np.ndarray, meta: dict, episodes: int) -> None:
    """Refuse an array of a shard whose dtype, shape or values break the documented layout.

    Float arrays must be finite: a NaN in the actions would otherwise poison the action
    statistics of every model trained on the set.
    """
    dtype, shape = _LAYOUT[key]
    want = (episodes, *shape(meta["episode_length"], meta["num_objects"], meta["image_size"]))
    if data.dtype != dtype or data.shape != want:
        raise DatasetError(f"{path}: {key!r} is {data.dtype} {data.shape}, expected "
                           f"{np.dtype(dtype)} {want}")
    if data.dtype.kind == "f" and not np.all(np.isfinite(data)):
        bad = np.argwhere(~np.isfinite(data))[0]
        raise DatasetError(f"{path}: {key!r} holds non-finite values (first at episode "
                           f"{int(bad[0])} of the shard)")


def shard_ok(path: Path, meta: dict, index: int) -> bool:
    """Whether a shard that exists is complete, intact and readable (resume regenerates it
    otherwise)."""
    try:
        check_shard(path, meta, index)
    except DatasetError:
        return False
    return True


def check_shard(path: Path, meta: dict, index: int) -> bool:
    """Read every chunk of a shard (checksums verified) and check its layout and values; raises
    DatasetError naming the shard. Returns whether its arrays carry checksums."""
    n = shard_len(meta, index)
    key = None
    try:
        with h5py.File(path, "r") as f:
            held = f.attrs.get("episodes")
            if held is None or int(held) != n:
                raise DatasetError(f"{path} holds {held} episodes, {_META} implies {n}")
            checked = True
            for key in KEYS:
                ds = f[key]
                checked = checked and ds.fletcher32
                step = ds.chunks[0] if ds.chunks else n
                for lo in range(0, n, step):
                    check_array(path, key, ds[lo:lo + step], meta, min(step, n - lo))
            return checked
    except (OSError, KeyError, ValueError) as exc:
        if isinstance(exc, DatasetError):
            raise
        what = f" ({key!r})" if key else ""
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DatasetError(f"{path} is corrupt or unreadable{what}: {first}") from None
