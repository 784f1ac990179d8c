"""The perception node's mailbox, without ROS: depth 1 per stream, newest first, goal before the
camera, the dropped count, the newest goal queued again for a new model, the stamp rule and the
hand-off to a blocked worker."""
from __future__ import annotations

import threading

from ha_perception.mailbox import STREAMS, Mailbox


def test_goal_comes_first_and_taking_empties_the_mailboxes():
    box = Mailbox()
    assert STREAMS == ("goal", "camera")
    box.put("camera", "c1", 1.0)
    box.put("goal", "g1", 2.0)
    assert box.take(block=False) == [("goal", "g1", 2.0), ("camera", "c1", 1.0)]
    assert box.take(block=False) == []
    assert box.waiting("goal") is None and box.waiting("camera") is None


def test_a_newer_item_replaces_a_waiting_one_and_counts_as_dropped():
    box = Mailbox()
    for i in range(1, 5):
        box.put("camera", f"c{i}", float(i))
    assert box.dropped == 3 and box.waiting("camera") == ("c4", 4.0)
    box.take(block=False)
    box.put("camera", "c5", 5.0)  # the mailbox was empty: nothing dropped
    assert box.dropped == 3


def test_only_goal_images_are_kept_for_a_new_model():
    box = Mailbox()
    box.put("camera", "c", 0.0)
    assert box.goal is None
    box.put("goal", "g", 0.0)
    assert box.goal == "g"


def test_a_new_model_queues_the_newest_goal_again_and_forgets_the_stamps():
    box = Mailbox()
    box.restart()  # no goal yet: nothing is queued
    assert box.take(block=False) == []
    box.put("goal", "g", 1.0)
    box.take(block=False)
    box.encoded("goal", 7)
    box.encoded("camera", 9)
    assert box.is_repeat("goal", 7)
    box.restart()
    (item,) = box.take(block=False)
    assert item[:2] == ("goal", "g") and item[2] > 1.0  # queued now
    assert (box.last_stamp("goal") == box.last_stamp("camera") == -1
            and not box.is_repeat("goal", 7))
    box.put("goal", "g2", 2.0)
    box.restart()  # a goal waits already: it is not replaced by the older one
    assert box.waiting("goal") == ("g2", 2.0)


def test_the_stamp_rule():
    box = Mailbox()
    # a first frame stamped 1 is new
    assert not box.is_repeat("camera", 1) and not box.went_back("camera", 1)
    box.encoded("camera", 5)
    assert box.is_repeat("camera", 5) and not box.went_back("camera", 5)
    assert box.went_back("camera", 4) and not box.is_repeat("camera", 4)
    assert not box.went_back("camera", 6) and not box.is_repeat("camera", 6)
    assert not box.is_repeat("goal", 5)  # per stream


def test_a_blocked_worker_wakes_for_an_item_and_for_stop():
    box = Mailbox()
    got, started = [], threading.Event()

    def worker():
        started.set()
        while (batch := box.take()) is not None:
            got.append(batch)

    thread = threading.Thread(target=worker, daemon=True)
    thread.start()
    assert started.wait(10)
    box.put("camera", "c", 0.0)
    box.stop()
    thread.join(timeout=10)
    assert not thread.is_alive()
    assert got in ([], [[("camera", "c", 0.0)]])  # stop wins over a waiting item once seen
    assert box.take() is None and box.take(block=False) is None


def test_a_restart_queues_the_newest_camera_frame_too():
    """Issue #28: frames refused under a bad image_size were never encoded again once it was set
    back; a restart (new model or configuration) queues the newest goal and frame."""
    box = Mailbox()
    assert box.newest("camera") is None
    box.put("camera", "c1", 1.0)
    box.put("goal", "g", 1.5)
    box.put("camera", "c2", 2.0)
    box.take(block=False)
    assert box.newest("camera") == "c2" and box.newest("goal") == "g"
    box.restart()
    assert [item[:2] for item in box.take(block=False)] == [("goal", "g"), ("camera", "c2")]
    box.put("camera", "c3", 3.0)
    box.restart()  # a frame waits already: kept
    assert box.waiting("camera") == ("c3", 3.0)


def test_a_batch_taken_before_a_restart_records_nothing():
    """A restart (new model, new K) while the worker encodes an older batch: that batch was
    encoded under the old configuration, so the goal queued again must not be skipped as its
    repeat."""
    box = Mailbox()
    box.put("goal", "g", 1.0)
    assert box.take(block=False)[0][:2] == ("goal", "g")  # the worker starts on it
    box.restart()  # meanwhile, another thread: a new K
    box.encoded("goal", 7)  # the old batch finishes
    assert not box.is_repeat("goal", 7)
    (item,) = box.take(block=False)
    assert item[:2] == ("goal", "g")
    box.encoded("goal", 7)  # taken after the restart: recorded
    assert box.is_repeat("goal", 7)


def test_forgotten_messages_are_neither_taken_nor_queued_again():
    box = Mailbox()
    box.put("goal", 3, 1.0)
    box.put("camera", 4, 1.0)
    box.take(block=False)
    box.put("camera", 9, 2.0)  # waiting, and newer than what the new task drops
    box.forget(lambda stamp: stamp < 5)  # a new task whose goal is stamped 5
    assert box.goal is None and box.newest("goal") is None and box.waiting("camera") == (9, 2.0)
    box.take(block=False)
    box.restart()
    assert box.take(block=False)[0][:2] == ("camera", 9)  # only what the task may still need
