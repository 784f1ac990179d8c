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


@pytest.mark.parametrize("content, says", [
    (None, "No such file or directory"),
    (b"", "not an image file (PNG or JPEG)"),
    (bytes(range(256)) * 4, "not an image file (PNG or JPEG)"),
    (b"\x89PNG\r\n\x1a\n" + b"\0" * 40, ""),  # a PNG signature over garbage: the codec's line
])
def test_a_picture_that_cannot_be_read_is_one_line_naming_it(tmp_path, content, says):
    """Found by hand (issue 40's sweep): garbage given to ``ha perceive --image`` or
    ``submit_goal.py`` printed imageio's three lines advising ``pip install imageio[pyav]``."""
    from ha_msgs_py.files import read_image

    path = tmp_path / "goal.png"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(ValueError) as err:
        read_image(path)
    text = str(err.value)
    assert text.startswith(f"cannot read image {path}: ") and says in text
    assert "\n" not in text and "pip" not in text


def test_a_picture_reads_as_uint8(tmp_path):
    import imageio.v3 as iio
    import numpy as np

    from ha_msgs_py.files import read_image

    image = np.arange(4 * 4 * 3, dtype=np.uint8).reshape(4, 4, 3)
    iio.imwrite(tmp_path / "a.png", image)
    assert np.array_equal(read_image(tmp_path / "a.png"), image)
    iio.imwrite(tmp_path / "b.png", image[..., 0].astype(np.uint16) * 256)  # 16-bit grey
    with pytest.raises(ValueError, match="expected 8-bit colour, got uint16"):
        read_image(tmp_path / "b.png")
