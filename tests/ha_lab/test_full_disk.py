"""A full disk, and an --out that cannot be a directory, for every command that writes (issue 40,
item 7): one line naming the file (exit status 1 for a full disk), no file left half-written or
empty, no traceback."""
import builtins
import errno
import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ha_lab import cli

from cli_helpers import ha as _run

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _fill_the_disk_for(monkeypatch, name: str) -> None:
    """Every file whose name starts with ``name`` (a temporary beside it too) that is opened for
    writing through ``open`` or ``Path.open`` writes half of what it is given, then fails with
    ENOSPC: a disk that fills up under it, whichever writer holds it."""
    real = io.open

    class Full:
        def __init__(self, f):
            self._f = f

        def write(self, data):
            self._f.write(data[: len(data) // 2])
            self._f.flush()
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, key):
            return getattr(self._f, key)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self._f.close()

    def opened(file, mode="r", *args, **kwargs):
        f = real(file, mode, *args, **kwargs)
        writing = isinstance(file, (str, Path)) and any(c in mode for c in "wax+")
        return Full(f) if writing and Path(file).name.startswith(name) else f

    monkeypatch.setattr(builtins, "open", opened)
    monkeypatch.setattr(io, "open", opened)


def _full(command: str, path: Path) -> str:
    return f"ha {command}: error: disk full: [Errno 28] No space left on device: '{path}'"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Three 3-frame block-rearrange videos of 2 objects at 40 px (the pixel encoder's least)."""
    out = tmp_path_factory.mktemp("data") / "ds"
    assert cli.main(["data", "generate", "--env", "block-rearrange", "--episodes", "3",
                     "--objects", "2", "--length", "3", "--image-size", "40",
                     "--out", str(out)]) == 0
    return out


_EVAL = ("eval", "--env", "block-rearrange", "--method", "rand", "--episodes", 1, "--seeds", 1,
         "--objects", 2, "--workers", 1, "--no-progress")


@pytest.mark.parametrize("name", ["table.md", "results.json", "success_vs_objects.png"])
def test_ha_eval_on_a_full_disk_names_the_file_and_leaves_none_empty(name, tmp_path,
                                                                      monkeypatch, capsys):
    """The issue's: a 0-byte table.md and a line naming no file."""
    out = tmp_path / "ev"
    _fill_the_disk_for(monkeypatch, name)
    code, err = _run(capsys, *_EVAL, "--out", out)
    assert (code, err[-1:]) == (1, [_full("eval", out / name)])
    assert not (out / name).exists() and not list(out.glob("*.tmp"))


def test_ha_baseline_train_on_a_full_disk_names_the_file(data, tmp_path, monkeypatch, capsys):
    """Each file it writes is named (main named resume.pt and policy.pt, not log.csv); torch
    writes none of them itself any more (the issue saw its traceback here)."""
    out = tmp_path / "bc"
    argv = ("baseline", "train", "--method", "bc", "--data", data, "--out", out, "--steps", 2,
            "--save-every", 1, "--batch-size", 2, "--feature-size", 8)
    for name in ("resume.pt", "policy.pt", "log.csv", "command.txt"):
        _fill_the_disk_for(monkeypatch, name)
        code, err = _run(capsys, *argv)
        assert (code, err[-1:]) == (1, [_full("baseline", out / name)]), name
        monkeypatch.undo()
    assert _run(capsys, *argv)[0] == 0  # with room again, the same command trains


def test_ha_baseline_train_past_a_file_size_limit_is_one_line_not_a_traceback(data, tmp_path):
    """A write refused by the kernel itself (RLIMIT_FSIZE: EFBIG, whoever writes): the resume
    file of step 1 is larger than the limit."""
    out = tmp_path / "iql"
    code = ("import resource, sys\n"
            "resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))\n"
            "from ha_lab.cli import main\n"
            f"sys.exit(main(['baseline', 'train', '--method', 'iql', '--data', {str(data)!r}, "
            f"'--out', {str(out)!r}, '--steps', '2', '--save-every', '1', '--batch-size', '2', "
            f"'--feature-size', '8']))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    last = done.stderr.strip().splitlines()[-1]
    assert done.returncode == 2 and last == (f"ha baseline: error: [Errno 27] File too large: "
                                             f"'{out / 'resume.pt'}'")
    assert not (out / "resume.pt").exists()


def test_ha_graph_build_on_a_full_disk_names_the_file(data, tmp_path, monkeypatch, capsys):
    out = tmp_path / "g"
    for name in ("graph.npz", "graph.json"):
        _fill_the_disk_for(monkeypatch, name)
        code, err = _run(capsys, "graph", "build", "--env", "block-rearrange", "--data", data,
                         "--clusters", 4, "--out", out)
        assert (code, err[-1:]) == (1, [_full("graph", out / name)]), name
        monkeypatch.undo()
        assert not out.exists() and list(tmp_path.iterdir()) == []  # no staging left


def test_the_other_writers_on_a_full_disk_name_their_files(tmp_path, monkeypatch, capsys):
    import imageio.v3 as iio

    gif = tmp_path / "run.gif"
    _fill_the_disk_for(monkeypatch, gif.name)
    assert _run(capsys, "rollout", "--env", "block-rearrange", "--objects", 2, "--gif",
                gif) == (1, [_full("rollout", gif)])
    monkeypatch.undo()
    iio.imwrite(tmp_path / "in.png", np.zeros((32, 32, 3), np.uint8))
    png = tmp_path / "masks.png"
    _fill_the_disk_for(monkeypatch, png.name)
    assert _run(capsys, "perceive", "--env", "block-rearrange", "--image", tmp_path / "in.png",
                "--out", png) == (1, [_full("perceive", png)])
    monkeypatch.undo()
    assert not gif.exists() and not png.exists()


@pytest.mark.parametrize("command", [
    ("eval", "--env", "block-rearrange", "--method", "rand", "--episodes", "1", "--seeds", "1",
     "--objects", "2", "--workers", "1", "--no-progress", "--out"),
    ("train", "--env", "block-rearrange", "--data", "DATA", "--steps", "1", "--out"),
    ("graph", "build", "--env", "block-rearrange", "--data", "DATA", "--out"),
    ("baseline", "train", "--method", "bc", "--data", "DATA", "--steps", "1", "--out"),
])
def test_an_out_that_is_a_symlink_loop_is_named_as_one(command, data, tmp_path, capsys):
    """Not "[Errno 17] File exists" (the issue's)."""
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    argv = [str(data) if a == "DATA" else a for a in command]
    code, err = _run(capsys, *argv, tmp_path / "a")
    assert code == 2 and err[-1] == (f"ha {command[0]}: error: [Errno 40] Too many levels of "
                                     f"symbolic links: '{tmp_path / 'a'}'")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]


def test_an_out_that_is_a_file_or_a_dangling_link_says_so(tmp_path, capsys):
    from ha_msgs_py.files import make_dir

    (tmp_path / "file").write_text("mine")
    with pytest.raises(OSError, match=r"Not a directory \(a file is in the way\): '.*file'"):
        make_dir(tmp_path / "file")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    with pytest.raises(OSError, match=r"a symbolic link to .*nowhere, which does not exist"):
        make_dir(tmp_path / "dangling")
    assert make_dir(tmp_path / "x" / "y").is_dir()
