"""Our bags against rosbag2's own (tests/data/rosbag2: a bag rosbag2's MCAP storage plugin wrote):
metadata.yaml and the MCAP records have the same structure (keys, value types, profile,
encodings, record kinds); our reader reads rosbag2's bag; rosbags, a second implementation,
reads ours."""
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Metadata, Schema, SummaryOffset
from mcap.stream_reader import StreamReader
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from ha_lab.bag import BagWriter, open_bag, read_bag
from ha_lab.bag_format import parse_metadata, parse_qos, qos_dict
from ha_msgs_py import qos
from ha_msgs_py.codecs import image_to_msg

ROSBAG2 = Path(__file__).resolve().parents[1] / "data" / "rosbag2" / \
    "bag_with_topics_and_service_events"
TOPICS = [("/ha/camera/image", "sensor_msgs/msg/Image", qos.CAMERA),
          ("/ha/entities/info", "std_msgs/msg/String", qos.LATCHED)]


@pytest.fixture(scope="module")
def ours(tmp_path_factory):
    path = tmp_path_factory.mktemp("fmt") / "ours"
    image = serialize_message(image_to_msg(np.full((64, 64, 3), 9, np.uint8), 5))
    with BagWriter(path, TOPICS, chunk_size=64 * 1024) as w:
        w.write("/ha/entities/info", serialize_message(String(data="{}")), 1_000)
        for i in range(14):  # three chunks of images: 6, 6 and 2
            w.write("/ha/camera/image", image, 2_000 + i)
    return path


def _shape(value):
    """The structure of a YAML value: keys and value types, first list item standing for all."""
    if isinstance(value, dict):
        return {k: _shape(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_shape(value[0])] if value else []
    return type(value).__name__


def _info(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def _records(bag: Path, emit_chunks: bool) -> list:
    (mcap,) = bag.glob("*.mcap")
    with open(mcap, "rb") as f:
        return list(StreamReader(f, emit_chunks=emit_chunks).records)


def test_metadata_yaml_has_rosbag2s_keys_and_types(ours):
    theirs, mine = _info(ROSBAG2), _info(ours)
    assert mine["version"] == 9 and theirs["version"] == 8  # the newest rosbag2 ships
    assert mine["ros_distro"] == "jazzy" and mine["storage_identifier"] == "mcap"
    # version 9 writes each topic's offered QoS profiles as a YAML list, version 8 as YAML text
    # of the same list (rosbag2_storage/yaml.hpp); the profiles' keys are the same
    (their_qos,) = parse_qos(theirs["topics_with_message_count"][0]["topic_metadata"].pop(
        "offered_qos_profiles"))
    for t in mine["topics_with_message_count"]:
        (profile,) = t["topic_metadata"].pop("offered_qos_profiles")
        assert _shape(profile) == _shape(their_qos)
    theirs["custom_data"] = mine["custom_data"]  # both ~ (null)
    assert _shape(mine) == _shape(theirs)
    assert mine["relative_file_paths"] == ["ours_0.mcap"]  # rosbag2's <bag>_<split>.mcap
    assert mine["message_count"] == 15 and mine["files"][0]["message_count"] == 15


def test_our_metadata_parses_as_rosbag2s_does(ours):
    meta = parse_metadata((ours / "metadata.yaml").read_text())
    assert [t.name for t in meta["topics"]] == [name for name, *_ in TOPICS]
    camera = meta["topics"][0]
    assert camera.offered_qos_profiles == [qos_dict(qos.CAMERA)]
    assert camera.offered_qos_profiles[0]["reliability"] == "best_effort"
    assert camera.type_description_hash.startswith("RIHS01_") and camera.message_count == 14
    # and rosbag2's version 8 numbers policies: the same profile reads back named
    (theirs,) = parse_metadata((ROSBAG2 / "metadata.yaml").read_text())["topics"][3:4]
    assert theirs.offered_qos_profiles[0]["durability"] == "volatile"  # 2 in version 8


def test_the_mcap_file_has_rosbag2s_profile_encodings_and_record_kinds(ours):
    def kinds(bag, chunks):
        return {type(r).__name__ for r in _records(bag, chunks)}

    assert kinds(ours, False) == kinds(ROSBAG2, False)  # what is in the file, chunks opened
    assert kinds(ours, True) == kinds(ROSBAG2, True)  # the records outside chunks
    assert "Chunk" in kinds(ours, True) and "MessageIndex" in kinds(ours, True)
    for bag in (ours, ROSBAG2):
        records = _records(bag, False)
        assert records[0].profile == "ros2"
        assert {s.encoding for s in records if isinstance(s, Schema)} == {"ros2msg"}
        channels = [c for c in records if isinstance(c, Channel)]
        assert {c.message_encoding for c in channels} == {"cdr"}
        assert {tuple(sorted(c.metadata)) for c in channels} == {
            ("offered_qos_profiles", "topic_type_hash")}
        for c in channels:  # rosbag2's QoS YAML, whichever version
            assert len(parse_qos(c.metadata["offered_qos_profiles"])) == 1
        # the "rosbag2" metadata record after the header and at the end, both the bag's
        # metadata with its keys
        meta = [m for m in records if isinstance(m, Metadata)]
        assert [m.name for m in meta] == ["rosbag2", "rosbag2"]
        for m in meta:
            assert set(m.metadata) == {"serialized_metadata"}
            assert set(yaml.safe_load(m.metadata["serialized_metadata"])) == set(_info(bag))
        offsets = {o.group_opcode for o in _records(bag, True) if isinstance(o, SummaryOffset)}
        assert offsets == {0x03, 0x04, 0x0B, 0x08, 0x0D}  # schemas, channels, stats, indexes
    assert yaml.safe_load([m for m in _records(ours, False) if isinstance(m, Metadata)][-1]
                          .metadata["serialized_metadata"])["ros_distro"] == "jazzy"
    chunks = [c for c in _records(ours, True) if isinstance(c, Chunk)]
    assert len(chunks) == 3 and all(c.uncompressed_crc for c in chunks)  # rosbag2's are 0
    assert {c.compression for c in chunks} == {""}  # rosbag2's default: none


def test_the_summary_indexes_every_chunk_and_its_crc_holds(ours):
    (mcap,) = ours.glob("*.mcap")
    with open(mcap, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert len(summary.chunk_indexes) == 3 and summary.statistics.message_count == 15
        assert sum(1 for _ in reader.iter_messages()) == 15
        assert len(list(reader.iter_metadata())) == 2


def test_our_reader_reads_rosbag2s_bag():
    bag = open_bag(ROSBAG2, report=None)
    assert bag.recovered is None and bag.version == 8
    counts = {name: t.message_count for name, t in bag.topics.items()}
    assert counts == {"/events/write_split": 0, "/test_service1/_service_event": 4,
                      "/test_service2/_service_event": 4, "/test_topic1": 1, "/test_topic2": 1}
    messages = list(read_bag(ROSBAG2, report=None))
    assert len(messages) == 10
    assert {m.msgtype for m in messages if m.topic == "/test_topic1"} == {"test_msgs/msg/Strings"}
    assert [m.t_ns for m in messages][:1] == [bag.start_ns]
    assert max(m.t_ns for m in messages) == bag.end_ns
    # the same bytes as the mcap library's own reader gives
    with open(ROSBAG2 / "bag_with_topics_and_service_events.mcap", "rb") as f:
        theirs = sorted((c.topic, m.log_time, m.data)
                        for _, c, m in make_reader(f).iter_messages())
    assert sorted((m.topic, m.t_ns, m.data) for m in messages) == theirs


def test_rosbags_reads_our_bag(ours):
    from rosbags.rosbag2 import Reader

    with Reader(ours) as reader:
        assert reader.message_count == 15
        assert {c.topic: c.msgcount for c in reader.connections} == {
            "/ha/camera/image": 14, "/ha/entities/info": 1}
        (camera,) = [c for c in reader.connections if c.topic == "/ha/camera/image"]
        assert camera.ext.offered_qos_profiles[0].reliability.name == "BEST_EFFORT"
        assert sum(1 for _ in reader.messages()) == 15
