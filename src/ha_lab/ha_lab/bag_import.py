"""Demonstrations from a rosbag2 bag into an offline dataset: ``ha data import --bag DIR``.

A bag (MCAP storage, :mod:`ha_lab.bag_read`, unfinished ones too; or sqlite3, read with
``rosbags``) of an image topic and an action topic becomes a dataset in the layout of
``ha data generate`` (:mod:`ha_sim_bridge.dataset`: the same shards, checksums and checks),
written whole or not at all. The defaults read a bag of ``ha demo --record`` as it is.

Pairing, per action in the order the bag received them (``action_type``):

* ``ha`` (HA's ``ha/action``: a PoseArray [pick w, place w + Δw] in the table frame, stamped
  with the observation it was chosen for): the frame before is the image of that stamp;
* ``pose-array`` (any PoseArray pick + place pair, stamped when it was sent, frame not
  checked): the frame before is the newest image stamped at or before the action.

The frame after is the first image after the action's result: where the bag holds HA's episode
status (``status_topic``), the status of the step taken on the action's observation is its
result, and the observation stamp it names is the frame after (the actions chosen on one
observation and its steps are matched in the order each topic holds them, so a status that the
recorder got after the next action still pairs right; an action no step came of is one a status
said was rejected, and is left out); without one, the first image stamped ``settle`` s or more
after the action. Transitions chain where one's frame after is the next one's frame before (a
reset or a gap breaks the chain), and each chain is cut into episodes of ``length`` frames
(consecutive episodes share their boundary frame; a chain's last transitions that fill no
episode are left out and counted). Images are rgb8 (bgr8 is flipped); a frame that is not square
is cropped to its centre square, and ``image_size`` resizes it (area averaging); without it
every image must have the first one's size.

A bag that cannot give a dataset (no images, no actions, an action without its frames, a
changing image size, an action outside the workspace, a message that is no CDR of its type) is
one :class:`ImportError_` line naming the topic and the stamp, and nothing is written.

The frames carry no ground truth: ``meta.json`` says ``"source": "bag"`` and the ground-truth
arrays are "unknown" (:func:`ha_sim_bridge.dataset.unlabelled_episode`); dSLATE trains and the
graph builds on the images and actions alone (``--entities dslate``).
"""
from __future__ import annotations

import bisect
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ha_msgs_py import topics
from ha_msgs_py.envs import ENV_NAMES
from ha_msgs_py.errors import CodecError, OperationError, UsageError
from ha_msgs_py.fields import check_fields, described

__all__ = ["ACTION_TYPES", "BagImportConfig", "ImportError_", "Transition", "import_bag",
           "read_transitions"]

#: the action messages read (module doc)
ACTION_TYPES = ("ha", "pose-array")
_IMAGE = "sensor_msgs/msg/Image"
_POSES = "geometry_msgs/msg/PoseArray"
_STATUS = "diagnostic_msgs/msg/DiagnosticArray"


class ImportError_(OperationError):  # noqa: N801 - ImportError is Python's own
    """A bag (or LeRobot folder) that cannot give a dataset: one line naming where."""


@dataclass(frozen=True)
class BagImportConfig:
    """How a bag's messages become a dataset (module doc)."""

    image_topic: str = described("/" + topics.CAMERA_IMAGE, "image topic (sensor_msgs/Image)")
    action_topic: str = described("/" + topics.ACTION,
                                  "action topic (geometry_msgs/PoseArray [pick, place])")
    action_type: str = described("ha", "ha: stamped with its observation, in the table frame; "
                                       "pose-array: stamped when sent", choices=ACTION_TYPES)
    status_topic: str = described("/" + topics.EPISODE_STATUS,
                                  "HA's episode status, each action's result (unused where the "
                                  "bag has none)")
    settle: float = described(0.0, "without a status: s after an action its frame after is "
                                   "taken", range=(0.0, 3600.0))
    env: str = described("", "env the frames show (default: the status's)",
                         choices=("", *ENV_NAMES))
    objects: int = described(0, "objects per scene (default: the status's)", range=(0, 64))
    length: int = described(5, "frames per dataset episode", range=(2, 10_000))
    image_size: int = described(0, "image side to resize to (0: as recorded)",
                                range=(0, 4096))
    workspace_low: tuple[float, ...] | None = described(
        None, "workspace corner x y z, m (default: the env's)", range=(-1e6, 1e6))
    workspace_high: tuple[float, ...] | None = described(
        None, "workspace corner x y z, m (default: the env's)", range=(-1e6, 1e6))
    shard_size: int = described(250, "episodes per HDF5 shard", range=(1, 10**6))

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("workspace_low", "workspace_high"):
            corner = getattr(self, name)
            if corner is not None and len(corner) != 3:
                raise UsageError(f"{name} must be 3 numbers (x y z), got {list(corner)}")


@dataclass(frozen=True)
class Transition:
    """One action with its frames: the stamps of the images before and after it."""

    before: int
    action: np.ndarray  #: (w, Δw) float32 [6]
    after: int
    stamp: int  #: the action's own stamp (for the lines that name it)


def _messages(bag: Path, wanted: set[str]) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, type, receive time, CDR) of ``wanted`` topics in the order the bag got them."""
    db3 = bag.is_dir() and any(bag.glob("*.db3"))
    if not db3:
        from .bag_read import read_bag

        for m in read_bag(bag, wanted):
            yield m.topic, m.msgtype, m.t_ns, m.data
        return
    from rosbags.rosbag2 import Reader

    try:
        with Reader(bag) as reader:
            chosen = [c for c in reader.connections if c.topic in wanted]
            for c, t_ns, data in reader.messages(connections=chosen):
                yield c.topic, c.msgtype, t_ns, bytes(data)
    except Exception as exc:  # noqa: BLE001 - rosbags' reader errors: the bag is unreadable
        raise ImportError_(f"bag {bag}: {type(exc).__name__}: {exc}") from None


class _Collected:
    """A bag's images (by stamp), actions and statuses, in receive order (module doc)."""

    def __init__(self, bag: Path, config: BagImportConfig) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.bag, self.config = bag, config
        self._store = get_typestore(Stores.ROS2_JAZZY)
        self.images: dict[int, np.ndarray] = {}
        self.actions: list[tuple[int, int, np.ndarray]] = []  #: (position, stamp, (w, Δw))
        self.statuses: list[tuple[int, object]] = []  #: (position, EpisodeStatus)
        self.shape: tuple[int, int] | None = None
        want = {config.image_topic: _IMAGE, config.action_topic: _POSES,
                config.status_topic: _STATUS}
        for position, (topic, msgtype, t_ns, data) in enumerate(_messages(bag, set(want))):
            if msgtype != want[topic]:
                raise ImportError_(f"bag {bag}: {topic} holds {msgtype}, expected "
                                   f"{want[topic]}")
            msg = self._decode(topic, msgtype, t_ns, data)
            if topic == config.image_topic:
                self._image(msg)
            elif topic == config.action_topic:
                self._action(position, msg, t_ns)
            else:
                self._status(position, msg, t_ns)

    def _decode(self, topic: str, msgtype: str, t_ns: int, data: bytes):
        try:
            return self._store.deserialize_cdr(data, msgtype)
        except Exception as exc:  # noqa: BLE001 - any decoder complaint: the message is bad
            raise ImportError_(f"bag {self.bag}: {topic} at {t_ns} ns: no CDR {msgtype} "
                               f"({type(exc).__name__})") from None

    def where(self, topic: str, stamp: int) -> str:
        return f"bag {self.bag}: {topic} at stamp {stamp}"

    def _image(self, msg) -> None:
        from ha_msgs_py.codecs import msg_to_image, stamp_ns

        stamp = stamp_ns(msg)
        try:
            image = msg_to_image(msg)
        except CodecError as exc:
            raise ImportError_(f"{self.where(self.config.image_topic, stamp)}: {exc}") from None
        if self.shape is None:
            self.shape = image.shape[:2]
        elif image.shape[:2] != self.shape and not self.config.image_size:
            raise ImportError_(f"{self.where(self.config.image_topic, stamp)}: the image is "
                               f"{image.shape[0]}x{image.shape[1]}, the first was "
                               f"{self.shape[0]}x{self.shape[1]} (give --image-size to resize "
                               f"them all)")
        self.images.setdefault(stamp, image)  # a re-publication carries the same frame

    def _action(self, position: int, msg, t_ns: int) -> None:
        from ha_msgs_py.codecs import msg_to_action, stamp_ns

        stamp = stamp_ns(msg)
        where = self.where(self.config.action_topic, stamp)
        frame = topics.TABLE_FRAME if self.config.action_type == "ha" else msg.header.frame_id
        try:
            action = msg_to_action(msg, frame_id=frame)
        except CodecError as exc:
            raise ImportError_(f"{where}: {exc}") from None
        if stamp == 0:
            raise ImportError_(f"{where} ({t_ns} ns received): an action needs the stamp of "
                               f"its header to be paired with its frames")
        self.actions.append((position, stamp, action))

    def _status(self, position: int, msg, t_ns: int) -> None:
        from ha_msgs_py.codecs import msg_to_status

        try:
            self.statuses.append((position, msg_to_status(msg)))
        except CodecError as exc:
            raise ImportError_(f"bag {self.bag}: {self.config.status_topic} at {t_ns} ns: "
                               f"{exc}") from None


def read_transitions(bag: str | os.PathLike, config: BagImportConfig,
                     ) -> tuple[_Collected, list[Transition], int]:
    """The bag's messages and its transitions in receive order (module doc), with the count of
    actions a status said were rejected."""
    path = Path(bag)
    if not path.exists():
        raise ImportError_(f"bag {path} does not exist")
    got = _Collected(path, config)
    if not got.images:
        raise ImportError_(f"bag {path}: no images on {config.image_topic}")
    if not got.actions:
        raise ImportError_(f"bag {path}: no actions on {config.action_topic}")
    stamps = sorted(got.images)
    results, refusals = _results([st for _, st in got.statuses])
    out, rejected = [], 0
    for _, stamp, action in got.actions:
        where = got.where(config.action_topic, stamp)
        before = _before(got, stamps, stamp, where)
        if got.statuses:
            if not results.get(stamp):
                if rejected == refusals:
                    raise ImportError_(f"{where}: no status on {config.status_topic} tells its "
                                       f"result, so no frame after it")
                rejected += 1  # no step came of it: one of the actions a status refused
                continue
            after = results[stamp].pop(0)
            if after not in got.images:
                raise ImportError_(f"{where}: its result names the frame {after}, which is not "
                                   f"on {config.image_topic}")
        else:
            j = bisect.bisect_left(stamps, max(stamp + round(config.settle * 1e9), before + 1))
            if j == len(stamps):
                raise ImportError_(f"{where}: no image on {config.image_topic} after it")
            after = stamps[j]
        out.append(Transition(before, action, after, stamp))
    return got, out, rejected


def _results(statuses: list) -> tuple[dict[int, list[int]], int]:
    """Per observation stamp, the new observations of the steps taken on it, in the order the
    status topic told them (one publisher's messages keep their order, whatever the other
    topics' do), and how many actions a status said were rejected (a rejection names the
    newest observation, not the action's own, so it is counted, not placed)."""
    results: dict[int, list[int]] = {}
    last: dict[int, tuple[int, int]] = {}  # episode -> (step, observation stamp) last told
    refusals = 0
    for st in statuses:
        seen = last.get(st.episode)
        if st.action_status.startswith("rejected"):
            refusals += 1
            continue  # the episode stands where it stood
        if seen is not None and st.step == seen[0] + 1:
            results.setdefault(seen[1], []).append(st.observation_stamp_ns)
        last[st.episode] = (st.step, st.observation_stamp_ns)
    return results, refusals


def _before(got: _Collected, stamps: list[int], stamp: int, where: str) -> int:
    if got.config.action_type == "ha":
        if stamp not in got.images:
            raise ImportError_(f"{where}: no image on {got.config.image_topic} has its stamp "
                               f"(an ha action names the observation it was chosen for)")
        return stamp
    j = bisect.bisect_right(stamps, stamp)
    if j == 0:
        raise ImportError_(f"{where}: no image on {got.config.image_topic} before it")
    return stamps[j - 1]


def chains(transitions: list[Transition], length: int) -> tuple[list[list[Transition]], int]:
    """Episodes of ``length - 1`` chained transitions (module doc), and how many transitions
    were left out at the chains' ends."""
    episodes: list[list[Transition]] = []
    run: list[Transition] = []
    left, last = 0, None
    for t in transitions:
        if last is not None and last.after != t.before:
            left += len(run)
            run = []
        run.append(t)
        last = t
        if len(run) == length - 1:
            episodes.append(run)
            run = []
    return episodes, left + len(run)


def _scene(got: _Collected) -> tuple[str, int]:
    """The env and object count: the config's, else the statuses'."""
    config, said = got.config, [s for _, s in got.statuses]
    env = config.env or next((s.env for s in said), "")
    where = f"bag {got.bag}: no status on {config.status_topic} to tell"
    if not env:
        raise ImportError_(f"{where} the env; give --env")
    if env not in ENV_NAMES:
        raise ImportError_(f"bag {got.bag}: {config.status_topic} names the env {env!r}, which "
                           f"is not one of {', '.join(ENV_NAMES)}; give --env")
    objects = config.objects or max((s.objects or 0 for s in said), default=0)
    if not objects:
        raise ImportError_(f"{where} the object count; give --objects")
    return env, int(objects)


def _workspace(env_name: str, objects: int, config: BagImportConfig) -> dict:
    """meta.json's workspace corners and pick threshold: the config's, else the env's."""
    from ha_sim_bridge.envs import make_env

    env = make_env(env_name, num_objects=objects)
    try:
        low = config.workspace_low or tuple(env.workspace_low.tolist())
        high = config.workspace_high or tuple(env.workspace_high.tolist())
        threshold = float(env.pick_threshold)
    finally:
        env.close()
    if not all(a <= b for a, b in zip(low, high)):
        raise UsageError(f"workspace_low {list(low)} exceeds workspace_high {list(high)}")
    return {"workspace_low": [float(v) for v in low], "workspace_high": [float(v) for v in high],
            "pick_threshold": threshold}


def _check_workspace(got: _Collected, transitions: list[Transition], bounds: dict) -> None:
    from ha_sim_bridge.envs.base import EDGE_TOLERANCE

    low = np.asarray(bounds["workspace_low"]) - EDGE_TOLERANCE
    high = np.asarray(bounds["workspace_high"]) + EDGE_TOLERANCE
    for t in transitions:
        for name, point in (("pick", t.action[:3]), ("place", t.action[:3] + t.action[3:])):
            if np.any(point < low) or np.any(point > high):
                raise ImportError_(
                    f"{got.where(got.config.action_topic, t.stamp)}: {name} "
                    f"{np.round(point.astype(float), 4).tolist()} is outside the workspace "
                    f"{bounds['workspace_low']}..{bounds['workspace_high']} (give "
                    f"--workspace-low/--workspace-high for another one)")


def _side(got: _Collected) -> int:
    h, w = got.shape
    side = got.config.image_size or min(h, w)
    if side % 4:
        raise ImportError_(f"bag {got.bag}: {got.config.image_topic}'s images are {h}x{w}; "
                           f"dSLATE needs a side that is a multiple of 4: give --image-size")
    return side


def _frame(image: np.ndarray, side: int) -> np.ndarray:
    """The centre square of ``image``, resized to ``side`` where it is another size."""
    h, w = image.shape[:2]
    n = min(h, w)
    top, left = (h - n) // 2, (w - n) // 2
    square = image[top:top + n, left:left + n]
    if n == side:
        return np.ascontiguousarray(square)
    from PIL import Image

    return np.asarray(Image.fromarray(square).resize((side, side), Image.Resampling.BOX))


def import_bag(bag: str | os.PathLike, out: str | os.PathLike, config: BagImportConfig,
               ) -> tuple[object, str]:
    """Write the dataset of ``bag`` to ``out`` (module doc); returns it opened and the line that
    says what was taken."""
    from ha_sim_bridge.dataset import FORMAT, unlabelled_episode, write_dataset

    got, transitions, rejected = read_transitions(bag, config)
    env, objects = _scene(got)
    bounds = _workspace(env, objects, config)
    _check_workspace(got, transitions, bounds)
    episodes, left = chains(transitions, config.length)
    if not episodes:
        raise ImportError_(f"bag {got.bag}: no {config.length - 1} chained actions on "
                           f"{config.action_topic} ({len(transitions)} paired); give a smaller "
                           f"--length")
    side = _side(got)
    meta = {"format": FORMAT, "env": env, "num_objects": objects, "episodes": len(episodes),
            "episode_length": config.length, "image_size": side, "seed": 0,
            "shard_size": config.shard_size, **bounds, "source": "bag"}
    frames: dict[int, np.ndarray] = {}

    def frame(stamp: int) -> np.ndarray:
        if stamp not in frames:
            frames.clear()  # an episode shares only its first frame with the one before
            frames[stamp] = _frame(got.images[stamp], side)
        return frames[stamp]

    def made():
        for run in episodes:
            images = np.stack([frame(run[0].before), *(frame(t.after) for t in run)])
            yield unlabelled_episode(images, np.stack([t.action for t in run]), objects)

    ds = write_dataset(out, meta, made())
    said = (f"{len(episodes)} episodes of {config.length} frames from {len(transitions)} "
            f"actions of bag {got.bag} ({env}, {objects} objects, {side}x{side})")
    dropped = [f"{n} {why}" for n, why in ((rejected, "rejected"),
                                           (left, "at chain ends")) if n]
    return ds, said + (f"; left out: {', '.join(dropped)}" if dropped else "")
