"""numpy <-> standard ROS 2 messages for HA's topics (no rosidl build, no cv_bridge).

============== ================================ ==============================================
what           message                          layout
============== ================================ ==============================================
image          sensor_msgs/Image                rgb8 (bgr8 accepted and flipped), [H, W, 3]
Entities       sensor_msgs/PointCloud2          1 x K points; float32 ``x``, ``y``, ``z`` (where
                                                to draw the slot), ``identity`` (Dz), ``state``
                                                (Ds), ``attn`` (N)
action         geometry_msgs/PoseArray          poses [pick w, place w + Δw], table frame
status         diagnostic_msgs/DiagnosticArray  one DiagnosticStatus, values = EpisodeStatus
EntitiesInfo   std_msgs/String                  JSON (:mod:`.entities_info`)
============== ================================ ==============================================

PointCloud2 is the one standard message with a Header (slot states keep their image's stamp and
frame) *and* named, typed fields: a (K, 3 + Dz + Ds + N) float32 table in one buffer that
``ros2 topic echo`` labels. Only coordinates are named ``x``, ``y``, ``z`` (RViz and Foxglove draw
each slot there); the slot's identity z travels as ``identity``.

Every decoder validates its input and raises :class:`CodecError` with the reason (nodes log it).
"""
from __future__ import annotations

import array
import json
import math
from dataclasses import MISSING, asdict, dataclass, fields

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseArray
from sensor_msgs.msg import Image, PointCloud2, PointField
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import ImageMarker

from .entities import Entities, EntitiesError
from .errors import CodecError, UsageError
from .palette import PALETTE
from .topics import CAMERA_FRAME, TABLE_FRAME

__all__ = ["EpisodeStatus", "NO_EPISODE", "action_from_json", "action_to_json", "entities_to_msg",
           "image_to_msg", "msg_to_action", "msg_to_entities", "msg_to_image", "msg_to_status",
           "action_to_msg", "slots_to_image_marker", "stamp_ns", "status_to_msg", "time_msg"]

#: where to draw a slot (x, y, z: coordinates), then its identity z, state s and mask attn
_SLOT_FIELDS = ("x", "y", "z", "identity", "state", "attn")
_STATUS_NAME = "ha/episode"


# ---- stamps ---------------------------------------------------------------------------------
def time_msg(ns: int) -> Time:
    """builtin_interfaces/Time from integer nanoseconds."""
    ns = int(ns)
    if ns < 0:
        raise CodecError(f"stamp must be >= 0 ns, got {ns}")
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_ns(msg) -> int:
    """The ``header.stamp`` of a stamped message (or a Time itself) as integer nanoseconds."""
    t = msg.header.stamp if hasattr(msg, "header") else msg
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def _header(msg, stamp: int, frame_id: str) -> None:
    msg.header.stamp = time_msg(stamp)
    msg.header.frame_id = frame_id


# ---- images ---------------------------------------------------------------------------------
def image_to_msg(image: np.ndarray, stamp: int, frame_id: str = CAMERA_FRAME) -> Image:
    """uint8 [H, W, 3] RGB -> sensor_msgs/Image rgb8 (through array.array, no per-pixel loop)."""
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or 0 in img.shape:
        raise CodecError(f"image must be non-empty uint8 [H, W, 3], got {img.dtype} {img.shape}")
    msg = Image()
    _header(msg, stamp, frame_id)
    msg.height, msg.width = int(img.shape[0]), int(img.shape[1])
    msg.encoding, msg.is_bigendian, msg.step = "rgb8", 0, int(img.shape[1]) * 3
    msg.data = array.array("B", np.ascontiguousarray(img).tobytes())
    return msg


def msg_to_image(msg: Image, expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """sensor_msgs/Image (rgb8 or bgr8) -> uint8 [H, W, 3] RGB (a copy).

    ``expected_size`` = (H, W) rejects images of any other size (a model's input size).
    """
    if msg.encoding not in ("rgb8", "bgr8"):
        raise CodecError(f"image encoding must be rgb8 (or bgr8), got {msg.encoding!r}")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise CodecError(f"image is empty ({h}x{w})")
    if step < 3 * w:
        raise CodecError(f"image step {step} is below width*3 = {3 * w}")
    if len(msg.data) != h * step:
        raise CodecError(f"image data holds {len(msg.data)} bytes, header says {h}x{step}")
    if expected_size is not None and (h, w) != tuple(expected_size):
        raise CodecError(f"image is {h}x{w}, expected {expected_size[0]}x{expected_size[1]}")
    rows = np.frombuffer(msg.data, np.uint8).reshape(h, step)
    img = rows[:, : 3 * w].reshape(h, w, 3)
    return img[..., ::-1].copy() if msg.encoding == "bgr8" else img.copy()


# ---- slot states ----------------------------------------------------------------------------
def entities_to_msg(entities: Entities, stamp: int, frame_id: str = CAMERA_FRAME,
                    xy: np.ndarray | None = None) -> PointCloud2:
    """Unbatched Entities (z [K, Dz], s [K, Ds], attn [K, N]) -> PointCloud2, one point a slot.

    ``xy`` [K, 2]: where to draw each slot (the x-y an oracle state carries); by default the
    attention-mask centroid (:meth:`Entities.centroids`). The ``z`` coordinate is 0.
    """
    if entities.batch_shape:
        raise CodecError(f"only an unbatched set of slots fits one message, got batch "
                         f"{entities.batch_shape}")
    k = entities.num_slots
    pos = entities.centroids() if xy is None else np.asarray(xy, np.float32)
    if pos.shape != (k, 2) or not np.all(np.isfinite(pos)):
        raise CodecError(f"display positions must be {k} finite x-y pairs, got {pos.shape}")
    parts = [pos, np.zeros((k, 1), np.float32), entities.z, entities.s, entities.attn]
    msg = PointCloud2()
    _header(msg, stamp, frame_id)
    widths, offset = (1, 1, 1) + tuple(p.shape[-1] for p in parts[2:]), 0
    for name, width in zip(_SLOT_FIELDS, widths):
        if width < 1:
            raise CodecError(f"entity field {name} has width 0")
        msg.fields.append(PointField(name=name, offset=offset, datatype=PointField.FLOAT32,
                                     count=width))
        offset += 4 * width
    table = np.ascontiguousarray(np.concatenate(parts, axis=-1), dtype="<f4")
    msg.height, msg.width = 1, int(table.shape[0])
    msg.is_bigendian, msg.is_dense = False, True
    msg.point_step, msg.row_step = offset, offset * int(table.shape[0])
    msg.data = array.array("B", table.tobytes())
    return msg


def msg_to_entities(msg: PointCloud2) -> Entities:
    """PointCloud2 of :func:`entities_to_msg` -> Entities (validated, finite; x, y, z dropped)."""
    names = tuple(f.name for f in msg.fields)
    if names != _SLOT_FIELDS:
        raise CodecError(f"slot-state fields must be {_SLOT_FIELDS}, got {names}")
    offset, widths = 0, []
    for f in msg.fields:
        if (f.datatype != PointField.FLOAT32 or f.count < 1 or f.offset != offset
                or (f.name in "xyz" and f.count != 1)):
            raise CodecError(f"field {f.name!r} must be contiguous FLOAT32 with count >= 1 (1 for "
                             f"a coordinate)")
        widths.append(int(f.count))
        offset += 4 * int(f.count)
    k = int(msg.width) * int(msg.height)
    if msg.height != 1 or k < 1:
        raise CodecError(f"slot states must be 1 x K with K >= 1, got {msg.height} x {msg.width}")
    if msg.point_step != offset or msg.row_step != offset * k or len(msg.data) != offset * k:
        raise CodecError(f"slot-state buffer holds {len(msg.data)} bytes; {k} slots x {offset} "
                         f"bytes expected (point_step {msg.point_step}, row_step {msg.row_step})")
    dtype = ">f4" if msg.is_bigendian else "<f4"
    table = np.frombuffer(msg.data, dtype).reshape(k, offset // 4).astype(np.float32)
    _, _, _, z, s, attn = np.split(table, np.cumsum(widths)[:-1], axis=1)
    try:
        return Entities(z, s, attn)
    except EntitiesError as exc:
        raise CodecError(str(exc)) from None


# ---- actions --------------------------------------------------------------------------------
# ---- image annotations ------------------------------------------------------------------------
def slots_to_image_marker(slots: np.ndarray, centres: np.ndarray, stamp: int,
                          frame_id: str = CAMERA_FRAME, size: float = 4.0):
    """Slot indices [P] at pixel centres [P, 2] (x, y) of a camera frame -> one
    visualization_msgs/ImageMarker of type POINTS, stamped like the frame: a point per slot in
    its ``palette`` colour (the overlay's and the markers'), ``size`` pixels across. Foxglove's
    Image panel draws it over the image of the same stamp. (Jazzy's visualization_msgs has no
    ImageMarkerArray, so all slots ride in one marker.)"""
    msg = ImageMarker(ns="slots", id=0, type=ImageMarker.POINTS, action=ImageMarker.ADD,
                      scale=float(size))
    _header(msg, stamp, frame_id)
    colours = PALETTE[np.asarray(slots, int) % len(PALETTE)] / 255.0
    msg.points = [Point(x=float(x), y=float(y)) for x, y in np.asarray(centres, float)]
    msg.outline_colors = [ColorRGBA(r=float(r), g=float(g), b=float(b), a=1.0)
                          for r, g, b in colours]
    return msg


def action_to_msg(action: np.ndarray, stamp: int, frame_id: str = TABLE_FRAME) -> PoseArray:
    """(w, Δw) [6] -> PoseArray [pick w, place w + Δw], stamped with the observation's stamp."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (6,) or not np.all(np.isfinite(a)):
        raise CodecError(f"action must be 6 finite numbers (w, Δw), got {a.tolist()}")
    msg = PoseArray()
    _header(msg, stamp, frame_id)
    for point in (a[:3], a[:3] + a[3:]):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in point)
        pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


def msg_to_action(msg: PoseArray, frame_id: str = TABLE_FRAME) -> np.ndarray:
    """PoseArray [pick, place] -> (w, Δw) float32 [6]; validates the frame and finiteness."""
    if msg.header.frame_id != frame_id:
        raise CodecError(f"action must be in frame {frame_id!r}, got {msg.header.frame_id!r}")
    if len(msg.poses) != 2:
        raise CodecError(f"action needs exactly 2 poses [pick, place], got {len(msg.poses)}")
    pick, place = (np.array([p.position.x, p.position.y, p.position.z]) for p in msg.poses)
    if not (np.all(np.isfinite(pick)) and np.all(np.isfinite(place))):
        raise CodecError(f"action has non-finite values: pick {pick.tolist()}, place "
                         f"{place.tolist()}")
    return np.concatenate([pick, place - pick]).astype(np.float32)


def action_to_json(action: np.ndarray, observation_stamp: int, goal_stamp: int, **extra) -> str:
    """The select-action service's answer (std_srvs/Trigger message): the action and its stamps."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (6,) or not np.all(np.isfinite(a)):
        raise CodecError(f"action must be 6 finite numbers (w, Δw), got {a.tolist()}")
    body = {"pick": a[:3].tolist(), "place": (a[:3] + a[3:]).tolist(), "action": a.tolist(),
            "observation_stamp_ns": int(observation_stamp), "goal_stamp_ns": int(goal_stamp),
            **extra}
    return json.dumps(body)


def action_from_json(text: str) -> tuple[np.ndarray, dict]:
    """Inverse of :func:`action_to_json`: ((w, Δw) float32 [6], the whole decoded body)."""
    try:
        body = json.loads(text)
        a = np.asarray(body["action"], dtype=np.float64)
        int(body["observation_stamp_ns"]), int(body["goal_stamp_ns"])
    except (ValueError, KeyError, TypeError) as exc:
        raise CodecError(f"select-action answer is not an action JSON: {exc}") from None
    if a.shape != (6,) or not np.all(np.isfinite(a)):
        raise CodecError(f"select-action answer has a bad action {a.tolist()}")
    return a.astype(np.float32), body


# ---- episode status -------------------------------------------------------------------------
#: what the status says before the first task (a sim bridge started with ``autostart:=false``)
NO_EPISODE = "no episode: waiting for ha/reset"


@dataclass(frozen=True)
class EpisodeStatus:
    """What the sim bridge says about the running episode.

    ``num_constraints``, ``satisfied`` (indices of the constrained objects at their goal) and
    ``fractional_success`` are None for an external goal: the sim keeps its scene but cannot
    tell which of its objects the submitted picture constrains. ``objects`` is the scene's object
    count (perception takes K = objects + 1 from it) and ``image_size`` the side of its camera
    and goal images (perception's ``image_size`` 0 takes that side); None from a sim bridge
    that does not say.
    Episode -1 (:data:`NO_EPISODE`): no task has started yet.
    """

    env: str
    episode: int
    step: int
    horizon: int
    goal_source: str  #: "task" (sampled on reset) or "external" (submitted on the goal topic)
    observation_stamp_ns: int
    goal_stamp_ns: int
    action_status: str  #: an env ACTION_STATUSES entry, or "rejected: <reason>"
    terminated: bool
    truncated: bool
    num_constraints: int | None = None
    satisfied: tuple[int, ...] | None = None
    fractional_success: float | None = None
    objects: int | None = None
    image_size: int | None = None

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


def status_to_msg(status: EpisodeStatus, stamp: int) -> DiagnosticArray:
    """EpisodeStatus -> DiagnosticArray with one DiagnosticStatus named ``ha/episode``."""
    msg = DiagnosticArray()
    _header(msg, stamp, "")
    item = DiagnosticStatus(name=_STATUS_NAME, hardware_id=status.env)
    warn = status.action_status.startswith("rejected") or (status.truncated
                                                           and not status.terminated)
    item.level = DiagnosticStatus.WARN if warn else DiagnosticStatus.OK
    state = "solved" if status.terminated else "truncated" if status.truncated else "running"
    item.message = (f"episode {status.episode} {state}, step {status.step}/{status.horizon}"
                    if status.episode >= 0 else NO_EPISODE)
    for key, value in ((k, v) for k, v in asdict(status).items() if v is not None):
        if key == "satisfied":
            value = ",".join(str(i) for i in value)
        elif isinstance(value, bool):
            value = "true" if value else "false"
        item.values.append(KeyValue(key=key, value=str(value)))
    msg.status.append(item)
    return msg


def msg_to_status(msg: DiagnosticArray) -> EpisodeStatus:
    """DiagnosticArray from :func:`status_to_msg` -> EpisodeStatus (validated)."""
    items = [s for s in msg.status if s.name == _STATUS_NAME]
    if len(items) != 1:
        raise CodecError(f"status must hold exactly one {_STATUS_NAME!r} entry, got {len(items)}")
    values = {kv.key: kv.value for kv in items[0].values}
    out = {}
    try:
        for f in fields(EpisodeStatus):
            if f.name in values:
                out[f.name] = _parse_status_value(f.name, values[f.name])
            elif f.default is MISSING:  # only the constraint bookkeeping may be absent
                raise KeyError(f.name)
    except KeyError as exc:
        raise CodecError(f"status lacks key {exc}") from None
    except ValueError as exc:
        raise CodecError(f"status has a bad value: {exc}") from None
    return EpisodeStatus(**out)


def _parse_status_value(key: str, text: str):
    if key in ("env", "goal_source", "action_status"):
        return text
    if key in ("terminated", "truncated"):
        if text not in ("true", "false"):
            raise UsageError(f"{key}={text!r}")
        return text == "true"
    if key == "satisfied":
        return tuple(int(v) for v in text.split(",")) if text else ()
    if key == "fractional_success":
        value = float(text)
        if not math.isfinite(value):
            raise UsageError(f"{key}={text!r}")
        return value
    return int(text)
