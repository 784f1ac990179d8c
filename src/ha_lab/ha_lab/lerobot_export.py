"""An offline dataset as a LeRobotDataset v3.0 folder: ``ha data export DATA --format lerobot
--out DIR`` (the layout: :mod:`.lerobot_format`).

Each HA shard becomes one data file (its episodes' frames, in order), written with pyarrow;
images are PNG (lossless). ``meta/stats.json`` is computed over an even sample of at most
:data:`STATS_FRAMES` frames (every frame of a smaller dataset), as LeRobot samples its image
statistics. The folder is written beside ``DIR`` and renamed into place once complete
(``ha_msgs_py.files.replace_dir``): a failure leaves nothing there.
"""
from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from ha_msgs_py.errors import UsageError
from ha_msgs_py.files import json_text, replace_dir

from . import lerobot_format as fmt

__all__ = ["STATS_FRAMES", "export_lerobot"]

#: the most frames stats.json is computed over
STATS_FRAMES = 5000


def _png(image: np.ndarray) -> bytes:
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(image).save(out, format="PNG")
    return out.getvalue()


def _column(pa, values: np.ndarray, shape: list[int]):
    """An arrow column of frames ``values [F, *shape]``: scalars plain, vectors fixed-size
    lists, arrays nested lists (``datasets``' Sequence and ArrayND)."""
    flat = pa.array(np.ascontiguousarray(values).reshape(-1))
    if shape == [1]:
        return flat
    if len(shape) == 1:
        return pa.FixedSizeListArray.from_arrays(flat, shape[0])
    column = flat
    for size in reversed(shape[1:]):
        column = pa.ListArray.from_arrays(np.arange(0, len(column) + 1, size, dtype=np.int32),
                                          column)
    return pa.ListArray.from_arrays(np.arange(0, len(column) + 1, shape[0], dtype=np.int32),
                                    column)


def _frames(arrays: dict, first_episode: int, first_index: int, fps: int) -> dict:
    """The frame-wise values of one shard's episodes (``[E, T, ...]`` -> ``[E * T, ...]``)."""
    e, t = arrays["images"].shape[:2]
    action = np.zeros((e, t, 6), np.float32)
    action[:, :-1] = arrays["actions"]
    moved = np.full((e, t), -1, np.int8)
    moved[:, :-1] = arrays["moved"]
    frame = np.tile(np.arange(t), e)
    out = {"action": action, fmt.TRUTH["moved"]: moved,
           "next.done": np.tile(np.arange(t) == t - 1, e),
           "timestamp": (frame / fps).astype(np.float32), "frame_index": frame,
           "episode_index": np.repeat(np.arange(first_episode, first_episode + e), t),
           "index": np.arange(first_index, first_index + e * t), "task_index": np.zeros(e * t)}
    for key in ("segmentation", "positions", "heights"):
        out[fmt.TRUTH[key]] = arrays[key]
    for key in ("colors", "mesh_ids"):  # per episode: repeated on each of its frames
        out[fmt.TRUTH[key]] = np.repeat(arrays[key][:, None], t, axis=1)
    return {k: v.reshape(e * t, *v.shape[2:]) if v.ndim > 1 and v.shape[:2] == (e, t) else v
            for k, v in out.items()}


def _table(pa, arrays: dict, features: dict, first_episode: int, first_index: int, fps: int):
    values = _frames(arrays, first_episode, first_index, fps)
    images = arrays["images"].reshape(-1, *arrays["images"].shape[2:])
    columns = {fmt.IMAGE: pa.StructArray.from_arrays(
        [pa.array([_png(i) for i in images], pa.binary()), pa.nulls(len(images), pa.string())],
        ["bytes", "path"])}
    for name, ft in features.items():
        if name != fmt.IMAGE:
            values[name] = np.asarray(values[name], dtype=ft["dtype"])
            columns[name] = _column(pa, values[name], ft["shape"])
    return pa.table(columns), values, images


def export_lerobot(data: str | os.PathLike, out: str | os.PathLike, fps: int = 1,
                   task: str | None = None) -> str:
    """Write the dataset at ``data`` to ``out`` (module doc); the line that says what."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ha_sim_bridge.dataset import KEYS, OfflineDataset

    ds = OfflineDataset(data)
    if Path(out).is_dir() and any(Path(out).iterdir()):
        raise UsageError(f"{out} is not empty; export into a new directory")
    meta, t = ds.meta, int(ds.meta["episode_length"])
    features = fmt.features(meta)
    task = task or f"{meta['env']}: rearrange the objects by pick-and-place"
    total, size = len(ds), int(meta["shard_size"])
    pick = set(np.linspace(0, total * t - 1, min(total * t, STATS_FRAMES)).round().astype(int))
    sample: dict[str, list] = {}

    def write(root: Path) -> None:
        rows = []
        for shard in range(ds.num_shards):
            lo, hi = shard * size, min(total, (shard + 1) * size)
            table, values, images = _table(pa, ds.load(KEYS, lo, hi), features, lo, lo * t, fps)
            path = root / fmt.data_path(shard)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path, compression="snappy")
            chosen = [i - lo * t for i in range(lo * t, hi * t) if i in pick]
            for name, v in [(fmt.IMAGE, images), *values.items()]:
                sample.setdefault(name, []).append(v[chosen])
            rows += [(e, shard) for e in range(lo, hi)]
        _meta_files(pa, pq, root, meta, features, rows, t, fps, task, sample)

    replace_dir(out, write, owned=())
    return (f"{total} episodes ({total * t} frames) of {ds.root} written as a LeRobot "
            f"{fmt.CODEBASE_VERSION} dataset in {out}")


def _meta_files(pa, pq, root: Path, meta: dict, features: dict, rows: list, t: int, fps: int,
                task: str, sample: dict) -> None:
    (root / "meta").mkdir()
    total = len(rows)
    info = {"codebase_version": fmt.CODEBASE_VERSION, "robot_type": None,
            "total_episodes": total, "total_frames": total * t, "total_tasks": 1,
            "chunks_size": fmt.CHUNKS_SIZE, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200, "fps": int(fps), "splits": {"train": f"0:{total}"},
            "data_path": fmt.DATA_PATH, "video_path": None, "features": features}
    for name, text in (("info.json", info), ("ha_dataset.json", meta)):
        (root / "meta" / name).write_text(json_text(text, root / "meta" / name, indent=2) + "\n")
    stats = {name: fmt.stats(np.concatenate(parts), image=name == fmt.IMAGE)
             for name, parts in sample.items()}
    path = root / "meta" / "stats.json"
    path.write_text(json_text(stats, path, indent=2) + "\n")
    episodes = pa.table({
        "episode_index": pa.array([e for e, _ in rows], pa.int64()),
        "tasks": pa.array([[task]] * total, pa.list_(pa.string())),
        "length": pa.array([t] * total, pa.int64()),
        "data/chunk_index": pa.array([s // fmt.CHUNKS_SIZE for _, s in rows], pa.int64()),
        "data/file_index": pa.array([s % fmt.CHUNKS_SIZE for _, s in rows], pa.int64()),
        "dataset_from_index": pa.array([e * t for e, _ in rows], pa.int64()),
        "dataset_to_index": pa.array([(e + 1) * t for e, _ in rows], pa.int64()),
        "meta/episodes/chunk_index": pa.array([0] * total, pa.int64()),
        "meta/episodes/file_index": pa.array([0] * total, pa.int64())})
    (root / fmt.EPISODES_PATH).parent.mkdir(parents=True)
    pq.write_table(episodes, root / fmt.EPISODES_PATH)
    pq.write_table(_tasks(pa, [task]), root / "meta" / "tasks.parquet")


def _tasks(pa, tasks: list[str]):
    """tasks.parquet as pandas writes a frame of ``task_index`` indexed by the task strings
    (LeRobot reads it with pandas and looks tasks up by that index)."""
    import json

    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                      "__index_level_0__": pa.array(tasks, pa.string())})
    pandas = {"index_columns": ["__index_level_0__"],
              "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                                  "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
              "columns": [{"name": "task_index", "field_name": "task_index",
                           "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
                          {"name": None, "field_name": "__index_level_0__",
                           "pandas_type": "unicode", "numpy_type": "object", "metadata": None}],
              "creator": {"library": "pyarrow", "version": pa.__version__},
              "pandas_version": "2.2.3"}
    return table.replace_schema_metadata({"pandas": json.dumps(pandas)})
