"""A recorded dSLATE episode read the way Foxglove reads it (``mcap`` + ``mcap-ros2-support``):
schema names its panels know, ``ros2msg`` / ``cdr``, chunk indexes, every marker in the layout's
frame; the layout names only topics the bag holds; the bag holds ``/diagnostics`` and the slot
overlay at its default rate of a recorded run."""
import json
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ha_lab.cli.stack_config import RECORDED_OVERLAY_PERIOD, StackConfig
from ha_msgs_py import topics

pytestmark = [pytest.mark.timeout(240), pytest.mark.usefixtures("one_torch_thread")]
LAYOUT = Path(__file__).resolve().parents[2] / "src" / "ha_lab" / "viz" / "ha.foxglove.json"
#: what each Foxglove panel shows, by the ROS 2 schema name it reads
PANEL_SCHEMAS = {"Image": {"sensor_msgs/msg/Image"},
                 "3D": {"visualization_msgs/msg/MarkerArray"},
                 "DiagnosticSummary": {"diagnostic_msgs/msg/DiagnosticArray"}}
#: the ROS 2 message types of the bag: standard ones Foxglove's ROS 2 support decodes
KNOWN = {"sensor_msgs/msg/Image", "sensor_msgs/msg/PointCloud2", "std_msgs/msg/String",
         "geometry_msgs/msg/PoseArray", "diagnostic_msgs/msg/DiagnosticArray",
         "visualization_msgs/msg/MarkerArray", "visualization_msgs/msg/ImageMarker"}


def _layout_topics() -> dict[str, str]:
    """Each topic the layout names -> the kind of panel that names it."""
    config = json.loads(LAYOUT.read_text())["configById"]
    out = {}
    for panel, cfg in config.items():
        kind = panel.split("!")[0]
        for topic in [*cfg.get("topics", {}),
                      *(v for k, v in [*cfg.items(), *cfg.get("imageMode", {}).items()]
                        if k in ("imageTopic", "topicToRender", "topicPath"))]:
            out[topic] = kind
        for topic in cfg.get("imageMode", {}).get("annotations", {}):  # drawn over the image
            out[topic] = "annotations"
    return out


def _layout_frames() -> set[str]:
    config = json.loads(LAYOUT.read_text())["configById"]
    frames = set()
    for panel, cfg in config.items():
        if panel.startswith("3D!"):
            frames.add(cfg["followTf"])
            frames |= {layer["frameId"] for layer in cfg["layers"].values() if "frameId" in layer}
    return frames


@pytest.fixture(scope="module")
def foxglove(dslate_recording):
    """What Foxglove reads: the summary and every message decoded from its schema."""
    path, _ = dslate_recording
    (mcap,) = path.glob("*.mcap")
    with open(mcap, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        decoded = [(channel.topic, schema.name, msg)
                   for schema, channel, _, msg in reader.iter_decoded_messages()]
    return summary, decoded


def test_the_schemas_and_encodings_are_what_foxglove_decodes(foxglove):
    summary, decoded = foxglove
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {s.name for s in summary.schemas.values()} == KNOWN
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert summary.chunk_indexes and summary.statistics.message_count == len(decoded)
    assert sum(c.message_end_time >= c.message_start_time for c in summary.chunk_indexes) == len(
        summary.chunk_indexes)


def test_the_layout_names_only_topics_the_bag_holds_with_messages(foxglove):
    summary, decoded = foxglove
    counts = Counter(topic for topic, *_ in decoded)
    schema_of = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    for topic, kind in _layout_topics().items():
        assert counts[topic] > 0, f"the layout's {kind} panel shows {topic}, which is empty"
        if kind in PANEL_SCHEMAS:
            assert schema_of[topic] in PANEL_SCHEMAS[kind], (topic, schema_of[topic])
    # the Diagnostics panel's topic and the overlay, at its default rate of a recorded run
    assert counts["/" + topics.DIAGNOSTICS] > 0 and counts["/" + topics.SLOT_OVERLAY] > 0


def test_every_marker_is_in_the_layouts_frame(foxglove):
    _, decoded = foxglove
    frames = {m.header.frame_id for topic, _, msg in decoded if topic == "/" + topics.MARKERS
              for m in msg.markers}
    assert frames == _layout_frames() == {topics.TABLE_FRAME}


def test_a_recorded_run_draws_the_overlay_at_its_default_rate():
    recorded = StackConfig.of(entities="dslate", record="out/bags/x").node_configs()
    assert recorded["perception"].overlay_period == RECORDED_OVERLAY_PERIOD
    plain = StackConfig.of(entities="dslate").node_configs()
    assert plain["perception"].overlay_period == 0.0  # perception's own default: off


def test_every_annotation_is_stamped_like_a_camera_image_of_the_bag(foxglove):
    """What Foxglove's Image panel needs to draw the slot centres over the frame they belong
    to."""
    _, decoded = foxglove
    stamp = lambda m: m.header.stamp.sec * 10**9 + m.header.stamp.nanosec  # noqa: E731
    images = {stamp(m) for topic, _, m in decoded if topic == "/" + topics.CAMERA_IMAGE}
    marks = [m for topic, _, m in decoded if topic == "/" + topics.SLOT_ANNOTATIONS]
    assert marks and {stamp(m) for m in marks} <= images
    assert {m.header.frame_id for m in marks} == {topics.CAMERA_FRAME}
