"""The slot-mask overlay: the picture (ROS-free) and the perception node's throttled,
off-by-default topic."""

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, PointCloud2

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import image_to_msg, msg_to_image, stamp_ns
from ha_msgs_py.palette import PALETTE
from ha_perception.node import PerceptionNode
from ha_perception.overlay import slot_overlay

pytestmark = pytest.mark.timeout(120)


def _two_slots(n_side=4, side=16):
    """Slot 0 wins the left half of a 4 x 4 token grid, slot 1 the right half."""
    attn = np.zeros((3, n_side * n_side), np.float32)
    cols = np.tile(np.arange(n_side), n_side)
    attn[0, cols < n_side // 2] = 1.0
    attn[1, cols >= n_side // 2] = 1.0
    return np.zeros((side, side, 3), np.uint8), attn


def test_each_pixel_takes_its_winning_slots_colour_blended_with_the_image():
    image, attn = _two_slots()
    out = slot_overlay(image, attn, scale=4)
    assert out.shape == (64, 64, 3) and out.dtype == np.uint8
    # a corner pixel, away from the labels: half the palette colour over a black image
    assert out[0, 0].tolist() == (PALETTE[0] // 2).tolist()
    assert out[0, 63].tolist() == (PALETTE[1] // 2).tolist()
    white = np.all(out == 255, axis=-1)
    left, right = white[:, :32], white[:, 32:]
    assert left.any() and right.any()  # an index label in each slot's half
    # slot 2 wins no pixel: no third label, so only two boxes of black-on-white
    assert not np.any(np.all(out == 255, axis=-1)[:, 30:34])


def test_indices_are_written_as_digits_and_bad_attention_is_refused():
    image = np.zeros((16, 16, 3), np.uint8)

    def label_columns(k: int) -> int:
        attn = np.zeros((k + 1, 16), np.float32)
        attn[k] = 1.0  # slot k wins every token
        return int(np.all(slot_overlay(image, attn) == 255, axis=-1).any(0).sum())

    assert label_columns(11) > label_columns(1) > 0  # two digits are wider than one
    assert label_columns(7) == label_columns(1)
    with pytest.raises(ValueError, match="does not tile"):
        slot_overlay(np.zeros((10, 10, 3), np.uint8), np.ones((2, 16), np.float32))


def _node(ros, checkpoint, period):
    node = ros.add(PerceptionNode(context=ros.context, parameter_overrides=[
        Parameter("checkpoint", value=str(checkpoint)), Parameter("num_slots", value=4),
        Parameter("overlay_period", value=period)]))
    cam = ros.probe.create_publisher(Image, topics.CAMERA_IMAGE, qos.CAMERA)
    current = ros.listen(PointCloud2, topics.CURRENT_ENTITIES, qos.LATCHED)
    overlays = ros.listen(Image, topics.SLOT_OVERLAY, qos.LATCHED)
    ros.wait_for(lambda: cam.get_subscription_count(), what="matching")

    def send(stamp: int) -> None:
        img = image_to_msg(np.full((64, 64, 3), 40 * stamp, np.uint8), stamp)

        def encoded() -> bool:
            cam.publish(img)  # best effort: again until its slot states come
            return any(stamp_ns(m) == stamp for m in current.msgs)

        ros.wait_for(encoded, what=f"slot states of frame {stamp}")

    return node, send, overlays


def test_no_overlay_by_default_and_one_once_it_is_turned_on(ros, checkpoint):
    node, send, overlays = _node(ros, checkpoint, 0.0)
    send(1)
    send(2)
    node.set_parameters([Parameter("overlay_period", value=0.001)])
    send(3)
    ros.wait_for(lambda: any(stamp_ns(m) == 3 for m in overlays.msgs), what="frame 3's overlay")
    # none for frame 1, encoded while the overlay was off; `send` publishes a frame again until
    # its slot states come, so a late copy of frame 2 may arrive after the change and get one
    assert 1 not in [stamp_ns(m) for m in overlays.msgs]


def test_the_overlay_comes_with_the_frames_stamp_at_most_once_per_period(ros, checkpoint):
    _, send, overlays = _node(ros, checkpoint, 3600.0)
    for stamp in (1, 2, 3):
        send(stamp)
    ros.wait_for(lambda: overlays.msgs, what="an overlay")
    (msg,) = overlays.msgs  # three frames within one period: one overlay, the first
    assert stamp_ns(msg) == 1 and msg.header.frame_id == topics.CAMERA_FRAME
    assert msg_to_image(msg).shape == (256, 256, 3)


def test_slot_centres_are_the_centres_of_the_tokens_each_slot_wins():
    from ha_perception.overlay import slot_centres

    attn = np.zeros((3, 16))  # a 4 x 4 token grid over an 8 x 8 image: 2 x 2 pixels a token
    attn[0, :] = 0.1
    attn[1, [0, 1]] = 1.0  # tokens (0, 0) and (0, 1): centre x = 2, y = 1
    attn[2, 15] = 1.0  # token (3, 3): centre (7, 7)
    slots, centres = slot_centres(attn, 8, 8)
    assert slots.tolist() == [0, 1, 2]  # slot 0 wins the other 13 tokens
    np.testing.assert_allclose(centres[1:], [[2.0, 1.0], [7.0, 7.0]])
