"""``ha data import --bag``: a recorded episode of the stack, synthetic bags of both storages and
both action types, and every kind of bag that cannot give a dataset (one line, nothing
written)."""
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image

from ha_lab.bag import BagWriter, read_bag
from ha_lab.bag_import import BagImportConfig, import_bag
from ha_msgs_py import qos
from ha_msgs_py.codecs import (
    EpisodeStatus,
    action_to_msg,
    image_to_msg,
    msg_to_action,
    msg_to_image,
    stamp_ns,
    status_to_msg,
)
from ha_sim_bridge.dataset import OfflineDataset

from cli_helpers import refused

pytestmark = pytest.mark.timeout(180)

CAMERA, ACTION, STATUS = "/ha/camera/image", "/ha/action", "/ha/episode/status"
TYPES = {CAMERA: "sensor_msgs/msg/Image", ACTION: "geometry_msgs/msg/PoseArray",
         STATUS: "diagnostic_msgs/msg/DiagnosticArray"}
#: a move inside block-rearrange's workspace (+-0.2 m)
MOVE = np.array([0.05, 0.05, 0.02, -0.1, 0.0, 0.0], np.float32)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A bag of two solved episodes of the oracle stack (as `ha demo --record` writes it)."""
    from ha_lab.cli.stack import run_stack
    from ha_lab.cli.stack_config import StackConfig
    from ha_planner.shipped import default_graph_dir

    bag = tmp_path_factory.mktemp("rec") / "demo"
    graph = str(default_graph_dir("block-rearrange", "oracle"))
    results = run_stack(StackConfig.of(objects=4, episodes=2, graph=graph, in_process=True,
                                       record=str(bag)), report=lambda _: None)
    return bag, results


def test_a_recorded_demo_imports_as_it_is(capsys, recorded, tmp_path):
    bag, results = recorded
    from ha_lab import cli

    assert cli.main(["data", "import", "--bag", str(bag), "--out", str(tmp_path / "ds")]) == 0
    said = capsys.readouterr()
    ds = OfflineDataset(tmp_path / "ds")
    assert ds.verify() == []  # checksummed like a generated dataset
    steps = [r.step for r in results]
    assert len(ds) == sum(s // 4 for s in steps)  # episodes of 5 frames: 4 moves each
    assert ds.meta["source"] == "bag" and ds.meta["env"] == "block-rearrange"
    assert ds.meta["num_objects"] == 4 and ds.meta["image_size"] == 64
    # the frames are the camera images of the actions' stamps, the actions what was sent
    images = {}
    for m in read_bag(bag, [CAMERA]):
        msg = deserialize_message(m.data, Image)
        images.setdefault(stamp_ns(msg), msg_to_image(msg))
    from geometry_msgs.msg import PoseArray

    sent = [deserialize_message(m.data, PoseArray) for m in read_bag(bag, [ACTION])]
    arrays = ds.load(("images", "actions", "segmentation", "moved"))
    first = sent[:4]
    assert np.array_equal(arrays["actions"][0], np.stack([msg_to_action(m) for m in first]))
    for t, m in enumerate(first):
        assert np.array_equal(arrays["images"][0, t], images[stamp_ns(m)])
    assert np.all(arrays["segmentation"] == -1) and np.all(arrays["moved"] == -1)
    assert f"{len(ds)} episodes of 5 frames" in said.out
    from ha_lab.eval.entity_sources import dataset_chunks
    from ha_msgs_py.errors import UsageError

    with pytest.raises(UsageError, match="imported .from a bag.: its frames carry no ground"):
        dataset_chunks(ds, "oracle")


def _messages(frames, actions, stamps=None, status=True, shift=0):
    """(topic, CDR) of an episode as the sim bridge publishes it: frame t at stamp 100 + t,
    then action t stamped with it, the next frame and (``status``) the step's status."""
    stamps = stamps or [100 + t for t in range(len(frames))]
    out = [(CAMERA, serialize_message(image_to_msg(frames[0], stamps[0])))]
    if status:  # the reset's status: step 0 on the first frame
        s = EpisodeStatus("block-rearrange", stamps[0], 0, 10, "task", stamps[0], 1, "reset",
                          False, False, objects=3, image_size=8)
        out.append((STATUS, serialize_message(status_to_msg(s, stamps[0] + 1))))
    for t, action in enumerate(actions):
        out.append((ACTION, serialize_message(action_to_msg(action, stamps[t] + shift))))
        out.append((CAMERA, serialize_message(image_to_msg(frames[t + 1], stamps[t + 1]))))
        if status:
            s = EpisodeStatus("block-rearrange", stamps[0], t + 1, 10, "task", stamps[t + 1], 1,
                              "moved", False, False, objects=3, image_size=8)
            out.append((STATUS, serialize_message(status_to_msg(s, stamps[t + 1] + 1))))
    return out


def _frames(n, side=8):
    return [np.full((side, side, 3), 10 * t, np.uint8) for t in range(n)]


def _bag(path, messages, types=None):
    types = {**TYPES, **(types or {})}
    topics = sorted({t for t, _ in messages})
    writer = BagWriter(path, [(t, types[t], qos.DEFAULT) for t in topics])
    for i, (topic, data) in enumerate(messages):
        writer.write(topic, data, 1_000 + i)
    writer.close()
    return path


def _sqlite_bag(path, messages, types=None):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    types, store = {**TYPES, **(types or {})}, get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conns = {t: writer.add_connection(t, types[t], typestore=store)
                 for t in sorted({t for t, _ in messages})}
        for i, (topic, data) in enumerate(messages):
            writer.write(conns[topic], 1_000 + i, data)
    return path


def test_a_sqlite3_bag_of_pose_arrays_without_a_status_imports(tmp_path):
    frames = _frames(5)
    messages = _messages(frames, [MOVE] * 4, status=False)
    bag = _sqlite_bag(tmp_path / "bag", messages)
    assert any(bag.glob("*.db3"))
    config = BagImportConfig(action_type="pose-array", env="block-rearrange", objects=3,
                             length=3)
    ds, said = import_bag(bag, tmp_path / "ds", config)
    arrays = ds.load(("images", "actions"))
    assert arrays["images"].shape == (2, 3, 8, 8, 3) and len(ds) == 2
    assert [int(v) for v in arrays["images"][:, :, 0, 0, 0].ravel()] == [0, 10, 20, 20, 30, 40]
    assert np.array_equal(arrays["actions"][0, 0], MOVE)
    assert said.startswith("2 episodes of 3 frames from 4 actions")


def test_a_resize_crops_the_centre_square_and_a_reset_breaks_the_chain(tmp_path):
    wide = [np.zeros((8, 12, 3), np.uint8) for _ in range(3)]
    for i, f in enumerate(wide):
        f[:, 2:10] = 40 * (i + 1)  # the centre square; the sides stay 0
    first = _messages(wide, [MOVE] * 2)
    again = _messages(wide, [MOVE] * 2, stamps=[200, 201, 202])  # a new episode
    bag = _bag(tmp_path / "bag", first + again)
    ds, said = import_bag(bag, tmp_path / "ds", BagImportConfig(length=2, image_size=4))
    images = ds.load(("images",))["images"]
    assert images.shape == (4, 2, 4, 4, 3)
    assert np.all(images == images[:, :, :1, :1])  # the 0 sides were cropped away
    assert images[:, :, 0, 0, 0].tolist() == [[40, 80], [80, 120]] * 2
    assert said.startswith("4 episodes of 2 frames")
    _, said = import_bag(bag, tmp_path / "ds3", BagImportConfig(length=3, image_size=4))
    assert said.endswith("(block-rearrange, 3 objects, 4x4)")  # each chain one episode


def test_a_rejected_action_is_left_out(tmp_path):
    frames = _frames(3)
    messages = _messages(frames, [MOVE] * 2)
    rejected = EpisodeStatus("block-rearrange", 100, 1, 10, "task", 101, 1, "rejected: stale",
                             False, False, objects=3)
    stale = [(ACTION, serialize_message(action_to_msg(MOVE, 100))),
             (STATUS, serialize_message(status_to_msg(rejected, 150)))]
    bag = _bag(tmp_path / "bag", messages[:5] + stale + messages[5:])  # after step 1
    ds, said = import_bag(bag, tmp_path / "ds", BagImportConfig(length=3))
    assert said.startswith("1 episodes of 3 frames from 2 actions")
    assert said.endswith("; left out: 1 rejected") and len(ds) == 1


def _broken(tmp_path):
    """(name, bag messages, extra types, config kwargs, the line's tail) of each kind of bag
    that cannot give a dataset."""
    frames, moves = _frames(5), [MOVE] * 4
    good = _messages(frames, moves)
    far = MOVE.copy()
    far[3] = 1.0
    odd = _frames(5)
    odd[2] = np.zeros((4, 4, 3), np.uint8)
    three = action_to_msg(MOVE, 100)
    three.poses.append(three.poses[0])
    elsewhere = action_to_msg(MOVE, 100, frame_id="map")
    return [
        ("no images", [m for m in good if m[0] != CAMERA], None, {},
         "no images on /ha/camera/image"),
        ("no actions", [m for m in good if m[0] != ACTION], None, {},
         "no actions on /ha/action"),
        ("unpaired stamp", _messages(frames, moves, shift=7), None, {},
         "/ha/action at stamp 107: no image on /ha/camera/image has its stamp"),
        ("changing size", _messages(odd, moves), None, {},
         "/ha/camera/image at stamp 102: the image is 4x4, the first was 8x8"),
        ("outside the workspace", _messages(frames, [MOVE, far, MOVE, MOVE]), None, {},
         "/ha/action at stamp 101: place [1.05, 0.05, 0.02] is outside the workspace"),
        ("wrong type", good, {ACTION: "sensor_msgs/msg/Image"}, {},
         "/ha/action holds sensor_msgs/msg/Image, expected geometry_msgs/msg/PoseArray"),
        ("three poses", [(ACTION, serialize_message(three))] + good, None, {},
         "/ha/action at stamp 100: action needs exactly 2 poses [pick, place], got 3"),
        ("wrong frame", [(ACTION, serialize_message(elsewhere))] + good, None, {},
         "/ha/action at stamp 100: action must be in frame 'table', got 'map'"),
        ("no CDR", [(ACTION, b"\x00\x01\x00\x00garbage")] + good, None, {},
         "/ha/action at 1000 ns: no CDR geometry_msgs/msg/PoseArray"),
        ("no result", good[:-1], None, {},
         "/ha/action at stamp 103: no status on /ha/episode/status tells its result"),
        ("no frame after", _messages(frames, moves, status=False)[:-1], None, {},
         "/ha/action at stamp 103: no image on /ha/camera/image after it"),
        ("no image before", good[1:], None, {"action_type": "pose-array"},
         "/ha/action at stamp 100: no image on /ha/camera/image before it"),
        ("too short", good, None, {"length": 6},
         "no 5 chained actions on /ha/action (4 paired); give a smaller --length"),
        ("no env", _messages(frames, moves, status=False), None, {},
         "no status on /ha/episode/status to tell the env; give --env"),
        ("side not a multiple of 4", _messages(_frames(5, side=6), moves), None, {},
         "/ha/camera/image's images are 6x6; dSLATE needs a side that is a multiple of 4"),
        ("bad encoding", [(CAMERA, serialize_message(_mono()))] + good, None, {},
         "/ha/camera/image at stamp 5: image encoding must be rgb8 (or bgr8), got 'mono8'"),
    ]


def _mono():
    msg = image_to_msg(np.zeros((8, 8, 3), np.uint8), 5)
    msg.encoding = "mono8"
    return msg


def _flag(key, value):
    return [f"--{key.replace('_', '-')}", str(value)]


@pytest.mark.parametrize("kind", range(16))
def test_a_bag_that_cannot_give_a_dataset_is_one_line_and_nothing_is_written(capsys, tmp_path,
                                                                             kind):
    name, messages, types, kwargs, says = _broken(tmp_path)[kind]
    bag = _bag(tmp_path / "bag", messages, types)
    out = tmp_path / "ds"
    argv = ["data", "import", "--bag", bag, "--out", out]
    for key, value in kwargs.items():
        argv += _flag(key, value)
    code, line = refused(capsys, *argv)
    assert code == 2 and line.startswith(f"ha data: error: bag {bag}") and says in line, name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]  # nothing else, no staging


def test_an_output_that_holds_files_or_a_missing_bag_is_refused(capsys, tmp_path):
    bag = _bag(tmp_path / "bag", _messages(_frames(5), [MOVE] * 4))
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    code, line = refused(capsys, "data", "import", "--bag", bag, "--out", tmp_path / "full")
    assert code == 2 and line.endswith("is not empty; import into a new directory")
    assert [p.name for p in (tmp_path / "full").iterdir()] == ["keep.txt"]
    code, line = refused(capsys, "data", "import", "--bag", tmp_path / "nowhere", "--out",
                         tmp_path / "ds")
    assert code == 2 and line.endswith("nowhere does not exist")
    assert not (tmp_path / "ds").exists()


def test_a_recorded_dslate_demo_imports_too(dslate_recording, tmp_path):
    """The dSLATE stack's bag (perception's slot states, overlay and markers beside the
    frames) imports with the same defaults."""
    bag, status = dslate_recording
    ds, said = import_bag(bag, tmp_path / "ds", BagImportConfig(length=2))
    assert len(ds) == status.step and ds.meta["num_objects"] == 5
    assert said.startswith(f"{status.step} episodes of 2 frames from {status.step} actions")


def test_a_status_that_came_after_the_next_action_still_pairs_right(tmp_path):
    """The recorder's topics keep their own order only: a step's status may come after the
    action chosen on its frame."""
    frames = _frames(5)
    messages = _messages(frames, [MOVE * (1 + t / 10) for t in range(4)])
    late = []
    for topic, data in messages:  # each step's status after the next action (or at the end)
        late.append((topic, data))
        if topic == ACTION and len(late) > 4 and late[-2][0] == STATUS:
            late[-2], late[-1] = late[-1], late[-2]
    assert [t for t, _ in late] != [t for t, _ in messages]
    ds, said = import_bag(_bag(tmp_path / "bag", late), tmp_path / "ds", BagImportConfig())
    arrays = ds.load(("images", "actions"))
    assert said.startswith("1 episodes of 5 frames from 4 actions")
    assert arrays["images"][0, :, 0, 0, 0].tolist() == [0, 10, 20, 30, 40]
    assert np.allclose(arrays["actions"][0, :, 0], [MOVE[0] * (1 + t / 10) for t in range(4)])
