"""Bags that survive a crash (issue 40): a recording killed with SIGKILL, a bag cut short, a bag
without metadata.yaml are read up to their last complete chunk, with one line that says what
was recovered; flipped bytes in a chunk are refused by file and offset; a full disk stops the
writer at once, naming the file, and leaves what was written readable."""
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from bag_helpers import CAMERA, HERE, TOPICS, image, in_small_disk, needs_unshare
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image

from ha_lab.bag import BagWriter, bag_counts, read_bag
from ha_lab.cli import main as ha_main
from ha_msgs_py.errors import OperationError, UsageError

pytestmark = pytest.mark.timeout(120)
#: a 64x64 rgb8 image is 12.3 kB: the default 256 KiB chunk holds 22 of them
PER_CHUNK = 256 * 1024 // 12_000 + 1

def _stamps(messages) -> list[int]:
    return [deserialize_message(m.data, Image).header.stamp.nanosec for m in messages]


@pytest.fixture
def whole(tmp_path):
    """A finished bag of 60 images (three chunks)."""
    path = tmp_path / "whole"
    with BagWriter(path, TOPICS) as w:
        for i in range(60):
            w.write(CAMERA, image(i), 10**9 + i)
    return path


def _killed(tmp_path, body: str) -> Path:
    """A bag written by a process that SIGKILLs itself after ``body`` (writer ``w``)."""
    bag = tmp_path / "killed"
    code = textwrap.dedent(f"""
        import os, signal, time, sys
        sys.path.insert(0, {HERE!r})
        from bag_helpers import TOPICS, CAMERA, image
        from ha_lab.bag import BagWriter
        w = BagWriter({str(bag)!r}, TOPICS)
    """) + textwrap.dedent(body) + "os.kill(os.getpid(), signal.SIGKILL)\n"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert not (bag / "metadata.yaml").exists()
    return bag


def test_a_killed_recording_loses_at_most_its_open_chunk(tmp_path):
    bag = _killed(tmp_path, "for i in range(200): w.write(CAMERA, image(i), 10**9 + i)\n")
    lines = []
    got = list(read_bag(bag, report=lines.append))
    # a prefix of what was written, short of it by at most the open chunk
    assert _stamps(got) == list(range(len(got))) and 200 - PER_CHUNK <= len(got) < 200
    (line,) = lines
    assert line.startswith(f"bag {bag}: recovered {len(got)} messages from killed_0.mcap (no "
                           f"footer: ") and "metadata rebuilt from the MCAP file" in line
    assert bag_counts(bag, report=None) == {CAMERA: len(got)}


def test_a_killed_recording_keeps_what_came_a_chunk_age_before(tmp_path):
    """Few messages never fill a chunk: a chunk older than chunk_age closes at the next write
    (or the recorder's timer), so a crash loses at most about that long."""
    bag = _killed(tmp_path, """
        w.chunk_age = 0.2
        for i in range(3): w.write(CAMERA, image(i), 10**9 + i)
        time.sleep(0.25)  # the crash comes later than chunk_age
        w.write(CAMERA, image(3), 10**9 + 3)
    """)
    assert _stamps(read_bag(bag, report=None)) == [0, 1, 2, 3]


def test_a_bag_cut_short_by_100_bytes_reads_to_its_last_chunk(whole, capsys):
    (mcap,) = whole.glob("*.mcap")
    os.truncate(mcap, mcap.stat().st_size - 100)  # the footer and part of the summary
    assert _stamps(read_bag(whole)) == list(range(60))  # every chunk is there
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"bag {whole}: recovered 60 messages from whole_0.mcap (no footer: its data "
                   f"section is whole); metadata.yaml counts 60 messages: metadata rebuilt "
                   f"from the MCAP file"]



def test_a_bag_cut_inside_its_last_chunk_reads_the_chunks_before(whole, capsys):
    (mcap,) = whole.glob("*.mcap")
    first, second, third = _chunks(whole)
    os.truncate(mcap, third.chunk_start_offset + 1000)
    # the images of the first two chunks (receive times 1e9 + i)
    assert _stamps(read_bag(whole)) == list(range(second.message_end_time - 10**9 + 1))
    err = capsys.readouterr().err
    assert "(no footer: its last 1000 bytes, an unfinished record, dropped)" in err


def _chunks(bag: Path) -> list:
    (mcap,) = bag.glob("*.mcap")
    with open(mcap, "rb") as f:
        return make_reader(f).get_summary().chunk_indexes


def test_flipped_bytes_in_a_chunk_are_refused_by_file_and_offset(whole, capsys):
    (mcap,) = whole.glob("*.mcap")
    second = _chunks(whole)[1].chunk_start_offset
    data = bytearray(mcap.read_bytes())
    for at in range(second + 5000, second + 5004):
        data[at] ^= 0xFF
    mcap.write_bytes(bytes(data))
    expected = f"whole_0.mcap: the chunk at byte {second} is corrupt (CRC "
    with pytest.raises(OperationError, match=re.escape(expected)):
        list(read_bag(whole))
    # ha replay says so in one line, and so does ha bag play
    assert ha_main(["replay", str(whole), "--timeout", "5"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert expected in line and line.startswith("ha replay: error: bag ")
    # an unfinished bag with that chunk: refused all the same (not taken for the crash's tail)
    os.truncate(mcap, mcap.stat().st_size - 100)
    (whole / "metadata.yaml").unlink()
    with pytest.raises(OperationError, match=re.escape(expected)):
        bag_counts(whole)


def test_a_bag_without_metadata_yaml_is_rebuilt_from_its_mcap_file(whole, capsys):
    before = bag_counts(whole)
    (whole / "metadata.yaml").unlink()
    assert bag_counts(whole) == before
    assert _stamps(read_bag(whole, report=None)) == list(range(60))
    (line, *_) = capsys.readouterr().err.strip().splitlines()
    assert line == (f"bag {whole}: recovered 60 messages from whole_0.mcap; no metadata.yaml: "
                    f"metadata rebuilt from the MCAP file")
    assert ha_main(["bag", "info", str(whole)]) == 0
    out, err = capsys.readouterr()
    assert "Messages:          60\n" in out and "ROS Distro:        jazzy" in out
    assert err.strip() == line


def test_an_empty_or_foreign_file_is_refused_in_one_line(tmp_path):
    bag = tmp_path / "b"
    bag.mkdir()
    (bag / "b_0.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(OperationError, match="b_0.mcap is no MCAP file"):
        bag_counts(bag)


@needs_unshare
def test_a_full_disk_stops_the_writer_at_once_naming_the_file(tmp_path):
    proc = in_small_disk(tmp_path, """
        import json
        from bag_helpers import TOPICS, CAMERA, image
        from ha_lab.bag import BagWriter, read_bag
        w, n, out = BagWriter(DISK + "/bag", TOPICS, chunk_size=20_000), 0, {}
        try:
            while True:
                w.write(CAMERA, image(n), 10**9 + n)
                n += 1
        except OSError as exc:
            out["error"] = [exc.errno, exc.filename]
        try:
            w.write(CAMERA, image(n), 10**9 + n)
        except OSError as exc:
            out["again"] = exc.filename
        w.close()  # does nothing more
        lines = []
        out["read"] = len(list(read_bag(DISK + "/bag", report=lines.append)))
        out["written"], out["lines"] = n, lines
        print(json.dumps(out))
    """)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    mcap = str(tmp_path / "disk" / "bag" / "bag_0.mcap")
    assert out["error"] == [28, mcap] and out["again"] == mcap  # ENOSPC, the file named
    assert 0 < out["read"] <= out["written"]  # what was written before stays readable
    assert len(out["lines"]) == 1 and f"recovered {out['read']} messages" in out["lines"][0]


def test_a_bag_path_that_cannot_be_made_is_one_line_and_leaves_nothing(tmp_path):
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    with pytest.raises(UsageError, match="cannot create it: Too many levels of symbolic links"):
        BagWriter(tmp_path / "a" / "bag", TOPICS)
    with pytest.raises(UsageError, match="cannot create it: File name too long"):
        BagWriter(tmp_path / ("x" * 300), TOPICS)
    # the directory name fits, the MCAP file's (<name>_0.mcap) does not: nothing is left
    with pytest.raises(UsageError, match="cannot create it: File name too long"):
        BagWriter(tmp_path / ("y" * 250), TOPICS)
    assert not (tmp_path / ("y" * 250)).exists()
    (tmp_path / "file").write_text("")
    with pytest.raises(UsageError, match="cannot create it: Not a directory"):
        BagWriter(tmp_path / "file" / "bag", TOPICS)
