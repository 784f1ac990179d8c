"""atomic_write when the writer fails before making its temporary file: the writer's own error
comes through (not a missing-file error from the clean-up), and nothing is left behind."""
from __future__ import annotations

import pytest

from ha_msgs_py.files import atomic_write


class WriterBroke(RuntimeError):
    pass


def test_a_writer_that_fails_before_writing_raises_its_own_error(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("old")

    def write(tmp):
        raise WriterBroke("no disk")

    with pytest.raises(WriterBroke, match="no disk"):
        atomic_write(target, write)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_the_temporary_file_sits_beside_the_target_and_ends_in_tmp(tmp_path):
    seen = []
    atomic_write(tmp_path / "a.npz", lambda tmp: (seen.append(tmp), tmp.write_bytes(b"x")))
    (tmp,) = seen
    assert tmp.parent == tmp_path and tmp.name.startswith("a.npz.") and tmp.name.endswith(".tmp")
    assert not tmp.exists() and (tmp_path / "a.npz").read_bytes() == b"x"
