"""perception node in process: checkpoint handling, bad images, stamps, newest-frame-wins under a
flood.

The checkpoint here is an untrained dSLATE of the ``cpu`` preset written in the checkpoint format:
these tests check the node's plumbing, not what the model has learned.
"""

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, PointCloud2

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import msg_to_entities, stamp_ns
from ha_perception.node import PerceptionNode

from ros_harness import flat_image, perception_node

pytestmark = pytest.mark.timeout(120)



def test_goal_and_camera_slot_states_keep_stamps(ros, checkpoint):
    node, cam, goal, current, goals = perception_node(ros, checkpoint, num_slots=6)
    goal.publish(flat_image(30, 100))
    cam.publish(flat_image(90, 200))
    ros.wait_for(lambda: current.msgs and goals.msgs, what="slot states")
    assert stamp_ns(goals.msgs[-1]) == 100 and stamp_ns(current.msgs[-1]) == 200
    ent = msg_to_entities(current.msgs[-1])
    from ha_perception.config import named_config

    cfg, _ = named_config("cpu")
    assert ent.z.shape == (6, cfg.slots.z_dim) and ent.attn.shape == (6, cfg.num_tokens)
    assert np.allclose(ent.attn.sum(0), 1.0, atol=1e-4)  # slot attention's softmax over slots
    assert current.msgs[-1].header.frame_id == topics.CAMERA_FRAME
    cam.publish(flat_image(90, 200))  # a re-publication of the same observation: not encoded again
    cam.publish(flat_image(91, 300))
    ros.wait_for(lambda: stamp_ns(current.msgs[-1]) == 300)
    assert [stamp_ns(m) for m in current.msgs] == [200, 300]


def test_bad_images_are_dropped_and_node_goes_on(ros, checkpoint):
    node, cam, goal, current, goals = perception_node(ros, checkpoint, image_size=-1)
    wrong = flat_image(1, 10)
    wrong.encoding = "32FC1"
    empty = flat_image(1, 11)
    empty.data = empty.data[:0]
    short = flat_image(1, 12)
    short.height = 65
    for bad in (wrong, empty, short):
        cam.publish(bad)
    # with image_size:=-1 another size is fine: the model resizes it
    cam.publish(flat_image(5, 13, size=48))
    ros.wait_for(lambda: current.msgs and stamp_ns(current.msgs[-1]) == 13,
                 what="good image after bad ones")
    assert [stamp_ns(m) for m in current.msgs] == [13]


def test_missing_and_corrupt_checkpoints(ros, checkpoint, tmp_path):
    node = ros.add(PerceptionNode(context=ros.context,
                                  parameter_overrides=[Parameter("checkpoint", value=str(
                                      tmp_path / "nope"))]))
    assert not node.model_loaded  # logged, not raised: the node is up
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "config.json").write_text((checkpoint / "config.json").read_text())
    (corrupt / "model.pt").write_bytes(b"not a tensor file")
    result = node.set_parameters([Parameter("checkpoint", value=str(corrupt))])[0]
    assert result.successful is False and "corrupt" in result.reason
    assert node.set_parameters([Parameter("checkpoint",
                                          value=str(checkpoint))])[0].successful is True
    cam = ros.probe.create_publisher(Image, topics.CAMERA_IMAGE, qos.CAMERA)
    current = ros.listen(PointCloud2, topics.CURRENT_ENTITIES, qos.LATCHED)
    ros.wait_for(lambda: cam.get_subscription_count())
    cam.publish(flat_image(7, 50))
    ros.wait_for(lambda: current.msgs, what="slot states after loading a good checkpoint")


def test_flood_keeps_the_newest_frame(ros, checkpoint):
    node, cam, goal, current, goals = perception_node(ros, checkpoint)
    n = 200
    for i in range(1, n + 1):
        cam.publish(flat_image(i % 256, 1000 + i))
    ros.wait_for(lambda: current.msgs and stamp_ns(current.msgs[-1]) == 1000 + n,
                 what="newest frame")
    stamps = [stamp_ns(m) for m in current.msgs]
    # stale frames were dropped, never reordered
    assert stamps == sorted(stamps) and len(stamps) < n
    assert max(node.latency_ms) < 1000.0


def test_a_busy_worker_encodes_only_the_newest_waiting_frame(ros, checkpoint):
    """The depth-1 mailbox: frames that arrive while the worker is busy replace one another."""
    import threading

    node, cam, goal, current, goals = perception_node(ros, checkpoint)
    busy, release = threading.Event(), threading.Event()
    encode = node.encode

    def slow_encode(batch):
        busy.set()
        assert release.wait(60)
        encode(batch)

    node.encode = slow_encode
    n = 12
    try:
        cam.publish(flat_image(1, 1001))
        ros.wait_for(busy.is_set, what="the worker taking the first frame")
        # one at a time, each delivered before the next (no DDS queue drops)
        for i in range(2, n + 1):
            cam.publish(flat_image(i, 1000 + i))
            ros.wait_for(lambda: node.dropped == i - 2
                         and node.mailbox.waiting("camera") is not None
                         and stamp_ns(node.mailbox.waiting("camera")[0]) == 1000 + i,
                         what=f"frame {i} in the mailbox")
    finally:
        release.set()
    ros.wait_for(lambda: current.msgs and stamp_ns(current.msgs[-1]) == 1000 + n,
                 what="the newest frame")
    assert [stamp_ns(m) for m in current.msgs] == [1001, 1000 + n] and node.dropped == n - 2


def test_parameter_changes_are_checked_and_reload_the_model_only_when_they_must(
    ros, checkpoint, tmp_path):
    overrides = [Parameter("checkpoint", value=str(checkpoint))]
    node = ros.add(PerceptionNode(context=ros.context, parameter_overrides=overrides))
    assert node.model_loaded
    result = node.set_parameters([Parameter("env", value="no-such-env")])[0]
    assert result.successful is False
    assert result.reason == ("env must be one of 'block-rearrange', 'block-stack', "
                             "'tabletop-rearrange', 'tabletop-rearrange-continuous', got "
                             "'no-such-env'")
    assert node.get_parameter("env").value == "block-rearrange"
    for name, value in (("env", "block-stack"), ("threads", 1), ("device", "cpu")):
        before = node.model
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert result.successful is True and node.model is not before, name  # loaded again
    before = node.model
    assert node.set_parameters([Parameter("num_slots", value=3)])[0].successful is True
    assert node.model is before  # K is read per frame: nothing to load
    result = node.set_parameters([Parameter("checkpoint", value=str(tmp_path / "nope"))])[0]
    assert result.successful is False and result.reason.startswith("cannot load checkpoint: ")
    assert node.model is before and node.get_parameter("checkpoint").value == str(checkpoint)


def test_compile_loads_a_compiled_model_whose_probe_and_callback_run_eagerly(
        ros, checkpoint, monkeypatch):
    """``compile:=true`` loads the model again with its compiled path; the probe that proves the
    change runs eagerly (no parameter call waits for a compiler), the worker's frames run
    compiled. torch.compile is replaced by a recorder here (a real compile takes seconds)."""
    import ha_perception.compiled as compiled

    calls = []

    def fake_compile(fn, dynamic=None):
        def call(*args, **kwargs):
            calls.append(getattr(getattr(fn, "func", fn), "__name__", type(fn).__name__))
            return fn(*args, **kwargs)
        return call

    monkeypatch.setattr(compiled.torch, "compile", fake_compile)
    node, cam, _, current, _ = perception_node(ros, checkpoint)
    before = node.model
    result = node.set_parameters([Parameter("compile", value=True)])[0]
    assert result.successful is True and node.model is not before
    assert isinstance(node.model.encoder.path.refine, compiled.Compiled)
    assert calls == []  # the probe of the new model ran eagerly
    assert node.set_parameters([Parameter("num_slots", value=4)])[0].successful is True
    assert calls == []  # and so did the probe of the new K
    cam.publish(flat_image(90, 300))
    ros.wait_for(lambda: current.msgs and stamp_ns(current.msgs[-1]) == 300, what="slot states")
    # the worker's frame went through the compiled path
    assert calls == ["channels_last", "refine"]


def test_each_camera_frame_gets_its_slot_centres_as_an_image_marker_stamped_like_it(
        ros, checkpoint):
    from visualization_msgs.msg import ImageMarker

    from ha_perception.overlay import slot_centres

    node, cam, _, current, _ = perception_node(ros, checkpoint, num_slots=4)
    marks = ros.listen(ImageMarker, topics.SLOT_ANNOTATIONS, qos.LATCHED)
    cam.publish(flat_image(90, 200))
    ros.wait_for(lambda: marks.msgs and current.msgs, what="slot states and their annotation")
    mark, ent = marks.msgs[-1], msg_to_entities(current.msgs[-1])
    assert stamp_ns(mark) == 200 and mark.header.frame_id == topics.CAMERA_FRAME
    slots, centres = slot_centres(ent.attn, 64, 64)
    assert mark.type == ImageMarker.POINTS and len(mark.points) == len(slots) >= 1
    np.testing.assert_allclose([[p.x, p.y] for p in mark.points], centres, rtol=1e-6)
    assert all(0 <= p.x <= 64 and 0 <= p.y <= 64 for p in mark.points)
    assert len(mark.outline_colors) == len(slots)
    assert node.set_parameters([Parameter("annotations", value=False)])[0].successful
    cam.publish(flat_image(91, 300))
    ros.wait_for(lambda: stamp_ns(current.msgs[-1]) == 300, what="the next slot states")
    assert stamp_ns(marks.msgs[-1]) == 200  # off: none for that frame
