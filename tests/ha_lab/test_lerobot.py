"""LeRobot v3.0 out and in: ``ha data export --format lerobot`` and ``ha data import
--lerobot``. The round trip gives the same arrays byte for byte; the folder has the v3.0 layout
(read here with pyarrow alone, benchmarks/bench_lerobot_reader.py opens it with lerobot); every
kind of folder that cannot give a dataset is one line and writes nothing."""
import json
import shutil

import numpy as np
import pytest

from ha_lab import cli
from ha_lab.lerobot_format import ACTION_NAMES
from ha_sim_bridge.dataset import KEYS, OfflineDataset, generate

from cli_helpers import refused

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

pytestmark = pytest.mark.timeout(180)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """(dataset, its LeRobot export): 6 block-rearrange episodes in shards of 4."""
    root = tmp_path_factory.mktemp("lerobot")
    ds = generate("block-rearrange", root / "ds", episodes=6, num_objects=3, shard_size=4,
                  progress=False)
    assert cli.main(["data", "export", str(ds.root), "--format", "lerobot", "--out",
                     str(root / "lr")]) == 0
    return ds, root / "lr"


def test_export_then_import_gives_the_same_arrays_byte_for_byte(exported, tmp_path):
    ds, folder = exported
    assert cli.main(["data", "import", "--lerobot", str(folder), "--out",
                     str(tmp_path / "back")]) == 0
    back = OfflineDataset(tmp_path / "back")
    assert back.verify() == []
    assert (back.root / "meta.json").read_text() == (ds.root / "meta.json").read_text()
    a, b = ds.load(KEYS), back.load(KEYS)
    for key in KEYS:
        assert a[key].dtype == b[key].dtype and a[key].tobytes() == b[key].tobytes(), key


def test_the_folder_has_the_v3_layout(exported):
    ds, folder = exported
    info = json.loads((folder / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 1
    assert info["total_episodes"] == 6 and info["total_frames"] == 30
    assert info["features"]["observation.image"] == {
        "dtype": "image", "shape": [64, 64, 3], "names": ["height", "width", "channels"]}
    assert info["features"]["action"]["names"] == ACTION_NAMES
    files = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*.parquet"))
    assert files == ["data/chunk-000/file-000.parquet", "data/chunk-000/file-001.parquet",
                     "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet"]
    frames = pq.read_table(folder / "data/chunk-000/file-001.parquet")
    assert frames.num_rows == 10 and frames.column("index").to_pylist()[0] == 20
    assert set(info["features"]) == set(frames.column_names)
    import io

    from PIL import Image

    first = frames.column("observation.image")[0].as_py()
    image = np.asarray(Image.open(io.BytesIO(first["bytes"])))
    assert np.array_equal(image, ds.load(("images",), 4, 5)["images"][0, 0])
    episodes = pq.read_table(folder / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert episodes[5] | {"tasks": None} == {
        "episode_index": 5, "tasks": None, "length": 5, "data/chunk_index": 0,
        "data/file_index": 1, "dataset_from_index": 25, "dataset_to_index": 30,
        "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
    tasks = pq.read_table(folder / "meta/tasks.parquet")
    assert tasks.column("task_index").to_pylist() == [0]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    stats = json.loads((folder / "meta" / "stats.json").read_text())
    assert set(stats) == set(info["features"])
    assert np.asarray(stats["observation.image"]["mean"]).shape == (3, 1, 1)
    assert stats["action"]["count"] == [30] and len(stats["action"]["q50"]) == 6


def _rewrite(path, change):
    pq.write_table(change(pq.read_table(path)), path)


def _info(folder, change):
    path = folder / "meta" / "info.json"
    info = json.loads(path.read_text())
    change(info)
    path.write_text(json.dumps(info))


def _swap_rows(table):
    order = list(range(table.num_rows))
    order[1], order[2] = order[2], order[1]
    return table.take(order)


def _jpeg_frame(table):
    import io

    from PIL import Image

    out = io.BytesIO()
    Image.new("RGB", (64, 64)).save(out, format="JPEG")
    images = table.column("observation.image").to_pylist()
    images[3] = {"bytes": out.getvalue(), "path": None}
    i = table.column_names.index("observation.image")
    return table.set_column(i, "observation.image",
                            pa.array(images, table.schema.field(i).type))


def _nan_action(table):
    i = table.column_names.index("action")
    values = table.column("action").to_pylist()
    values[1] = [float("nan")] * 6
    return table.set_column(i, "action", pa.array(values, table.schema.field(i).type))


def _one_longer(table):
    lengths = table.column("length").to_pylist()
    lengths[2] = 6
    return table.set_column(table.column_names.index("length"), "length",
                            pa.array(lengths, pa.int64()))


EPISODES = "meta/episodes/chunk-000/file-000.parquet"
BROKEN = {
    "no info.json": (lambda f: (f / "meta" / "info.json").unlink(), [],
                     "is no LeRobot dataset: no meta/info.json"),
    "info.json no JSON": (lambda f: (f / "meta" / "info.json").write_text("{"), [],
                          "info.json is unreadable"),
    "v2.1": (lambda f: _info(f, lambda i: i.update(codebase_version="v2.1")), [],
             "codebase_version 'v2.1'; only LeRobot v3.0 datasets are read"),
    "video frames": (lambda f: _info(f, lambda i: i["features"]["observation.image"].update(
        dtype="video")), [], "its frames are videos (observation.image)"),
    "joint actions": (lambda f: _info(f, lambda i: i["features"]["action"].update(
        names=[f"joint_{j}" for j in range(6)])), [],
        "not HA's (w, Δw) ['pick_x', 'pick_y', 'pick_z', 'place_dx', 'place_dy', 'place_dz']"),
    "no action": (lambda f: _info(f, lambda i: i["features"].pop("action")), [],
                  "has no action feature"),
    "lengths differ": (lambda f: _rewrite(f / EPISODES, _one_longer), [],
                       "episode 2 has 6 frames, episode 0 5"),
    "episode count": (lambda f: _info(f, lambda i: i.update(total_episodes=7)), [],
                      "6 episodes of 5 frames, info.json says 7 episodes"),
    "a data file gone": (lambda f: (f / "data/chunk-000/file-001.parquet").unlink(), [],
                         "data holds 4 episodes, meta/episodes 6"),
    "rows out of order": (lambda f: _rewrite(f / "data/chunk-000/file-000.parquet",
                                             _swap_rows), [],
                          "file-000.parquet: row 1 is not frame 1 of episode 0"),
    "a JPEG frame": (lambda f: _rewrite(f / "data/chunk-000/file-000.parquet", _jpeg_frame), [],
                     "episode 0 frame 3: the image is no RGB PNG of 64x64"),
    "a NaN action": (lambda f: _rewrite(f / "data/chunk-000/file-000.parquet", _nan_action), [],
                     "ds/shard-00000.h5: 'actions' holds non-finite values (first at episode 0"),
    "no HA metadata": (lambda f: (f / "meta" / "ha_dataset.json").unlink(), [],
                       "has no meta/ha_dataset.json to tell the env and object count"),
    "another image size": (lambda f: _info(f, lambda i: i["features"]["observation.image"].update(
        shape=[32, 32, 3])), [], "does not describe this dataset's frames (32x32, 5 per"),
}


@pytest.mark.parametrize("kind", sorted(BROKEN))
def test_a_folder_that_cannot_give_a_dataset_is_one_line_and_nothing_is_written(
        capsys, exported, tmp_path, kind):
    change, extra, says = BROKEN[kind]
    folder = tmp_path / "lr"
    shutil.copytree(exported[1], folder)
    change(folder)
    code, line = refused(capsys, "data", "import", "--lerobot", folder, "--out",
                         tmp_path / "ds", *extra)
    assert code == 2 and line.startswith("ha data: error: ") and says in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lr"]  # nothing else, no staging


def test_a_folder_without_ha_metadata_imports_with_env_and_objects_and_no_truth(exported,
                                                                                tmp_path):
    ds, folder = exported
    shutil.copytree(folder, tmp_path / "lr")
    (tmp_path / "lr" / "meta" / "ha_dataset.json").unlink()
    assert cli.main(["data", "import", "--lerobot", str(tmp_path / "lr"), "--out",
                     str(tmp_path / "ds"), "--env", "block-rearrange", "--objects", "3"]) == 0
    back = OfflineDataset(tmp_path / "ds")
    assert back.meta["source"] == "lerobot" and len(back) == 6
    a, b = ds.load(("images", "actions")), back.load(("images", "actions", "segmentation"))
    assert np.array_equal(a["images"], b["images"]) and np.array_equal(a["actions"],
                                                                       b["actions"])
    assert np.all(b["segmentation"] == -1)


def test_an_export_into_a_folder_that_holds_files_is_refused(capsys, exported, tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "mine.txt").write_text("keep")
    code, line = refused(capsys, "data", "export", exported[0].root, "--format", "lerobot",
                         "--out", tmp_path / "out")
    assert code == 2 and line.endswith("out is not empty; export into a new directory")
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["mine.txt"]
