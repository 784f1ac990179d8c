"""A full disk (issue 28): an error naming the file, nothing half-written (the ``ha`` CLI's one
line and exit status 1 are tests/integration/test_bad_inputs.py's); and a graph directory
replaced as one unit, whenever the writer is killed."""
import errno

import pytest

from ha_msgs_py import files


def _full_disk(monkeypatch, after: int = 0):
    """Let ``after`` byte writes through, then fail each with ENOSPC once half of it is written."""
    seen = {"writes": 0}
    original = files._write_all

    def write_all(f, data):
        seen["writes"] += 1
        if seen["writes"] <= after:
            return original(f, data)
        f.write(data[: len(data) // 2])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(files, "_write_all", write_all)


def test_a_full_disk_names_the_target_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "a.bin"
    target.write_bytes(b"old")
    _full_disk(monkeypatch)
    with pytest.raises(OSError) as err:
        files.atomic_write_bytes(target, b"new contents")
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(target)
    assert str(err.value) == f"[Errno 28] No space left on device: '{target}'"
    assert target.read_bytes() == b"old" and not list(tmp_path.glob("*.tmp"))


def test_data_generate_on_a_full_disk_is_one_line_exit_1_and_a_rerun_finishes(
        tmp_path, monkeypatch, capsys):
    from ha_lab import cli
    from ha_sim_bridge.dataset import OfflineDataset

    ds = tmp_path / "ds"
    argv = ["data", "generate", "--env", "block-rearrange", "--episodes", "4", "--objects", "2",
            "--length", "2", "--shard-size", "2", "--image-size", "16", "--out", str(ds)]
    _full_disk(monkeypatch, after=1)  # the first shard fits, the second does not
    assert cli.main(argv) == 1
    err = [ln[ln.index("ha data:"):] for ln in capsys.readouterr().err.splitlines()
           if "error" in ln]  # after the progress bar's last frame
    assert err == [f"ha data: error: disk full: [Errno 28] No space left on device: "
                   f"'{ds / 'shard-00001.h5'}'"]
    assert sorted(p.name for p in ds.iterdir()) == ["meta.json", "shard-00000.h5"]
    monkeypatch.undo()
    assert cli.main(argv) == 0
    assert OfflineDataset(ds).verify() == [] and len(OfflineDataset(ds).load()["actions"]) == 4


def test_a_training_checkpoint_on_a_full_disk_is_an_oserror_naming_it(tmp_path, monkeypatch):
    import torch

    from ha_perception import checkpoint as ckpt

    good = tmp_path / "checkpoint.pt"
    ckpt.atomic_save({"w": torch.ones(3)}, good)
    _full_disk(monkeypatch)
    with pytest.raises(OSError) as err:  # not torch's RuntimeError
        ckpt.atomic_save({"w": torch.zeros(3)}, good)
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(good)
    monkeypatch.undo()
    assert torch.equal(ckpt.load_payload(good)["w"], torch.ones(3))  # the old one is intact
    assert not list(tmp_path.glob("*.tmp"))


def _graph(data: str):
    """The shipped block-rearrange oracle graph, its meta naming ``data``."""
    import dataclasses

    from ha_planner.graph_files import load_graph
    from ha_planner.shipped import default_graph_dir

    graph = load_graph(default_graph_dir("block-rearrange", "oracle"))
    return dataclasses.replace(graph, meta=dataclasses.replace(graph.meta, data=data))


def test_save_graph_replaces_a_graph_as_one_unit_whenever_it_is_killed(tmp_path, monkeypatch):
    from ha_planner.graph_files import load_graph, save_graph

    root = tmp_path / "g"
    old, new = _graph("old"), _graph("new")
    save_graph(old, root)
    renames = []
    original = files.os.rename

    def killed_on_the_second_rename_of_the_swap(src, dst):
        renames.append((src, dst))
        if len(renames) == 3:  # .partial -> .new, g -> .old, then killed before .new -> g
            raise KeyboardInterrupt
        return original(src, dst)

    monkeypatch.setattr(files.os, "rename", killed_on_the_second_rename_of_the_swap)
    with pytest.raises(KeyboardInterrupt):
        save_graph(new, root)
    monkeypatch.undo()
    assert not root.exists()
    assert load_graph(root).meta.data == "new"  # the complete new graph beside it
    save_graph(new, root)  # the next save tidies up
    assert load_graph(root).meta.data == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g"]

    def killed_while_writing(graph, where):
        (where / "graph.npz").write_bytes(b"half")
        raise KeyboardInterrupt

    import ha_planner.graph_files as graph_files

    monkeypatch.setattr(graph_files, "_write", killed_while_writing)
    with pytest.raises(KeyboardInterrupt):
        save_graph(old, root)
    assert load_graph(root).meta.data == "new"  # the old graph is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g"]


def test_save_graph_never_replaces_a_directory_holding_other_files(tmp_path):
    from ha_msgs_py.errors import UsageError
    from ha_planner.graph_files import save_graph

    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(UsageError, match=r"holds other files than graph.json, graph.npz "
                                         r"\(\['notes.txt'\]\); write into a new directory"):
        save_graph(_graph("x"), tmp_path)
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_ha_train_on_a_full_disk_is_one_line_exit_1_naming_the_checkpoint(
        tmp_path, monkeypatch, capsys):
    from ha_lab import cli
    from ha_sim_bridge.dataset import generate

    data = tmp_path / "block-rearrange-2"
    generate("block-rearrange", data, episodes=4, num_objects=2, episode_length=3, image_size=32,
             progress=False)
    run = tmp_path / "run"
    _full_disk(monkeypatch)  # config.json fits (text), the first checkpoint does not
    code = cli.main(["train", "--env", "block-rearrange", "--data", str(data), "--out", str(run),
                     "--steps", "1", "--batch-size", "2", "--eval-episodes", "2", "--threads", "1",
                     "--no-progress"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 1 and err[-1] == (f"ha train: error: disk full: [Errno 28] No space left on "
                                     f"device: '{run / 'checkpoint.pt'}'")
    assert not (run / "checkpoint.pt").exists() and not (run / "model.pt").exists()
    assert not list(run.glob("*.tmp"))


def test_data_generate_on_a_full_disk_exits_1_in_its_own_process_without_a_crash(tmp_path):
    """The process ends normally (exit status 1, not a signal): no HDF5 file is left open at
    exit."""
    import subprocess
    import sys

    out = str(tmp_path / "d")
    code = (
        "import errno, sys\n"
        "from ha_msgs_py import files\n"
        "def full(f, data):\n"
        "    f.write(data[:10])\n"
        "    raise OSError(errno.ENOSPC, 'No space left on device')\n"
        "files._write_all = full\n"
        "from ha_lab.cli import main\n"
        f"sys.exit(main(['data', 'generate', '--env', 'block-rearrange', '--episodes', '2', "
        f"'--objects', '2', '--length', '2', '--image-size', '16', '--out', {out!r}]))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 1, done.stderr[-2000:]
    assert "disk full: [Errno 28] No space left on device: " in done.stderr
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["meta.json"]
