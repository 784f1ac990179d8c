"""Helpers of the bag tests (tests/ha_lab/test_bag_*.py, test_recorder_faults.py): a camera
topic and its images, and a real full disk (a tiny tmpfs in a namespace of its own)."""
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ha_msgs_py import qos

CAMERA = "/ha/camera/image"
TOPICS = [(CAMERA, "sensor_msgs/msg/Image", qos.CAMERA)]
HERE = str(Path(__file__).parent)


def image(i: int) -> bytes:
    """A 64x64 rgb8 image (12.3 kB of CDR) whose stamp says ``i``."""
    from rclpy.serialization import serialize_message

    from ha_msgs_py.codecs import image_to_msg

    return serialize_message(image_to_msg(np.full((64, 64, 3), i % 251, np.uint8), i))


def _unshare_ok() -> bool:
    return shutil.which("unshare") is not None and subprocess.run(
        ["unshare", "-rm", "true"], capture_output=True).returncode == 0


needs_unshare = pytest.mark.skipif(not _unshare_ok(),
                                   reason="needs unshare (user and mount namespaces)")


def in_small_disk(tmp_path, code: str, size: str = "64k") -> subprocess.CompletedProcess:
    """``code`` run by this Python in a namespace of its own where ``DISK`` (a str) is a tmpfs of
    ``size``: a real full disk (ENOSPC). ``bag_helpers`` is importable there."""
    disk = tmp_path / "disk"
    disk.mkdir()
    script = tmp_path / "script.py"
    script.write_text(f"import sys\nsys.path.insert(0, {HERE!r})\nDISK = {str(disk)!r}\n"
                      + textwrap.dedent(code))
    return subprocess.run(["unshare", "-rm", "sh", "-c",
                           f"mount -t tmpfs -o size={size} tmpfs {disk} && "
                           f"{sys.executable} {script}"],
                          capture_output=True, text=True, timeout=90, env=dict(os.environ),
                          stdin=subprocess.DEVNULL)
