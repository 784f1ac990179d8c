"""perception node, callback by callback: its worker is stopped and batches are handed to
``encode`` directly, so each test sees exactly what was encoded, published and logged. The
mailbox itself (depth 1, dropped count, the goal queued again, the stamp rule) is tested without
ROS in tests/ha_perception/test_mailbox.py."""
from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import torch
from rclpy.parameter import Parameter

from ha_msgs_py.codecs import image_to_msg, msg_to_entities, stamp_ns
from ha_perception.mailbox import Mailbox
from ha_perception.node import PerceptionNode

from node_doubles import Sent, node_context, record_logs

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def log(monkeypatch):
    return record_logs(monkeypatch, PerceptionNode)


@pytest.fixture
def make(log):
    with node_context() as (context, nodes):
        def make(checkpoint, stop_worker=True, **params):
            overrides = [Parameter("checkpoint", value=str(checkpoint))]
            overrides += [Parameter(k, value=v) for k, v in params.items()]
            node = PerceptionNode(context=context, parameter_overrides=overrides)
            nodes.append(node)
            node.slot_publishers = {"goal": Sent(), "camera": Sent()}
            node.info_publisher = Sent()
            if stop_worker:
                node.mailbox.stop()
                node.worker.join(timeout=10)
                assert not node.worker.is_alive()
                # an open one, that the test takes from in the worker's stead
                node.mailbox = Mailbox()
            return node

        yield make


def _image(stamp: int, side: int = 64, frame: str = "camera"):
    return image_to_msg(np.full((side, side, 3), 40, np.uint8), stamp, frame)


def test_name_worker_and_latency_record(make, checkpoint):
    node = make(checkpoint, stop_worker=False)
    assert node.get_name() == "perception"
    assert node.worker.name == "perception-worker" and node.worker.daemon is True
    assert node.latency_ms.maxlen == 2000


def test_a_first_frame_stamped_1_is_encoded(make, checkpoint):
    node = make(checkpoint)
    node.encode([("camera", _image(1), time.monotonic())])
    assert [stamp_ns(m) for m in node.slot_publishers["camera"].msgs] == [1]


def test_a_repeated_goal_does_not_hold_back_a_new_camera_frame(make, checkpoint):
    node = make(checkpoint)
    node.encode([("goal", _image(5, frame="goal"), time.monotonic())])
    node.encode([("goal", _image(5, frame="goal"), time.monotonic()),
                  ("camera", _image(7, frame="cell1/top_camera"), time.monotonic())])
    assert [stamp_ns(m) for m in node.slot_publishers["goal"].msgs] == [5]
    assert [stamp_ns(m) for m in node.slot_publishers["camera"].msgs] == [7]
    msg = node.slot_publishers["camera"].msgs[0]
    assert msg.header.frame_id == "cell1/top_camera" and msg_to_entities(msg).num_slots >= 1


def test_latency_is_measured_in_milliseconds(make, checkpoint):
    node = make(checkpoint)
    node.model.encode(np.zeros((1, 64, 64, 3), np.uint8))  # warm up: the first call takes ~0.2 s
    node.encode([("camera", _image(3), time.monotonic() - 100.0)])  # received 100 s ago
    (latency,) = node.latency_ms
    # milliseconds (seconds would read 100, a 1001x slip 100_100+)
    assert 100_000.0 <= latency < 100_500.0


def test_images_go_to_the_mailbox(make, checkpoint):
    node = make(checkpoint)
    node.on_image("camera", _image(3))
    assert node.mailbox.goal is None and stamp_ns(node.mailbox.waiting("camera")[0]) == 3
    goal = _image(4, frame="goal")
    node.on_image("goal", goal)
    assert node.mailbox.goal is goal and node.mailbox.waiting("goal")[0] is goal
    node.on_image("camera", _image(5))
    assert node.dropped == 1


def test_a_new_model_encodes_the_latched_goal_again(make, checkpoint, log):
    node = make(checkpoint)
    # loaded again
    assert node.set_parameters([Parameter("threads", value=1)])[0].successful is True
    assert node.mailbox.take(block=False) == []  # no goal yet: nothing is queued
    goal = _image(1, frame="goal")
    node.on_image("goal", goal)
    node.encode(node.mailbox.take(block=False))
    assert [stamp_ns(m) for m in node.slot_publishers["goal"].msgs] == [1]
    assert node.set_parameters([Parameter("threads", value=0)])[0].successful is True
    (item,) = node.mailbox.take(block=False)  # the goal was encoded by the old model: queued again
    assert item[1] is goal
    node.encode([item])
    # stamp 1 is new for the new model
    assert [stamp_ns(m) for m in node.slot_publishers["goal"].msgs] == [1, 1]
    info = json.loads(node.info_publisher.msgs[-1].data)
    assert info["checkpoint_path"] == str(checkpoint) and info["source"] == "dslate"


def test_threads_parameter(make, checkpoint):
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        make(checkpoint, threads=1)
        assert torch.get_num_threads() == 1
        torch.set_num_threads(2)
        node = make(checkpoint, threads=0)  # 0: leave torch's setting alone
        assert node.model_loaded and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_log_lines(make, checkpoint, log):
    node = make(checkpoint, image_size=-1)
    node.encode([("camera", _image(9, side=32), time.monotonic())])
    node.encode([("camera", _image(10, side=32), time.monotonic())])
    resized = [m for m in log.lines("info") if "images of 32x32" in m]
    assert resized == [f"camera images of 32x32 are resized to the model's "
                       f"{node.model.image_size} px input"]
    for stamp in (11, 12):  # each distinct refusal is logged once
        node.encode([("camera", _image(stamp, side=8), time.monotonic())])
    assert (log.lines("error")
            == ["camera image refused: image is 8x8, expected a square of 16 px or more"])
    node.encode([("camera", _image(12), time.monotonic())])
    node.encode([("camera", _image(12), time.monotonic())])  # the same observation again: skipped
    assert [stamp_ns(m) for m in node.slot_publishers["camera"].msgs] == [9, 10, 12]
    node.encode([("camera", _image(3), time.monotonic())])
    assert log.lines("error")[-1] == ("camera stamps went back; encoding the new frames anyway "
                                      "(first: 3 ns after 12 ns)")


def test_a_failed_encode_is_logged_with_the_count(make, checkpoint, log, monkeypatch):
    node = make(checkpoint)
    monkeypatch.setattr(node.model, "encode",
                        lambda *a, **k: (_ for _ in ()).throw(RuntimeError("out of memory")))
    node.encode([("camera", _image(11), time.monotonic()),
                 ("goal", _image(12, frame="goal"), time.monotonic())])
    assert ("error", "perception failed on 2 image(s): out of memory",
            {"throttle_duration_sec": 5.0}) in log.calls


def test_the_worker_logs_and_outlives_a_failing_batch(make, checkpoint, log, monkeypatch):
    node = make(checkpoint, stop_worker=False)
    seen, second = [], threading.Event()

    def broken(batch):
        seen.append(batch)
        if len(seen) == 2:
            second.set()
        raise ValueError("boom")

    monkeypatch.setattr(node, "encode", broken)
    log.event.clear()
    node.on_image("camera", _image(13))
    assert log.event.wait(10), "the worker logged nothing"
    assert ("error", "perception worker: ValueError: boom",
            {"throttle_duration_sec": 5.0}) in log.calls
    node.on_image("camera", _image(14))
    assert second.wait(10), "the worker stopped after the failed batch"
    assert node.worker.is_alive()


def test_without_a_model_frames_are_dropped_with_a_throttled_error(make, log, tmp_path):
    node = make(tmp_path / "missing")
    assert not node.model_loaded
    node.encode([("camera", _image(1), time.monotonic())])  # stamp 1 is a new frame too
    assert ("error", "images dropped: no perception model loaded",
            {"throttle_duration_sec": 5.0}) in log.calls


def _status(episode: int, goal: int, obs: int, image_size: int = 64, objects: int = 4):
    from ha_msgs_py.codecs import EpisodeStatus, status_to_msg

    return status_to_msg(EpisodeStatus("block-rearrange", episode, 0, 8, "task", obs, goal,
                                       "reset", False, False, objects=objects,
                                       image_size=image_size), obs + 1)


def test_a_status_of_a_new_image_size_drops_the_frames_of_the_task_before(make, checkpoint, log):
    """They are not queued again under the new size, which would refuse them (a log line that
    blames no one: the sim bridge sends the new size from its next frame on)."""
    node = make(checkpoint)
    node.on_status(_status(0, goal=1, obs=2))
    node.on_image("goal", _image(1, frame="goal"))
    node.on_image("camera", _image(2))
    node.encode(node.mailbox.take(block=False))
    assert len(node.slot_publishers["camera"].msgs) == 1
    node.on_status(_status(1, goal=10, obs=11, image_size=32))  # the sim bridge's image_size:=32
    assert node.mailbox.take(block=False) == [] and node.mailbox.newest("camera") is None
    node.on_image("camera", _image(11, side=32))
    node.encode(node.mailbox.take(block=False))
    assert [stamp_ns(m) for m in node.slot_publishers["camera"].msgs] == [2, 11]
    assert log.lines("error") == []
