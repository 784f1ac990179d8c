"""A LeRobotDataset v3.0 folder into an offline dataset: ``ha data import --lerobot DIR``.

Reads what :mod:`.lerobot_export` writes (the layout: :mod:`.lerobot_format`), and any v3.0
dataset of that shape: an ``image`` feature of square RGB frames (``observation.image``, else
the only one), an ``action`` feature of HA's (w, Δw) (:data:`~.lerobot_format.ACTION_NAMES`;
one of another meaning is refused by name) and episodes of one length. Frame t's action is the
transition to frame t + 1 (the last frame's is not read). ``meta/ha_dataset.json``, where there,
is the dataset's meta.json as it was, and the ground-truth features are read back too: export
then import gives the same arrays, byte for byte. Without it the env and object count come
from ``--env`` and ``--objects``, the workspace from the env, and the dataset says ``"source":
"lerobot"`` (no ground truth, as a bag's).

A folder that cannot give a dataset (no info.json, another codebase version, no image feature
or video frames, an action of another meaning, episodes of several lengths, a data file missing
or holding other rows than the episodes say, an image that is no PNG of the feature's size) is
one :class:`~.bag_import.ImportError_` line naming the file (and episode, frame), and nothing
is written.
"""
from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np

from . import lerobot_format as fmt
from .bag_import import ImportError_

__all__ = ["import_lerobot"]


def _json(root: Path, name: str) -> dict:
    path = root / "meta" / name
    try:
        value = json.loads(path.read_text())
    except FileNotFoundError:
        raise ImportError_(f"{root} is no LeRobot dataset: no meta/{name}") from None
    except (OSError, ValueError) as exc:
        raise ImportError_(f"{path} is unreadable: {exc}") from None
    if not isinstance(value, dict):
        raise ImportError_(f"{path} holds no JSON object")
    return value


def _checked_info(root: Path) -> tuple[dict, str]:
    """info.json and the image feature's name, refused where HA cannot read them."""
    info = _json(root, "info.json")
    where = root / "meta" / "info.json"
    if info.get("codebase_version") != fmt.CODEBASE_VERSION:
        raise ImportError_(f"{where}: codebase_version {info.get('codebase_version')!r}; only "
                           f"LeRobot {fmt.CODEBASE_VERSION} datasets are read")
    features = info.get("features")
    if not isinstance(features, dict):
        raise ImportError_(f"{where} has no features")
    videos = sorted(k for k, f in features.items() if f.get("dtype") == "video")
    images = sorted(k for k, f in features.items() if f.get("dtype") == "image")
    key = fmt.IMAGE if fmt.IMAGE in images else images[0] if len(images) == 1 else None
    if key is None:
        why = (f"its frames are videos ({', '.join(videos)}); only image features are read"
               if videos else f"no single image feature ({', '.join(images) or 'none'})")
        raise ImportError_(f"{where}: {why}")
    shape = list(features[key].get("shape") or [])
    if len(shape) != 3 or shape[2] != 3 or shape[0] != shape[1]:
        raise ImportError_(f"{where}: {key} is {shape}; HA reads square RGB frames [H, H, 3]")
    action = features.get("action")
    if action is None:
        raise ImportError_(f"{where} has no action feature")
    if action.get("names") != fmt.ACTION_NAMES or list(action.get("shape", [])) != [6]:
        raise ImportError_(f"{where}: the action feature is {action.get('names')} "
                           f"{action.get('shape')}, not HA's (w, Δw) {fmt.ACTION_NAMES}: an "
                           f"action of another meaning")
    return info, key


def _meta(root: Path, info: dict, key: str, length: int, env: str, objects: int,
          shard_size: int) -> tuple[dict, bool]:
    """The dataset's meta.json and whether the ground truth is read back."""
    from ha_sim_bridge.dataset import FORMAT

    side = int(info["features"][key]["shape"][0])
    if (root / "meta" / "ha_dataset.json").exists():
        meta = _json(root, "ha_dataset.json")
        if meta.get("format") != FORMAT or meta.get("image_size") != side or meta.get(
                "episode_length") != length:
            raise ImportError_(f"{root / 'meta' / 'ha_dataset.json'} does not describe this "
                               f"dataset's frames ({side}x{side}, {length} per episode)")
        if all(name in info["features"] for name in fmt.TRUTH.values()):
            return meta, True
        return {**meta, "source": meta.get("source") or "lerobot"}, False  # none travelled
    if not env or not objects:
        raise ImportError_(f"{root} has no meta/ha_dataset.json to tell the env and object "
                           f"count; give --env and --objects")
    from .bag_import import BagImportConfig, _workspace

    return {"format": FORMAT, "env": env, "num_objects": int(objects), "episodes": 0,
            "episode_length": length, "image_size": side, "seed": 0, "shard_size": shard_size,
            **_workspace(env, objects, BagImportConfig()), "source": "lerobot"}, False


def _episodes(root: Path, info: dict) -> tuple[int, int]:
    """(episodes, frames per episode), from meta/episodes."""
    import pyarrow.parquet as pq

    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        raise ImportError_(f"{root} is no LeRobot dataset: no meta/episodes/*/*.parquet")
    try:
        lengths = [int(v) for f in files for v in pq.read_table(f, columns=["length"])[0]]
    except Exception as exc:  # noqa: BLE001 - pyarrow's many errors: the file is bad
        raise ImportError_(f"{files[0].parent}: unreadable episodes ({exc})") from None
    if len(set(lengths)) != 1:
        e = next(i for i, n in enumerate(lengths) if n != lengths[0])
        raise ImportError_(f"{root}: episode {e} has {lengths[e]} frames, episode 0 "
                           f"{lengths[0]}; an HA dataset holds episodes of one length")
    if lengths[0] < 2 or len(lengths) != info.get("total_episodes"):
        raise ImportError_(f"{root}: {len(lengths)} episodes of {lengths[0]} frames, info.json "
                           f"says {info.get('total_episodes')} episodes")
    return len(lengths), lengths[0]


def _image(data: bytes | None, side: int, where: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data or b"")) as img:
            if img.format != "PNG" or img.mode != "RGB" or img.size != (side, side):
                raise ValueError(f"a {img.format} {img.mode} {img.size[0]}x{img.size[1]}")
            return np.asarray(img)
    except (UnidentifiedImageError, ValueError, OSError) as exc:
        raise ImportError_(f"{where}: the image is no RGB PNG of {side}x{side} ({exc})") from None


def _rows(root: Path, info: dict, key: str, length: int, truth: bool):
    """Each data file's episodes as dicts of the HA layout, in order."""
    import pyarrow.parquet as pq

    side, expected = int(info["features"][key]["shape"][0]), 0
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise ImportError_(f"{root} is no LeRobot dataset: no data/chunk-*/file-*.parquet")
    for path in files:
        try:
            table = pq.read_table(path)
            frames = {name: table.column(name) for name in ("episode_index", "frame_index",
                                                            key, "action")}
        except Exception as exc:  # noqa: BLE001 - pyarrow's many errors: the file is bad
            raise ImportError_(f"{path}: unreadable frames ({exc})") from None
        episode = np.asarray(frames["episode_index"], np.int64)
        frame = np.asarray(frames["frame_index"], np.int64)
        n = len(episode) // length
        want = np.repeat(np.arange(expected, expected + n), length)
        if len(episode) % length or not (np.array_equal(episode, want) and np.array_equal(
                frame, np.tile(np.arange(length), n))):
            bad = next((i for i in range(len(episode)) if i >= len(want) or episode[i] != want[i]
                        or frame[i] != i % length), len(episode))
            raise ImportError_(f"{path}: row {bad} is not frame {bad % length} of episode "
                               f"{expected + bad // length} (episodes of {length} frames, "
                               f"in order)")
        images = np.stack([_image(v["bytes"], side, f"{path}: episode {episode[i]} frame "
                                                    f"{frame[i]}")
                           for i, v in enumerate(frames[key].to_pylist())])
        actions = _array(frames["action"], (len(episode), 6), np.float32)
        arrays = {"images": images.reshape(n, length, side, side, 3),
                  "actions": actions.reshape(n, length, 6)[:, :-1]}
        if truth:
            arrays |= _truth(table, info, n, length)
        expected += n
        yield path, arrays


def _array(column, shape: tuple, dtype) -> np.ndarray:
    """A (nested) list column as one array of ``shape``."""
    import pyarrow as pa

    values = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    while pa.types.is_list(values.type) or pa.types.is_fixed_size_list(values.type):
        values = values.flatten()
    return np.asarray(values, dtype).reshape(shape)


def _truth(table, info: dict, n: int, length: int) -> dict:
    features, out = info["features"], {}
    for key, name in fmt.TRUTH.items():
        ft = features[name]
        shape = [s for s in ft["shape"] if ft["shape"] != [1]]
        out[key] = _array(table.column(name), (n, length, *shape), ft["dtype"])
    out["moved"] = out["moved"][:, :-1]
    out["colors"], out["mesh_ids"] = out["colors"][:, 0], out["mesh_ids"][:, 0]
    return out


def import_lerobot(src: str | os.PathLike, out: str | os.PathLike, env: str = "",
                   objects: int = 0, shard_size: int = 250) -> tuple[object, str]:
    """Write the dataset of the LeRobot folder ``src`` to ``out`` (module doc); returns it opened
    and the line that says what was read."""
    from ha_sim_bridge.dataset import unlabelled_episode, write_dataset

    root = Path(src)
    if not root.is_dir():
        raise ImportError_(f"{root} is no LeRobot dataset directory")
    info, key = _checked_info(root)
    total, length = _episodes(root, info)
    meta, truth = _meta(root, info, key, length, env, objects, shard_size)
    meta = dict(meta, episodes=total)

    def episodes():
        done = 0
        for path, arrays in _rows(root, info, key, length, truth):
            for e in range(len(arrays["images"])):
                ep = {k: v[e] for k, v in arrays.items()}
                yield ep if truth else unlabelled_episode(ep["images"], ep["actions"],
                                                          meta["num_objects"])
            done += len(arrays["images"])
        if done != total:
            raise ImportError_(f"{root / 'data'} holds {done} episodes, meta/episodes {total}")

    ds = write_dataset(out, meta, episodes())
    return ds, (f"{total} episodes of {length} frames from LeRobot dataset {root} "
                f"({meta['env']}, {'with' if truth else 'without'} ground truth)")
