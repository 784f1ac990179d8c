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
reading an episode range decompresses only those episodes; each other array is one chunk.

Checksums (fletcher32 on every array, verified on every read and in full by a rerun and by ``ha
data info``; older shards without them stay readable) and the bounds of ``meta.json`` are those
of :mod:`.dataset_checks`.

Why not Minari: Minari records episodes through a live env and a collector, with one growing
file; resumable, shard-atomic generation and random access by episode range are simpler and
safer in plain HDF5, which every tool (h5py, h5dump, pandas, MATLAB) reads.

Generation is deterministic and resumable: episode ``i`` is reset with a seed derived from
``(seed, i)``, shards are written to a temporary file and renamed into place, so a killed run
that is rerun finishes with exactly the episodes of an uninterrupted one. A rerun opens every
shard it would skip, reads every chunk of it (checksums verified) and regenerates any that is
truncated, corrupt or unreadable; stray temporary files of killed writers (``*.tmp``) are removed.
A shard is a unit of work (:func:`make_shard`, built in memory from a :class:`ShardRequest`):
``generate(map_shards=...)`` hands the missing ones to any engine that maps a picklable
function (``ha_lab.executors``: a process pool, Ray, Slurm), and the bytes are the same.

Reading validates what it returns: every array must have the dtype and shape the layout and
``meta.json`` say, and float arrays must be finite; a bad shard is named in the error.

Imported demonstrations (``ha data import``: a rosbag2 bag, a LeRobot dataset) are written by
:func:`write_dataset` in the same layout, all at once (a new directory that appears whole or not
at all). Their ``meta.json`` says ``"source": "bag"`` or ``"lerobot"`` (``SOURCES``); such
frames carry no ground truth, so :func:`unlabelled_episode` fills its arrays with "unknown":
segmentation -1 (background), ``moved`` -1, positions, heights and colours 0, mesh ids -1.
Only what dSLATE and the graph read (images and actions) is real there.
"""
from __future__ import annotations

import io
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import h5py
import numpy as np

from ha_msgs_py.files import (
    atomic_write_bytes,
    atomic_write_text,
    json_text,
    make_dir,
    remove_stale_temporaries,
)

from .collectors import record_episode as _record_episode
from .dataset_checks import (
    _META,
    COLLECTORS,
    FORMAT,
    KEYS,
    MAX_SHARDS,
    META_FIELDS,
    META_LIMITS,
    SOURCES,
    DatasetError,
    check_array,
)
from .dataset_checks import check_request as _check_request
from .dataset_checks import check_shard as _check_shard
from .dataset_checks import read_meta as _read_meta
from .dataset_checks import shard_len as _shard_len
from .dataset_checks import shard_ok as _shard_ok

__all__ = ["FORMAT", "KEYS", "META_FIELDS", "META_LIMITS", "MAX_SHARDS", "COLLECTORS",
           "SOURCES", "DatasetError", "OfflineDataset", "ShardRequest", "ShardMap", "generate",
           "make_shard", "episode_seed", "check_array", "unlabelled_episode", "write_dataset"]


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of episode ``episode`` of a dataset generated with ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1, np.uint32)[0])


def _shard_path(root: Path, index: int) -> Path:
    return root / f"shard-{index:05d}.h5"


def _write_shard(path: Path, data: bytes) -> None:
    atomic_write_bytes(path, data)


def _h5_bytes(episodes: list[dict]) -> bytes:
    """The shard file, built in memory: HDF5 never writes to the disk, so a full disk fails in
    plain Python I/O (one error naming the file) and leaves no HDF5 file open at exit."""
    return _h5_arrays({key: np.stack([ep[key] for ep in episodes]) for key in KEYS})


def _h5_arrays(arrays: dict[str, np.ndarray]) -> bytes:
    """:func:`_h5_bytes` of the episodes' arrays already stacked (``[E, ...]`` per key)."""
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        for key in KEYS:
            data = arrays[key]
            image = key in ("images", "segmentation")
            kw = {"compression": "gzip", "compression_opts": 1} if image else {}
            f.create_dataset(key, data=data, chunks=(1, *data.shape[1:]) if image else data.shape,
                             fletcher32=True, **kw)
        f.attrs["episodes"] = len(arrays["images"])
    return buffer.getvalue()


def _meta_for(env, env_name, episodes, num_objects, length, seed, shard_size,
              collector="random") -> dict:
    return {
        "format": FORMAT, "env": env_name, "num_objects": int(num_objects),
        "episodes": int(episodes),
        "episode_length": int(length), "image_size": int(env.image_size), "seed": int(seed),
        "shard_size": int(shard_size), "workspace_low": env.workspace_low.tolist(),
        "workspace_high": env.workspace_high.tolist(), "pick_threshold": float(env.pick_threshold),
    } | ({} if collector == "random" else {"collector": collector})


@dataclass(frozen=True)
class ShardRequest:
    """What every shard of one dataset shares (plain values: it travels to any worker)."""

    env_name: str
    env_kwargs: dict
    episodes: int
    episode_length: int
    seed: int
    shard_size: int
    collector: str

    def episode_range(self, index: int) -> range:
        lo = index * self.shard_size
        return range(lo, min(lo + self.shard_size, self.episodes))


#: this process's env, for the dataset it wrote shards of last
_ENV: dict = {}


def _env_for(request: ShardRequest):
    from .envs import make_env

    key = (request.env_name, sorted(request.env_kwargs.items()))
    if _ENV.get("key") != key:
        _drop_env()
        _ENV.update(key=key, env=make_env(request.env_name, **request.env_kwargs))
    return _ENV["env"]


def _drop_env() -> None:
    if "env" in _ENV:
        _ENV["env"].close()
    _ENV.clear()


def make_shard(request: ShardRequest, index: int, on_episode=None) -> bytes:
    """Shard ``index``'s HDF5 file, built in memory in this process (any worker): its episodes
    are seeded from their own indices, so the bytes do not depend on where it runs.
    ``on_episode()`` is called after each episode."""
    env = _env_for(request)
    episodes = []
    for e in request.episode_range(index):
        episodes.append(_record_episode(env, episode_seed(request.seed, e),
                                        request.episode_length, request.collector))
        if on_episode is not None:
            on_episode()
    return _h5_bytes(episodes)


#: ``map_shards(make, indices)``: runs ``make(index) -> bytes`` for each index anywhere (a pool, a
#: cluster) and yields ``(index, bytes)`` as shards finish; ``make`` is picklable
ShardMap = Callable[[Callable[[int], bytes], list[int]], Iterable[tuple[int, bytes]]]


def generate(env_name: str, out: str | os.PathLike, episodes: int = 5000, num_objects: int = 4,
             episode_length: int = 5, seed: int = 0, shard_size: int = 250,
             image_size: int | None = None, progress: bool = True,
             collector: str | None = None, map_shards: ShardMap | None = None,
             ) -> "OfflineDataset":
    """Write (or finish writing) a dataset; returns it opened. See the module doc.

    ``collector`` defaults to the env's (``EnvSpec.collector``). The missing shards are made in
    this process, or by ``map_shards`` (``ha_lab``'s executors: a process pool, Ray, Slurm; the
    same bytes); each is written as it arrives, so a killed run keeps every finished shard."""
    from tqdm import tqdm

    from ha_msgs_py.envs import env_spec

    _check_request(episodes, episode_length, shard_size, seed, image_size)
    collector = collector or env_spec(env_name).collector
    if collector not in COLLECTORS:
        raise DatasetError(f"unknown collector {collector!r}; choose one of "
                           f"{', '.join(COLLECTORS)}")
    if collector == "demonstration" and episode_length - 1 > num_objects:
        raise DatasetError(f"the demonstration collector moves each of the {num_objects} objects "
                           f"once: episode_length must be at most {num_objects + 1}, got "
                           f"{episode_length}")
    root = Path(out)
    kwargs = {"num_objects": num_objects} | ({} if image_size is None else
                                             {"image_size": image_size})
    request = ShardRequest(env_name, kwargs, episodes, episode_length, seed, shard_size,
                           collector)
    try:
        env = _env_for(request)
        if collector == "demonstration" and not hasattr(env, "demonstration_action"):
            raise DatasetError(f"{env_name} has no demonstration collector; use --collector "
                               "random")
        meta = _meta_for(env, env_name, episodes, num_objects, episode_length, seed, shard_size,
                         collector)
        _prepare_dir(root, meta)
        shards = range((episodes + shard_size - 1) // shard_size)
        todo = [i for i in shards if not (_shard_path(root, i).exists()
                                          and _shard_ok(_shard_path(root, i), meta, i))]
        if map_shards is None:
            with tqdm(total=episodes, initial=episodes - sum(_shard_len(meta, i) for i in todo),
                      unit="ep", desc=f"data {env_name}", disable=not progress) as bar:
                for i in todo:
                    _write_shard(_shard_path(root, i), make_shard(request, i,
                                                                  lambda: bar.update(1)))
        else:
            _drop_env()  # the workers make their own
            for i, data in map_shards(partial(make_shard, request), todo):
                _write_shard(_shard_path(root, i), data)
    finally:
        _drop_env()
    return OfflineDataset(root)


def unlabelled_episode(images: np.ndarray, actions: np.ndarray, num_objects: int) -> dict:
    """An episode of the layout from its frames ``[T, H, W, 3]`` uint8 and actions ``[T-1, 6]``
    alone (an imported demonstration, module doc): every ground-truth array "unknown"."""
    t, h, w = images.shape[:3]
    n = int(num_objects)
    return {"images": images, "actions": np.asarray(actions, np.float32),
            "segmentation": np.full((t, h, w), -1, np.int8),
            "moved": np.full((t - 1,), -1, np.int8),
            "positions": np.zeros((t, n, 3), np.float32), "heights": np.zeros((t, n), np.int8),
            "colors": np.zeros((n, 3), np.float32), "mesh_ids": np.full((n,), -1, np.int16)}


def write_dataset(out: str | os.PathLike, meta: dict, episodes: Iterable[dict],
                  ) -> "OfflineDataset":
    """Write a whole dataset at once (``ha data import``): ``episodes`` (dicts of the layout, in
    order) in shards of ``meta["shard_size"]``, each checked as a reader checks it, then
    ``meta.json`` (``meta`` with the episode count). Everything goes into a directory beside
    ``out`` that is renamed to ``out`` once complete, so nothing appears at ``out`` when the
    episodes raise, a check fails or the disk fills; ``out`` must be new or empty. An import
    without ground truth says so in ``meta["source"]`` (module doc)."""
    from ha_msgs_py.files import replace_dir

    root = Path(out)
    if root.is_dir() and any(root.iterdir()):
        raise DatasetError(f"{root} is not empty; import into a new directory")

    def write(staging: Path) -> None:
        size, shard, total = int(meta["shard_size"]), [], 0
        for ep in episodes:
            shard.append(ep)
            total += 1
            if len(shard) == size:
                _write_checked(staging, total // size - 1, shard, meta, root)
                shard = []
        if shard:
            _write_checked(staging, total // size, shard, meta, root)
        if total == 0:
            raise DatasetError("no episodes to write")
        full = dict(meta, episodes=total)
        atomic_write_text(staging / _META, json_text(full, root / _META, indent=2))
        _read_meta(staging)  # the bounds every reader holds it to

    replace_dir(root, write, owned=())
    return OfflineDataset(root)


def _write_checked(staging: Path, index: int, episodes: list[dict], meta: dict,
                   root: Path) -> None:
    """Shard ``index`` into ``staging``, checked first; a refusal names it as in ``root``."""
    arrays = {k: np.stack([ep[k] for ep in episodes]) for k in KEYS}
    for key in KEYS:
        check_array(_shard_path(root, index), key, arrays[key], meta, len(episodes))
    _write_shard(_shard_path(staging, index), _h5_arrays(arrays))


def _prepare_dir(root: Path, meta: dict) -> None:
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root} exists and is not a directory")
    make_dir(root)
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
