"""Recording: an in-process episode into a rosbag2 bag (MCAP storage), read back with ours and
two independent readers (rosbags, and the mcap library with its ROS 2 decoder)."""
import os
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image

from ha_lab.bag import BagWriter, bag_counts, read_bag
from ha_lab.cli import main as ha_main
from ha_lab.cli.stack import run_stack
from ha_lab.cli.stack_config import StackConfig
from ha_lab.recorder import RecorderNode, message_class
from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import image_to_msg, msg_to_image, msg_to_status
from ha_msgs_py.errors import OperationError, UsageError
from ha_planner.shipped import default_graph_dir

pytestmark = pytest.mark.timeout(180)

GRAPH = str(default_graph_dir("block-rearrange", "oracle"))
RECORDED = {"/" + i.name for i in topics.RECORDED}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    bag = tmp_path_factory.mktemp("rec") / "episode"
    lines = []
    results = run_stack(StackConfig.of(objects=4, episodes=1, graph=GRAPH, in_process=True,
                                       record=str(bag)), report=lines.append)
    return bag, results, lines


def _mcap_messages(bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (path,) = bag.glob("*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(channel.topic, schema.name, decoded)
                for schema, channel, _, decoded in reader.iter_decoded_messages()]


def test_the_recorded_topics_are_every_topic_of_the_stack():
    assert {i.name for i in topics.RECORDED} == {
        i.name for i in topics.INTERFACE if i.qos != "service"}
    assert {topics.CAMERA_IMAGE, topics.ACTION, topics.EPISODE_STATUS, topics.DIAGNOSTICS} <= {
        i.name for i in topics.RECORDED}
    assert not any(i.name.startswith("/") for i in topics.RECORDED)  # a namespace's own


def test_an_episode_reads_back_with_rosbags_and_mcap_alike(recorded):
    bag, results, lines = recorded
    (status,) = results
    assert status.terminated and f"bag of {sum(bag_counts(bag).values())} messages" in lines[-1]
    assert sorted(p.name for p in bag.iterdir()) == ["episode_0.mcap", "metadata.yaml"]
    counts = bag_counts(bag)  # metadata.yaml
    assert set(counts) == RECORDED
    ours = list(read_bag(bag))
    assert Counter(m.topic for m in ours) == +Counter(counts)
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        via_rosbags = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    assert via_rosbags == [(m.topic, m.t_ns, m.data) for m in ours]
    via_mcap = _mcap_messages(bag)
    assert Counter(t for t, *_ in via_mcap) == +Counter(counts)
    # what one episode of `status.step` actions publishes, at least once each
    assert counts["/ha/action"] >= status.step and counts["/ha/camera/image"] >= status.step + 1
    assert counts["/ha/episode/status"] >= status.step + 1
    assert counts["/ha/goal/image"] >= 1 and counts["/ha/entities/info"] == 1
    assert counts["/diagnostics"] >= status.step  # the statuses again, for diagnostic tools
    # the bag holds CDR as serialize_message lays it out (the wire's bytes: only the alignment
    # padding, which no reader looks at, may differ), under the types published
    for m in ours:
        cls = message_class(m.msgtype)
        assert len(serialize_message(deserialize_message(m.data, cls))) == len(m.data), m.topic
    assert {(t, name) for t, name, _ in via_mcap} <= {("/" + i.name, i.type)
                                                       for i in topics.RECORDED}


def test_the_mcap_file_is_what_foxglove_and_ros2_bag_expect(recorded, ros):
    """A ROS 2 profile, ros2msg schemas and CDR messages; metadata.yaml names the MCAP storage and
    the message types' hashes that rclpy's publishers announce (``ros2 bag play`` checks them)."""
    import yaml
    from mcap.reader import make_reader

    bag, *_ = recorded
    (path,) = bag.glob("*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert reader.get_header().profile == "ros2"
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["version"] == 9
    assert meta["ros_distro"] == "jazzy"
    hashes = {t["topic_metadata"]["type"]: t["topic_metadata"]["type_description_hash"]
              for t in meta["topics_with_message_count"]}
    assert set(hashes) == {i.type for i in topics.RECORDED}
    for i, msgtype in enumerate(sorted(hashes)):
        name = f"hash_probe_{i}"
        ros.probe.create_publisher(message_class(msgtype), name, 1)
        (info,) = ros.probe.get_publishers_info_by_topic(name)
        assert str(info.topic_type_hash) == hashes[msgtype], msgtype


def test_the_recorded_images_and_final_status_decode(recorded):
    bag, (status,), _ = recorded
    cams = [m for m in read_bag(bag, [f"/{topics.CAMERA_IMAGE}"])]
    first = msg_to_image(deserialize_message(cams[0].data, Image))
    assert first.shape == (64, 64, 3) and first.dtype == np.uint8 and first.std() > 0
    decoded = [d for t, _, d in _mcap_messages(bag) if t == f"/{topics.CAMERA_IMAGE}"]
    assert (decoded[0].height, decoded[0].width, decoded[0].encoding) == (64, 64, "rgb8")
    assert np.array_equal(np.frombuffer(bytes(decoded[0].data), np.uint8).reshape(64, 64, 3),
                          first)
    last = [m for m in read_bag(bag, [f"/{topics.EPISODE_STATUS}"])][-1]
    assert msg_to_status(deserialize_message(last.data, DiagnosticArray)) == status
    last_mcap = [d for t, _, d in _mcap_messages(bag) if t == f"/{topics.EPISODE_STATUS}"][-1]
    values = {kv.key: kv.value for kv in last_mcap.status[0].values}
    assert (values["terminated"], int(values["step"])) == ("true", status.step)


def test_the_planner_drew_each_action_for_the_recorder(recorded):
    """The recorder subscribes to the markers, so the planner publishes them with each action."""
    from geometry_msgs.msg import PoseArray
    from visualization_msgs.msg import MarkerArray

    bag, (status,), _ = recorded
    counts = bag_counts(bag)
    assert counts["/ha/planner/markers"] == counts["/ha/action"] == status.step
    last_action = deserialize_message(
        list(read_bag(bag, ["/ha/action"]))[-1].data, PoseArray)
    last = deserialize_message(list(read_bag(bag, ["/ha/planner/markers"]))[-1].data, MarkerArray)
    by = {(m.ns, m.id): m for m in last.markers[1:]}
    assert len(by["entities", 0].points) == 4  # the objects; not the background
    assert len(by["goals", 0].points) == 4
    arrow = by["action", 0]
    assert [(p.x, p.y, p.z) for p in arrow.points] == [
        (p.position.x, p.position.y, p.position.z) for p in last_action.poses]
    assert by["action", 1].text in ("edge", "random", "path", "room")
    assert last.markers[1].header.stamp == last_action.header.stamp


def test_ha_demo_records_one_bag_per_object_count(tmp_path, capsys):
    rc = ha_main(["demo", "--entities", "oracle", "--objects", "3", "--episodes", "1",
                  "--in-process", "--graph", GRAPH, "--out", str(tmp_path / "out"),
                  "--record", str(tmp_path / "bags")])
    assert rc == 0
    bag = tmp_path / "bags" / "block-rearrange-3-objects"
    assert bag_counts(bag)["/ha/action"] >= 1
    assert str(bag) in capsys.readouterr().out
    # a second run into the same directory is refused in one line, nothing overwritten
    before = (bag / "metadata.yaml").read_bytes()
    rc = ha_main(["demo", "--entities", "oracle", "--objects", "3", "--episodes", "1",
                  "--in-process", "--graph", GRAPH, "--out", str(tmp_path / "out"),
                  "--record", str(tmp_path / "bags")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "exists already" in err[0] and str(bag) in err[0]
    assert (bag / "metadata.yaml").read_bytes() == before


def test_the_recorder_node_names_topics_in_its_namespace_and_closes_on_destroy(ros, tmp_path):
    niceness = os.nice(0)
    rec = ros.add(RecorderNode(context=ros.context, namespace="/cell1",
                               parameter_overrides=[Parameter("bag", value=str(tmp_path / "b"))]))
    assert rec.niceness is None and os.nice(0) == niceness  # not its own process: no nice
    assert set(rec.writer.counts) == {"/cell1" + t for t in RECORDED}
    pub = ros.probe.create_publisher(Image, "/cell1/" + topics.CAMERA_IMAGE, qos.CAMERA)
    ros.wait_for(lambda: rec.count_publishers(topics.CAMERA_IMAGE) > 0, what="discovery")
    msg = image_to_msg(np.full((8, 8, 3), 7, np.uint8), 5)

    def got() -> bool:
        pub.publish(msg)  # best effort: sent again until one arrives
        return rec.writer.counts["/cell1/ha/camera/image"] > 0

    ros.wait_for(got, what="a recorded image")
    ros.remove(rec)  # destroy_node finishes the bag
    (first, *_) = read_bag(tmp_path / "b")
    assert first.topic == "/cell1/ha/camera/image" and deserialize_message(first.data,
                                                                            Image) == msg


def test_bad_bags_are_refused_in_one_line(tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(UsageError, match="exists already"):
        BagWriter(tmp_path / "taken", [])
    with pytest.raises(OperationError, match="no rosbag2 bag"):
        list(read_bag(tmp_path / "taken"))
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "metadata.yaml").write_text("not: a bag\n")
    with pytest.raises(OperationError, match="bag .*bad"):
        bag_counts(tmp_path / "bad")


def test_the_recorder_process_lowers_its_own_priority_by_nice(tmp_path):
    code = ("import os, rclpy; from ha_lab.recorder import recorder_process; "
            "rclpy.init(args=['--ros-args', '-p', 'bag:=%s', '-p', 'nice:=3']); "
            "before = os.nice(0); n = recorder_process(); print(os.nice(0) - before); "
            "n.destroy_node(); rclpy.shutdown()" % (tmp_path / "b"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert int(out.stdout.split()[-1]) == min(3, 19 - os.nice(0))  # niceness stops at 19
