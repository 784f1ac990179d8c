"""ha_msgs_py: topic table, QoS, and numpy <-> message codecs (round trips and bad input)."""
import array
import math

import numpy as np
import pytest
from sensor_msgs.msg import Image

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import (
    EpisodeStatus,
    action_from_json,
    action_to_json,
    action_to_msg,
    entities_to_msg,
    image_to_msg,
    msg_to_action,
    msg_to_entities,
    msg_to_image,
    msg_to_status,
    stamp_ns,
    status_to_msg,
    time_msg,
)
from ha_msgs_py.entities import Entities
from ha_msgs_py.errors import CodecError

RNG = np.random.default_rng(0)


def _entities(k=6, dz=11, ds=4, n=256) -> Entities:
    return Entities(RNG.normal(size=(k, dz)), RNG.normal(size=(k, ds)), RNG.uniform(size=(k, n)))


def test_interface_table_is_consistent():
    names = [i.name for i in topics.INTERFACE]
    assert len(names) == len(set(names)) and all(not n.startswith("/") for n in names)
    for item in topics.INTERFACE:
        if item.qos != "service":
            assert qos.qos_for(item.name) is getattr(qos, item.qos)
    assert (qos.LATCHED.durability.name == "TRANSIENT_LOCAL"
            and qos.CAMERA.reliability.name == "BEST_EFFORT")
    with pytest.raises(KeyError):
        qos.qos_for("nope")


def test_stamps_round_trip():
    ns = 1_700_000_000_123_456_789
    assert stamp_ns(time_msg(ns)) == ns
    with pytest.raises(CodecError):
        time_msg(-1)


def test_image_round_trip_and_padding():
    img = RNG.integers(0, 256, size=(64, 48, 3), dtype=np.uint8)
    msg = image_to_msg(img, 42)
    assert (msg.encoding, msg.step, stamp_ns(msg),
            msg.header.frame_id) == ("rgb8", 144, 42, topics.CAMERA_FRAME)
    out = msg_to_image(msg, expected_size=(64, 48))
    assert np.array_equal(out, img) and out.flags.writeable
    # a padded row (step > width * 3) and bgr8 are read correctly
    padded = Image(height=2, width=1, encoding="bgr8", step=4)
    padded.data = array.array("B", [1, 2, 3, 0, 4, 5, 6, 0])
    assert msg_to_image(padded).tolist() == [[[3, 2, 1]], [[6, 5, 4]]]


@pytest.mark.parametrize("mutate, match", [
    (lambda m: setattr(m, "encoding", "mono8"), "encoding"),
    (lambda m: setattr(m, "height", 0), "empty"),
    (lambda m: setattr(m, "data", array.array("B")), "bytes"),
    (lambda m: setattr(m, "step", 3), "step"),
    (lambda m: setattr(m, "height", 9), "bytes"),
])
def test_image_decoder_rejects(mutate, match):
    msg = image_to_msg(np.zeros((8, 8, 3), np.uint8), 1)
    mutate(msg)
    with pytest.raises(CodecError, match=match):
        msg_to_image(msg)


def test_image_wrong_size_and_bad_arrays():
    msg = image_to_msg(np.zeros((8, 8, 3), np.uint8), 1)
    with pytest.raises(CodecError, match="expected 64x64"):
        msg_to_image(msg, expected_size=(64, 64))
    for bad in (np.zeros((8, 8), np.uint8), np.zeros((8, 8, 3), np.float32),
                np.zeros((0, 8, 3), np.uint8)):
        with pytest.raises(CodecError):
            image_to_msg(bad, 1)


def test_entities_round_trip_keeps_stamp_and_layout():
    ent = _entities()
    msg = entities_to_msg(ent, 7, frame_id="camera")
    assert (stamp_ns(msg), msg.width, msg.point_step) == (7, 6, 4 * (3 + 11 + 4 + 256))
    assert [(f.name, f.count) for f in msg.fields] == [
        ("x", 1), ("y", 1), ("z", 1), ("identity", 11), ("state", 4), ("attn", 256)]
    out = msg_to_entities(msg)
    for a, b in ((out.z, ent.z), (out.s, ent.s), (out.attn, ent.attn)):
        assert np.array_equal(a, b)
    with pytest.raises(CodecError, match="unbatched"):
        entities_to_msg(Entities.stack([ent, ent]), 1)


def test_entities_decoder_rejects_bad_buffers():
    msg = entities_to_msg(_entities(k=3, dz=2, ds=2, n=4), 1)
    short = entities_to_msg(_entities(k=3, dz=2, ds=2, n=4), 1)
    short.data = short.data[:-4]
    with pytest.raises(CodecError, match="bytes"):
        msg_to_entities(short)
    renamed = entities_to_msg(_entities(k=3, dz=2, ds=2, n=4), 1)
    renamed.fields[3].name = "z"  # the identity under its old name: no coordinate
    with pytest.raises(CodecError, match="fields"):
        msg_to_entities(renamed)
    nan = np.frombuffer(msg.data, np.float32).copy()
    nan[5] = np.nan
    msg.data = array.array("B", nan.tobytes())
    with pytest.raises(CodecError, match="non-finite"):
        msg_to_entities(msg)


def test_action_round_trip_and_rejects():
    a = np.array([0.05, -0.15, 0.04, 0.1, 0.2, 0.0], np.float32)
    msg = action_to_msg(a, 99)
    assert stamp_ns(msg) == 99 and msg.header.frame_id == topics.TABLE_FRAME
    assert np.allclose([msg.poses[1].position.x, msg.poses[1].position.y], [0.15, 0.05])
    assert np.allclose(msg_to_action(msg), a)
    with pytest.raises(CodecError, match="frame"):
        msg_to_action(action_to_msg(a, 1, frame_id="world"))
    one = action_to_msg(a, 1)
    one.poses.pop()
    with pytest.raises(CodecError, match="exactly 2"):
        msg_to_action(one)
    nan = action_to_msg(a, 1)
    nan.poses[0].position.x = math.nan
    with pytest.raises(CodecError, match="non-finite"):
        msg_to_action(nan)
    with pytest.raises(CodecError):
        action_to_msg(np.array([np.inf, 0, 0, 0, 0, 0]), 1)


def test_action_json_round_trip():
    a = np.arange(6, dtype=np.float32) / 10
    text = action_to_json(a, 5, 3, constraint=2)
    out, body = action_from_json(text)
    assert np.allclose(out, a) and body["constraint"] == 2 and body["observation_stamp_ns"] == 5
    bad_value = '{"action": [1, 2, 3, 4, 5, "x"], "observation_stamp_ns": 1, "goal_stamp_ns": 1}'
    for bad in ("{", '{"action": [1, 2]}', bad_value):
        with pytest.raises(CodecError):
            action_from_json(bad)


def test_status_round_trip_task_and_external():
    task = EpisodeStatus("block-rearrange", 3, 2, 10, "task", 11, 10, "moved", False, False, 5,
                         (0, 3), 0.4)
    msg = status_to_msg(task, 12)
    assert msg.status[0].level == b"\x00" and "running" in msg.status[0].message
    assert msg_to_status(msg) == task
    ext = EpisodeStatus("block-rearrange", 4, 10, 10, "external", 20, 19, "rejected: x", False,
                        True)
    back = msg_to_status(status_to_msg(ext, 21))
    assert back == ext and back.done and back.fractional_success is None
    broken = status_to_msg(task, 12)
    broken.status[0].values = [kv for kv in broken.status[0].values if kv.key != "step"]
    with pytest.raises(CodecError, match="step"):
        msg_to_status(broken)
    broken = status_to_msg(task, 12)
    next(kv for kv in broken.status[0].values if kv.key == "fractional_success").value = "nan"
    with pytest.raises(CodecError, match="bad value"):
        msg_to_status(broken)


def test_action_json_body_names_pick_and_place_and_refuses_what_is_not_an_action():
    import json

    a = [0.1, -0.05, 0.04, 0.2, 0.0, 0.0]
    body = json.loads(action_to_json(a, 7, 6))
    assert body == {"pick": [0.1, -0.05, 0.04], "place": pytest.approx([0.3, -0.05, 0.04]),
                    "action": a, "observation_stamp_ns": 7, "goal_stamp_ns": 6}
    ints = json.loads(action_to_json(np.array([1, 2, 3, 4, 5, 6], np.int64), 1, 1))
    # floats, not ints
    assert all(isinstance(v, float) for v in ints["action"] + ints["pick"] + ints["place"])
    for bad in ([0.0] * 5, [0, 0, 0, np.nan, 0, 0], [0, 0, 0, 0, 0, np.inf]):
        with pytest.raises(CodecError,
                           match=r"^action must be 6 finite numbers \(w, Δw\), got \["):
            action_to_json(bad, 1, 1)
    out, _ = action_from_json(json.dumps({"action": [1, 2, 3, 4, 5, 6], "observation_stamp_ns": 1,
                                          "goal_stamp_ns": 1}))
    assert out.dtype == np.float32 and out.tolist() == [1, 2, 3, 4, 5, 6]
    with pytest.raises(CodecError, match="^select-action answer is not an action JSON: "):
        action_from_json('{"action": [1, 2, 3, 4, 5, 6], "observation_stamp_ns": 1}')
    for bad in ([1, 2, 3, 4, 5], [1, 2, 3, 4, 5, 1e400]):
        text = json.dumps({"action": bad, "observation_stamp_ns": 1, "goal_stamp_ns": 1})
        with pytest.raises(CodecError, match=r"^select-action answer has a bad action \["):
            action_from_json(text)


def test_slot_states_carry_where_to_draw_each_slot_as_x_y_and_no_latent_z():
    """Issue #27: the identity was named ``z``, which RViz reads as a coordinate; now x, y are the
    attention-mask centroid (or the positions given, e.g. an oracle state's x-y) and z is 0."""
    attn = np.zeros((3, 4), np.float32)
    attn[0, 0] = 1.0  # the top-left token of a 2 x 2 grid
    attn[1, :] = [0.0, 1.0, 0.0, 1.0]  # the right column
    ent = Entities(np.full((3, 2), 7.0, np.float32), np.zeros((3, 2), np.float32), attn)
    assert np.allclose(ent.centroids(), [[-0.5, 0.5], [0.5, 0.0], [0.0, 0.0]])
    msg = entities_to_msg(ent, 3)
    table = np.frombuffer(msg.data, "<f4").reshape(3, -1)
    assert np.allclose(table[:, :3], [[-0.5, 0.5, 0], [0.5, 0, 0], [0, 0, 0]])
    assert np.allclose(table[:, 3:5], 7.0)  # the identity, under its own name
    given = np.array([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]], np.float32)
    table = np.frombuffer(entities_to_msg(ent, 3, xy=given).data, "<f4").reshape(3, -1)
    assert np.allclose(table[:, :2], given) and np.array_equal(msg_to_entities(msg).z, ent.z)
    odd = Entities(ent.z, ent.s, np.ones((3, 5), np.float32))  # N = 5 is no square grid
    assert np.array_equal(odd.centroids(), np.zeros((3, 2)))
    with pytest.raises(CodecError, match="^display positions must be 3 finite x-y pairs"):
        entities_to_msg(ent, 3, xy=np.full((3, 2), np.nan))
    wide = entities_to_msg(ent, 3)
    wide.fields[0].count = 2
    with pytest.raises(CodecError, match="1 for a coordinate"):
        msg_to_entities(wide)
