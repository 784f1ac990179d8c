"""``ha view``: every recorded topic onto a Foxglove channel of its name (cdr, its ros2msg
schema), checked through a Foxglove MCAP sink read back with the mcap ROS 2 decoder; the
WebSocket server starts and stops; without the foxglove-sdk extra ``ha view`` is one line."""
import sys

import pytest
from diagnostic_msgs.msg import DiagnosticArray

from ha_lab.cli import main as ha_main
from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import EpisodeStatus, msg_to_status, status_to_msg

pytestmark = pytest.mark.timeout(120)


def _status() -> EpisodeStatus:
    return EpisodeStatus("block-rearrange", 3, 1, 8, "task", 20, 10, "moved", False, False,
                         objects=4)


def test_the_viewer_forwards_every_topic_as_cdr_with_its_ros2msg_schema(ros, tmp_path):
    foxglove = pytest.importorskip("foxglove", reason="the foxglove-sdk extra (ha_lab[view])")
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from ha_lab.viewer import ViewerNode

    context = foxglove.Context()
    sink = foxglove.open_mcap(str(tmp_path / "view.mcap"), context=context)
    viewer = ros.add(ViewerNode(foxglove_context=context, context=ros.context))
    assert set(viewer.channels) == {"/" + i.name for i in topics.RECORDED}
    pub = ros.probe.create_publisher(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
    pub.publish(status_to_msg(_status(), 123))
    ros.wait_for(lambda: viewer.counts["/" + topics.EPISODE_STATUS], what="the forwarded status")
    sink.close()
    with open(tmp_path / "view.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages(topics=["/" + topics.EPISODE_STATUS]))
    ((schema, channel, _, msg),) = decoded
    assert (schema.name, schema.encoding, channel.message_encoding) == (
        "diagnostic_msgs/msg/DiagnosticArray", "ros2msg", "cdr")
    assert msg_to_status(msg) == _status()


def test_the_websocket_server_starts_on_a_free_port_and_stops():
    foxglove = pytest.importorskip("foxglove", reason="the foxglove-sdk extra (ha_lab[view])")
    server = foxglove.start_server(name="ha-test", host="127.0.0.1", port=0)
    try:
        assert server.port > 0
    finally:
        server.stop()


def test_without_the_extra_ha_view_is_one_line(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove raises ImportError
    assert ha_main(["view", "--port", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["ha view: error: ha view needs foxglove-sdk, an optional extra: pip install "
                   "'ha_lab[view]' (or pip install foxglove-sdk)"]
