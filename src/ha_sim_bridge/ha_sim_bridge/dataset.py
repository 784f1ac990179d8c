"""The offline dataset (paper Appendix B.1): short pick-and-place videos with ground truth.

Each episode is a video of ``episode_length`` frames (5 in the paper) in which every
transition moves one object to a different place. The env's collector (``EnvSpec.collector``,
``--collector``) chooses the move: ``"random"`` moves a random object to a random free place
(``env.random_move_action()``); ``"demonstration"`` (tabletop-rearrange, the paper fork's
``collect_robogym_data.py``) moves object t straight to its goal at transition t
(``env.demonstration_action(t)``), so an episode of N + 1 frames ends on the goal.

On-disk layout (documented HDF5; no pickle anywhere)::

    DIR/meta.json            format, env, num_objects, episodes, episode_length, image_size,
                             seed, shard_size, workspace, pick_threshold, and collector when
                             it is not "random" (older datasets have none: random)
    DIR/shard-00000.h5       episodes [0, shard_size)
    DIR/shard-00001.h5       episodes [shard_size, 2 * shard_size) ...

Every shard holds, for its E episodes (T frames, N objects, H x W images):

    images        [E, T, H, W, 3] uint8    camera frames
    segmentation  [E, T, H, W]    int8     -1 background, else object index
    actions       [E, T-1, 6]     float32  (w, Δw) that produced frame t+1 from frame t
    moved         [E, T-1]        int8     the object that action t moved (-1: none)
    positions     [E, T, N, 3]    float32  object centres (table frame, metres)
    heights       [E, T, N]       int8     stack levels (0 on the table)
    colors        [E, N, 3]       float32  identity: colour
    mesh_ids      [E, N]          int16    identity: mesh

``images`` and ``segmentation`` are gzip-compressed (level 1) in chunks of one episode, so that
reading an episode range decompresses only those episodes; the other arrays are stored contiguous.

Why not Minari: Minari records episodes through a live env and a collector, with one growing
file; resumable, shard-atomic generation and random access by episode range are simpler and
safer in plain HDF5, which every tool (h5py, h5dump, pandas, MATLAB) reads.

Generation is deterministic and resumable: episode ``i`` is reset with a seed derived from
``(seed, i)``, shards are written to a temporary file and renamed into place, so a killed run
that is rerun finishes with exactly the episodes of an uninterrupted one. A rerun opens every
shard it would skip and regenerates any that is truncated or unreadable.

Reading validates what it returns: every array must have the dtype and shape the layout and
``meta.json`` say, and float arrays must be finite; a bad shard is named in the error.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from ha_msgs_py.errors import HAError, OperationError
from ha_msgs_py.files import atomic_write, atomic_write_text, read_versioned_json

__all__ = ["FORMAT", "KEYS", "META_FIELDS", "COLLECTORS", "DatasetError", "OfflineDataset",
           "generate", "episode_seed", "check_array"]

FORMAT = "ha-offline-dataset/1"
KEYS = ("images", "segmentation", "actions", "moved", "positions", "heights", "colors", "mesh_ids")
_META = "meta.json"
#: meta.json fields and their types (ints may not be bools; floats may be ints)
META_FIELDS = {"format": str, "env": str, "num_objects": int, "episodes": int,
               "episode_length": int,
               "image_size": int, "seed": int, "shard_size": int, "workspace_low": list,
               "workspace_high": list, "pick_threshold": float}
#: the dataset collectors: how each transition's move is chosen (module docstring)
COLLECTORS = ("random", "demonstration")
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


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of episode ``episode`` of a dataset generated with ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1, np.uint32)[0])


def _shard_path(root: Path, index: int) -> Path:
    return root / f"shard-{index:05d}.h5"


def _collect_action(env, collector: str, t: int):
    if collector == "demonstration":
        return env.demonstration_action(t)
    return env.random_move_action()


def _record_episode(env, seed: int, length: int, collector: str = "random") -> dict:
    obs, info = env.reset(seed=seed)
    frames = {k: [] for k in ("images", "segmentation", "positions", "heights")}

    def snap(obs, info):
        frames["images"].append(obs["image"])
        frames["segmentation"].append(info["segmentation"].astype(np.int8))
        frames["positions"].append(info["positions"])
        frames["heights"].append(info["heights"].astype(np.int8))

    snap(obs, info)
    actions, moved = [], []
    for _ in range(length - 1):
        before = info["positions"]
        action = _collect_action(env, collector, len(actions))
        obs, _, _, _, info = env.step(action)
        if info["action_status"] != "moved":
            raise OperationError(f"the {collector} collector did not move an object "
                                 f"({info['action_status']})")
        changed = np.flatnonzero(np.any(np.abs(info["positions"] - before) > 1e-6, axis=1))
        actions.append(action.astype(np.float32))
        moved.append(int(changed[0]) if len(changed) else -1)
        snap(obs, info)
    ep = {k: np.stack(v) for k, v in frames.items()}
    ep["actions"] = np.stack(actions)
    ep["moved"] = np.asarray(moved, np.int8)
    ep["colors"] = info["colors"].astype(np.float32)
    ep["mesh_ids"] = info["mesh_ids"].astype(np.int16)
    return ep


def _write_shard(path: Path, episodes: list[dict]) -> None:
    atomic_write(path, lambda tmp: _write_h5(tmp, episodes))


def _write_h5(tmp: Path, episodes: list[dict]) -> None:
    with h5py.File(tmp, "w") as f:
        for key in KEYS:
            data = np.stack([ep[key] for ep in episodes])
            kw = {"compression": "gzip",
                  "compression_opts": 1} if key in ("images", "segmentation") else {}
            f.create_dataset(key, data=data, chunks=(1, *data.shape[1:]) if kw else None, **kw)
        f.attrs["episodes"] = len(episodes)


def _meta_for(env, env_name, episodes, num_objects, length, seed, shard_size,
              collector="random") -> dict:
    return {
        "format": FORMAT, "env": env_name, "num_objects": int(num_objects),
        "episodes": int(episodes),
        "episode_length": int(length), "image_size": int(env.image_size), "seed": int(seed),
        "shard_size": int(shard_size), "workspace_low": env.workspace_low.tolist(),
        "workspace_high": env.workspace_high.tolist(), "pick_threshold": float(env.pick_threshold),
    } | ({} if collector == "random" else {"collector": collector})


def generate(env_name: str, out: str | os.PathLike, episodes: int = 5000, num_objects: int = 4,
             episode_length: int = 5, seed: int = 0, shard_size: int = 250,
             image_size: int | None = None, progress: bool = True,
             collector: str | None = None) -> "OfflineDataset":
    """Write (or finish writing) a dataset; returns it opened. See the module doc.

    ``collector`` defaults to the env's (``EnvSpec.collector``)."""
    from tqdm import tqdm

    from ha_msgs_py.envs import env_spec

    from .envs import make_env

    if episodes < 1 or episode_length < 2 or shard_size < 1:
        raise DatasetError("need episodes >= 1, episode_length >= 2 and shard_size >= 1")
    collector = collector or env_spec(env_name).collector
    if collector not in COLLECTORS:
        raise DatasetError(f"unknown collector {collector!r}; choose one of "
                           f"{', '.join(COLLECTORS)}")
    if collector == "demonstration" and episode_length - 1 > num_objects:
        raise DatasetError(f"the demonstration collector moves each of the {num_objects} objects "
                           f"once: episode_length must be at most {num_objects + 1}, got "
                           f"{episode_length}")
    root = Path(out)
    kwargs = {"num_objects": num_objects} | ({"image_size": image_size} if image_size else {})
    env = make_env(env_name, **kwargs)
    try:
        if collector == "demonstration" and not hasattr(env, "demonstration_action"):
            raise DatasetError(f"{env_name} has no demonstration collector; use --collector "
                               "random")
        meta = _meta_for(env, env_name, episodes, num_objects, episode_length, seed, shard_size,
                         collector)
        _prepare_dir(root, meta)
        shards = range((episodes + shard_size - 1) // shard_size)
        todo = [i for i in shards if not (_shard_path(root, i).exists()
                                          and _shard_ok(_shard_path(root, i), meta, i))]
        bar = tqdm(total=episodes, initial=episodes - sum(_shard_len(meta, i) for i in todo),
                   unit="ep", desc=f"data {env_name}", disable=not progress)
        for i in todo:
            lo = i * shard_size
            eps = []
            for e in range(lo, lo + _shard_len(meta, i)):
                eps.append(_record_episode(env, episode_seed(seed, e), episode_length,
                                           collector))
                bar.update(1)
            _write_shard(_shard_path(root, i), eps)
        bar.close()
    finally:
        env.close()
    return OfflineDataset(root)


def _shard_len(meta: dict, index: int) -> int:
    return min(meta["shard_size"], meta["episodes"] - index * meta["shard_size"])


def _prepare_dir(root: Path, meta: dict) -> None:
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root} exists and is not a directory")
    root.mkdir(parents=True, exist_ok=True)
    meta_path = root / _META
    if meta_path.exists():
        old = _read_meta(root)
        if old != meta:
            diff = {k: (old.get(k), meta[k]) for k in meta if old.get(k) != meta[k]}
            raise DatasetError(f"{root} holds a different dataset (existing vs requested: "
                               f"{diff}); "
                               "use another --out or delete it")
        return
    foreign = [p.name for p in root.iterdir()]
    if foreign:
        raise DatasetError(f"{root} is not empty and is not an HA dataset (found {foreign[:3]})")
    atomic_write_text(meta_path, json.dumps(meta, indent=2))


def _read_meta(root: Path) -> dict:
    meta = read_versioned_json(root / _META, (FORMAT,), DatasetError,
                               wrong_format=f"{root} is not an {FORMAT} dataset",
                               missing=f"{root} is not an HA dataset: no {_META}")
    for key, kind in META_FIELDS.items():
        if key not in meta:
            raise DatasetError(f"{root / _META} has no {key!r} field")
        value = meta[key]
        ok = isinstance(value,
                        (int, float)) and not isinstance(value, bool) if kind is float else (
     isinstance(value, kind) and not (kind is int and isinstance(value, bool)))
        if not ok:
            raise DatasetError(f"{root / _META}: {key!r} must be {kind.__name__}, got {value!r}")
    if meta.get("collector", "random") not in COLLECTORS:
        raise DatasetError(f"{root / _META}: 'collector' must be one of {', '.join(COLLECTORS)}, "
                           f"got {meta['collector']!r}")
    for key in ("num_objects", "episodes", "episode_length", "image_size", "shard_size"):
        if meta[key] < (2 if key == "episode_length" else 1):
            raise DatasetError(f"{root / _META}: {key!r} must be positive, got {meta[key]}")
    return meta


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


def _shard_ok(path: Path, meta: dict, index: int) -> bool:
    """Whether a shard that exists is complete and readable (resume regenerates it otherwise)."""
    try:
        with h5py.File(path, "r") as f:
            n = _shard_len(meta, index)
            if int(f.attrs.get("episodes", -1)) != n:
                return False
            for key in KEYS:
                ds = f[key]
                dtype, shape = _LAYOUT[key]
                if ds.dtype != dtype or ds.shape != (n, *shape(meta["episode_length"], meta[
                    "num_objects"],
                                                               meta["image_size"])):
                    return False
                ds[-1:]  # reads the last chunk: a truncated file fails here
            return True
    except (OSError, KeyError):
        return False


class OfflineDataset:
    """Read access to a generated dataset directory (see the module doc for the arrays)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.root = Path(path)
        if not self.root.is_dir():
            raise DatasetError(f"dataset directory {self.root} does not exist")
        self.meta = _read_meta(self.root)
        self.num_shards = (self.meta["episodes"] + self.meta["shard_size"]
                           - 1) // self.meta["shard_size"]
        missing = [i for i in range(self.num_shards) if not _shard_path(self.root, i).exists()]
        if missing:
            raise DatasetError(f"{self.root} is incomplete: {len(missing)} of {self.num_shards} "
                               "shards missing; rerun the same `ha data generate` command to "
                               "finish it")

    def __len__(self) -> int:
        return int(self.meta["episodes"])

    def load(self, keys=KEYS, start: int = 0, stop: int | None = None) -> dict:
        """Arrays for episodes [start, stop) (all by default), concatenated across shards."""
        stop = len(self) if stop is None else min(int(stop), len(self))
        keys = tuple(keys)
        bad = [k for k in keys if k not in KEYS]
        if bad:
            raise DatasetError(f"unknown dataset keys {bad}; known: {KEYS}")
        size = self.meta["shard_size"]
        parts = {k: [] for k in keys}
        for i in range(start // size, (stop - 1) // size + 1 if stop > start else 0):
            lo, hi = max(start, i * size) - i * size, min(stop, (i + 1) * size) - i * size
            path = _shard_path(self.root, i)
            try:
                with h5py.File(path, "r") as f:
                    if int(f.attrs.get("episodes", -1)) != _shard_len(self.meta, i):
                        raise DatasetError(f"{path} holds the wrong number of episodes")
                    for k in keys:
                        data = f[k][lo:hi]
                        check_array(path, k, data, self.meta, hi - lo)
                        parts[k].append(data)
            except (OSError, KeyError) as exc:
                raise DatasetError(f"{path} is corrupt or unreadable: {exc}") from None
        return {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in parts.items()}
