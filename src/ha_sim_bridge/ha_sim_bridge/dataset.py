"""The offline dataset (paper Appendix B.1): short pick-and-place videos with ground truth.

Each episode is a video of ``episode_length`` frames (5 in the paper) in which every
transition moves one object to a different place (``env.random_move_action()``).

On-disk layout (documented HDF5; no pickle anywhere)::

    DIR/meta.json            format, env, num_objects, episodes, episode_length, image_size,
                             seed, shard_size, workspace, pick_threshold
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
reading an episode range decompresses only those episodes; each other array is one chunk.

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
``collector`` string names who recorded the episodes.

Why not Minari: Minari records episodes through a live env and a collector, with one growing
file; resumable, shard-atomic generation and random access by episode range are simpler and
safer in plain HDF5, which every tool (h5py, h5dump, pandas, MATLAB) reads.

Generation is deterministic and resumable: episode ``i`` is reset with a seed derived from
``(seed, i)``, shards are written to a temporary file and renamed into place, so a killed run
that is rerun finishes with exactly the episodes of an uninterrupted one. A rerun opens every
shard it would skip, reads every chunk of it (checksums verified) and regenerates any that is
truncated, corrupt or unreadable; stray temporary files of killed writers (``*.tmp``) are removed.

Reading validates what it returns: every array must have the dtype and shape the layout and
``meta.json`` say, and float arrays must be finite; a bad shard is named in the error.
"""
from __future__ import annotations

import io
import math
import os
from pathlib import Path

import h5py
import numpy as np

from ha_msgs_py.envs import ENV_NAMES
from ha_msgs_py.errors import HAError, OperationError
from ha_msgs_py.files import (
    atomic_write_bytes,
    atomic_write_text,
    json_text,
    read_versioned_json,
    remove_stale_temporaries,
)

__all__ = ["FORMAT", "KEYS", "META_FIELDS", "META_LIMITS", "MAX_SHARDS", "DatasetError",
           "OfflineDataset", "generate", "episode_seed", "check_array"]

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
META_OPTIONAL = {"collector": str}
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


def _record_episode(env, seed: int, length: int) -> dict:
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
        action = env.random_move_action()
        obs, _, _, _, info = env.step(action)
        if info["action_status"] != "moved":
            raise OperationError(f"random_move_action did not move an object "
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
    atomic_write_bytes(path, _h5_bytes(episodes))


def _h5_bytes(episodes: list[dict]) -> bytes:
    """The shard file, built in memory: HDF5 never writes to the disk, so a full disk fails in
    plain Python I/O (one error naming the file) and leaves no HDF5 file open at exit."""
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        for key in KEYS:
            data = np.stack([ep[key] for ep in episodes])
            image = key in ("images", "segmentation")
            kw = {"compression": "gzip", "compression_opts": 1} if image else {}
            f.create_dataset(key, data=data, chunks=(1, *data.shape[1:]) if image else data.shape,
                             fletcher32=True, **kw)
        f.attrs["episodes"] = len(episodes)
    return buffer.getvalue()


def _meta_for(env, env_name, episodes, num_objects, length, seed, shard_size) -> dict:
    return {
        "format": FORMAT, "env": env_name, "num_objects": int(num_objects),
        "episodes": int(episodes),
        "episode_length": int(length), "image_size": int(env.image_size), "seed": int(seed),
        "shard_size": int(shard_size), "workspace_low": env.workspace_low.tolist(),
        "workspace_high": env.workspace_high.tolist(), "pick_threshold": float(env.pick_threshold),
    }


def generate(env_name: str, out: str | os.PathLike, episodes: int = 5000, num_objects: int = 4,
             episode_length: int = 5, seed: int = 0, shard_size: int = 250,
             image_size: int | None = None, progress: bool = True) -> "OfflineDataset":
    """Write (or finish writing) a dataset; returns it opened. See the module doc."""
    from tqdm import tqdm

    from .envs import make_env

    _check_request(episodes, episode_length, shard_size, seed, image_size)
    root = Path(out)
    kwargs = {"num_objects": num_objects} | ({} if image_size is None else
                                             {"image_size": image_size})
    env = make_env(env_name, **kwargs)
    try:
        meta = _meta_for(env, env_name, episodes, num_objects, episode_length, seed, shard_size)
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
                eps.append(_record_episode(env, episode_seed(seed, e), episode_length))
                bar.update(1)
            _write_shard(_shard_path(root, i), eps)
        bar.close()
    finally:
        env.close()
    return OfflineDataset(root)


def _shard_len(meta: dict, index: int) -> int:
    return min(meta["shard_size"], meta["episodes"] - index * meta["shard_size"])


def _check_request(episodes, episode_length, shard_size, seed, image_size) -> None:
    """Refuse ``generate`` arguments outside :data:`META_LIMITS` before anything is written."""
    asked = {"episodes": episodes, "episode_length": episode_length, "shard_size": shard_size,
             "seed": seed} | ({} if image_size is None else {"image_size": image_size})
    for key, value in asked.items():
        lo, hi = META_LIMITS[key]
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise DatasetError(f"{key} must be an integer in [{lo}, {hi}], got {value!r}")
    shards = -(-episodes // shard_size)
    if shards > MAX_SHARDS:
        raise DatasetError(f"{episodes} episodes in shards of {shard_size} make {shards} shards, "
                           f"more than {MAX_SHARDS}; raise shard_size")


def _prepare_dir(root: Path, meta: dict) -> None:
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root} exists and is not a directory")
    root.mkdir(parents=True, exist_ok=True)
    meta_path = root / _META
    if meta_path.exists():
        remove_stale_temporaries(root)  # of a killed run; a live writer's are kept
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
    atomic_write_text(meta_path, json_text(meta, meta_path, indent=2))


def _read_meta(root: Path) -> dict:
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


def _shard_ok(path: Path, meta: dict, index: int) -> bool:
    """Whether a shard that exists is complete, intact and readable (resume regenerates it
    otherwise)."""
    try:
        _check_shard(path, meta, index)
    except DatasetError:
        return False
    return True


def _check_shard(path: Path, meta: dict, index: int) -> bool:
    """Read every chunk of a shard (checksums verified) and check its layout and values; raises
    DatasetError naming the shard. Returns whether its arrays carry checksums."""
    n = _shard_len(meta, index)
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
        if missing or _shard_path(self.root, self.num_shards).exists():
            self._check_shard_size()
        if missing:
            raise DatasetError(f"{self.root} is incomplete: {len(missing)} of {self.num_shards} "
                               "shards missing; rerun the same `ha data generate` command to "
                               "finish it")

    def _check_shard_size(self) -> None:
        """Shards missing or one too many: refuse shards that hold another shard_size than
        meta.json's as such (rather than blaming missing shards)."""
        first = _shard_path(self.root, 0)
        try:
            with h5py.File(first, "r") as f:
                held = int(f.attrs["episodes"])
        except (OSError, KeyError, ValueError, TypeError):
            return  # missing or broken: named as such by the callers
        size, want = self.meta["shard_size"], _shard_len(self.meta, 0)
        extra = _shard_path(self.root, self.num_shards)
        if held != want or extra.exists():
            raise DatasetError(f"{self.root / _META} says shard_size {size} but {first.name} "
                               f"holds {held} episodes"
                               + (f" and {extra.name} exists" if extra.exists() else "")
                               + "; the shards were written with another shard_size")

    def verify(self) -> list[str]:
        """Read every shard in full (checksums verified); raises DatasetError naming every broken
        shard. Returns the names of the shards whose arrays carry no checksums (written before
        them)."""
        broken, unchecked = [], []
        for i in range(self.num_shards):
            path = _shard_path(self.root, i)
            try:
                if not _check_shard(path, self.meta, i):
                    unchecked.append(path.name)
            except DatasetError as exc:
                broken.append(str(exc))
        if broken:
            raise DatasetError(f"{len(broken)} of {self.num_shards} shards broken (rerun the same "
                               f"`ha data generate` command to repair them): "
                               + "; ".join(broken))
        return unchecked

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
