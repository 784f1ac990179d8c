"""Replay: a recorded dSLATE episode's images fed into a fresh perception node give the recorded
slot states again (within float tolerance); a replay that matches nothing fails."""
import threading

import numpy as np
import pytest
from rclpy.parameter import Parameter

from ha_lab.cli import main as ha_main
from ha_lab.replay import ReplayNode, recorded_slots, replay_plan
from ha_msgs_py.errors import OperationError
from ha_perception.node import PerceptionNode

pytestmark = [pytest.mark.timeout(240), pytest.mark.usefixtures("one_torch_thread")]
TOLERANCE = 1e-4


@pytest.fixture(scope="module")
def bag(dslate_recording):
    return dslate_recording


def test_the_plan_holds_each_frame_once_with_its_recorded_slot_states(bag):
    path, status = bag
    frames = replay_plan(path)
    images = [f for f in frames if f.stream != "status"]
    assert len({(f.stream, f.stamp) for f in images}) == len(images)  # re-publications dropped
    cams = [f for f in images if f.stream == "camera"]
    assert len(cams) == status.step + 1 and all(f.recorded is not None for f in images)
    assert cams[-1].stamp == status.observation_stamp_ns
    assert [f.stamp for f in images if f.stream == "goal"] == [status.goal_stamp_ns]
    with pytest.raises(OperationError, match="no camera images on /elsewhere/ha/camera/image"):
        replay_plan(path, "/elsewhere")


def _perception(ros, num_slots):
    return ros.add(PerceptionNode(context=ros.context, parameter_overrides=[
        Parameter("env", value="block-rearrange"), Parameter("num_slots", value=num_slots)]))


def test_replay_reproduces_the_recorded_slot_states(bag, ros):
    path, status = bag
    frames = replay_plan(path)
    assert recorded_slots(frames) == 6  # the stack's objects + 1
    _perception(ros, recorded_slots(frames))
    node = ros.add(ReplayNode(context=ros.context))
    node.wait_for_perception(ros.executor, 30)
    results = node.play(ros.executor, frames, timeout=30)
    assert len([r for r in results if r.stream == "camera"]) == status.step + 1
    assert all(r.diff is not None for r in results)
    worst = max(r.worst for r in results)
    assert worst <= TOLERANCE, [r.diff for r in results]
    # and the comparison is not vacuous: another frame's slot states differ by far more
    cams = [f for f in replay_plan(path) if f.stream == "camera"]
    assert np.max(np.abs(cams[0].recorded.s - cams[-1].recorded.s)) > 100 * TOLERANCE


def test_a_perception_with_another_slot_count_is_named_not_compared(bag, ros):
    path, _ = bag
    _perception(ros, 4)
    node = ros.add(ReplayNode(context=ros.context))
    node.wait_for_perception(ros.executor, 30)
    (first, *_) = node.play(ros.executor, [f for f in replay_plan(path) if f.stream == "goal"])
    assert first.worst == float("inf") and "perceive with the recorded num_slots (6)" in first.note


def test_ha_replay_of_a_perception_with_another_slot_count_fails_at_once(bag, ros, capsys):
    """The docs' old example: perception's K is not the bag's; every frame would differ."""
    path, _ = bag
    assert ha_main(["replay", str(path), "--slots"]) == 0
    assert capsys.readouterr().out.strip() == "6"  # the bag's K, for -p num_slots:=
    _perception(ros, 4)
    spinner = threading.Thread(target=ros.executor.spin)  # perception answers meanwhile
    spinner.start()
    try:
        assert ha_main(["replay", str(path)]) == 1
    finally:
        ros.executor.shutdown()
        spinner.join(timeout=10)
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0] == (f"{path}: {len(replay_plan(path)) - _statuses(path)} frames; slot "
                      f"states of K=6 recorded (perception must run with num_slots 6)")
    assert len(out) == 4 and "shapes differ" in out[1]  # the first frame, and no more
    assert out[-1].startswith("ha replay: nothing compared: shapes differ")
    assert "perceive with the recorded num_slots (6)" in out[-1]


def _statuses(path) -> int:
    return sum(f.stream == "status" for f in replay_plan(path))


def test_ha_replay_fails_on_a_slot_state_that_is_not_finite(bag, monkeypatch, capsys):
    from ha_lab import replay

    path, _ = bag
    monkeypatch.setattr(replay.ReplayNode, "wait_for_perception", lambda *a: None)
    monkeypatch.setattr(replay.ReplayNode, "play", lambda *a, **k: [
        replay.FrameResult("camera", 1, {"z": 0.0, "s": float("nan"), "attn": 0.0})])
    assert ha_main(["replay", str(path), "--quiet"]) == 1
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-2].endswith("worst |replayed - recorded| inf")
    assert out[-1] == "ha replay: a replayed slot state is not finite"


def test_ha_replay_in_process_prints_a_line_per_frame(bag, capsys):
    path, status = bag
    assert ha_main(["replay", str(path), "--in-process", "--tolerance", str(TOLERANCE)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0].endswith("slot states of K=6 recorded (perception must run with num_slots 6)")
    assert sum(line.startswith("camera ") for line in out) == status.step + 1
    assert out[-1].startswith(f"replayed {status.step + 2} frames of {path}: worst")


def test_ha_replay_fails_beyond_its_tolerance(bag, monkeypatch, capsys):
    from ha_lab import replay

    path, _ = bag
    monkeypatch.setattr(replay.ReplayNode, "wait_for_perception", lambda *a: None)
    monkeypatch.setattr(replay.ReplayNode, "play", lambda *a, **k: [
        replay.FrameResult("camera", 1, {"z": 0.0, "s": 2e-4, "attn": 0.0})])
    assert ha_main(["replay", str(path), "--quiet", "--tolerance", "1e-4"]) == 1
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 2 and out[-1].endswith("by 2.00e-04 > --tolerance 0.0001")
    assert ha_main(["replay", str(path), "--quiet", "--tolerance", "3e-4"]) == 0


def test_ha_replay_of_a_bad_checkpoint_is_one_line_at_once(bag, tmp_path, capsys):
    """Not a 30 s wait for slot states, blamed on a timeout (issue 40)."""
    import time

    path, _ = bag
    bad = tmp_path / "ckpt"
    bad.mkdir()
    (bad / "model.pt").write_bytes(b"not a checkpoint")
    start = time.monotonic()
    assert ha_main(["replay", str(path), "--in-process", "--checkpoint", str(bad)]) == 2
    assert time.monotonic() - start < 10
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"ha replay: error: no config.json next to the checkpoint in {bad}"]


def test_ha_replay_refuses_a_directory_that_is_no_bag(tmp_path, capsys):
    assert ha_main(["replay", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"ha replay: error: {tmp_path} is no rosbag2 bag (no metadata.yaml)"]


def test_ha_replay_of_an_oracle_bag_says_there_is_nothing_to_compare(bag, tmp_path, capsys):
    """Found by hand (issue 40's sweep): a bag of an oracle stack replayed into dSLATE ended with
    "shapes differ ...; perceive with the recorded num_slots (6)", which perception already did."""
    from ha_lab.cli.stack import run_stack
    from ha_lab.cli.stack_config import StackConfig
    from ha_lab.replay import recorded_source

    path = tmp_path / "oracle"
    run_stack(StackConfig.of(objects=3, seed=0, episodes=1, entities="oracle", in_process=True,
                             record=str(path)), report=lambda _: None)
    assert (recorded_source(replay_plan(path)),
            recorded_source(replay_plan(bag[0]))) == ("oracle", "dslate")
    assert ha_main(["replay", str(path), "--slots"]) == 0  # its K is still what it is
    assert capsys.readouterr().out.strip() == "4"
    assert ha_main(["replay", str(path), "--in-process"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"ha replay: error: bag {path}: its slot states are the oracle's (recorded "
                   "with entities oracle), not dSLATE's: nothing to replay perception against; "
                   "record a stack with entities dslate"]
