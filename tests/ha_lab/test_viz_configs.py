"""The shipped RViz2 config and Foxglove layout parse, and name only HA's topics, with the QoS and
message types those topics have."""
import json
from pathlib import Path

import pytest
import yaml

from ha_msgs_py import qos, topics

VIZ = Path(__file__).resolve().parents[2] / "src" / "ha_lab" / "viz"
#: resolved name (no namespace) -> the topic's Interface row
TOPICS = {"/" + i.name: i for i in topics.INTERFACE if i.qos != "service"}
#: the RViz display class -> the message type it shows
RVIZ_TYPES = {"rviz_default_plugins/MarkerArray": "visualization_msgs/msg/MarkerArray",
              "rviz_default_plugins/Image": "sensor_msgs/msg/Image"}


def _rviz_displays():
    cfg = yaml.safe_load((VIZ / "ha.rviz").read_text())
    assert cfg["Visualization Manager"]["Global Options"]["Fixed Frame"] == topics.TABLE_FRAME
    return [d for d in cfg["Visualization Manager"]["Displays"] if "Topic" in d]


def test_the_rviz_config_subscribes_each_topic_as_it_is_published():
    displays = _rviz_displays()
    assert {d["Topic"]["Value"] for d in displays} >= {"/" + topics.MARKERS,
                                                       "/" + topics.SLOT_OVERLAY}
    for d in displays:
        item = TOPICS.get(d["Topic"]["Value"])
        assert item is not None, f"{d['Name']}: {d['Topic']['Value']} is none of HA's topics"
        assert RVIZ_TYPES[d["Class"]] == item.type, d["Name"]
        profile = qos.qos_for(item.name)
        # what RViz asks for must be what the publisher offers (else nothing arrives)
        assert d["Topic"]["Reliability Policy"].upper().replace(" ", "_") \
            == profile.reliability.name, d["Name"]
        assert d["Topic"]["Durability Policy"].upper().replace(" ", "_") \
            == profile.durability.name, d["Name"]


def _strings(node, key=None):
    """Every (key, string value) and every dict key in a JSON tree."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield "<key>", k
            yield from _strings(v, k)
    elif isinstance(node, list):
        for v in node:
            yield from _strings(v, key)
    elif isinstance(node, str):
        yield key, node


def test_the_foxglove_layout_names_only_ha_topics_and_its_own_panels():
    layout = json.loads((VIZ / "ha.foxglove.json").read_text())
    named = {v for k, v in _strings(layout["configById"]) if v.startswith("/")}
    assert named, "the layout names no topic"
    unknown = named - set(TOPICS)
    assert not unknown, f"not HA's topics: {sorted(unknown)}"
    assert {"/" + topics.MARKERS, "/" + topics.SLOT_OVERLAY, "/" + topics.DIAGNOSTICS} <= named
    panels = {v for k, v in _strings(layout["layout"]) if k in ("first", "second")}
    assert panels == set(layout["configById"])  # each panel placed, no placement of a stray one


@pytest.mark.parametrize("name", ["ha.rviz", "ha.foxglove.json"])
def test_the_configs_are_installed_by_setup_py(name):
    setup = (VIZ.parent / "setup.py").read_text()
    assert f'"viz/{name}"' in setup
