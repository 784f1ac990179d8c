"""HA's ROS 2 interface: every topic and service name, its type, QoS and purpose (plain strings).

The stack is event driven and follows Alg. 2 over the wire::

    sim_bridge --camera image, goal image--> perception --slot states--> planner
        ^                                                                   |
        +------------------------- action [pick, place] -------------------+

Names are *relative* (no leading slash), so ``--ros-args -r __ns:=/cell1`` moves a whole stack
into its own namespace. Only standard message types are used (no rosidl build, see
docs/ROS.md); :mod:`ha_msgs_py.codecs` turns them into numpy and :mod:`ha_msgs_py.qos` holds the
profiles named in :data:`INTERFACE`.

Stamps tie the stream together: an image's ``header.stamp`` names the observation; slot states
copy the stamp of the image they were inferred from; an action carries the stamp of the
observation it was chosen for, and the sim bridge refuses an action whose stamp is not that of
its newest observation (never act on a stale observation). The episode status carries both the
observation stamp and the goal stamp of the running episode.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "ACTION",
    "CAMERA_FRAME",
    "CAMERA_IMAGE",
    "CURRENT_ENTITIES",
    "DIAGNOSTICS",
    "ENTITIES_INFO",
    "EPISODE_STATUS",
    "GOAL_ENTITIES",
    "GOAL_IMAGE",
    "INTERFACE",
    "Interface",
    "MARKERS",
    "RECORDED",
    "RESET_SERVICE",
    "SELECT_ACTION_SERVICE",
    "SLOT_ANNOTATIONS",
    "SLOT_OVERLAY",
    "TABLE_FRAME",
]

# ---- topics ------------------------------------------------------------------------------------
CAMERA_IMAGE = "ha/camera/image"
GOAL_IMAGE = "ha/goal/image"
CURRENT_ENTITIES = "ha/entities/current"
GOAL_ENTITIES = "ha/entities/goal"
ENTITIES_INFO = "ha/entities/info"
ACTION = "ha/action"
EPISODE_STATUS = "ha/episode/status"
# for people and their tools (RViz, Foxglove, diagnostic aggregators): nothing in the stack reads
# them
SLOT_OVERLAY = "ha/perception/overlay"
SLOT_ANNOTATIONS = "ha/perception/annotations"
MARKERS = "ha/planner/markers"
#: relative like the rest, so that it is /diagnostics outside a namespace (the ROS convention)
DIAGNOSTICS = "diagnostics"

# ---- services ----------------------------------------------------------------------------------
RESET_SERVICE = "ha/reset"
SELECT_ACTION_SERVICE = "ha/select_action"

# ---- frames ------------------------------------------------------------------------------------
#: the frame of w and w + Δw (the env's table frame, metres)
TABLE_FRAME = "table"
#: the frame of the camera images (and so of slot states inferred from them)
CAMERA_FRAME = "camera"


@dataclass(frozen=True)
class Interface:
    """One topic or service of the stack."""

    name: str
    type: str  #: ROS interface type, e.g. ``sensor_msgs/msg/Image``
    qos: str  #: a profile name in ha_msgs_py.qos (``"service"`` for services)
    publishers: tuple[str, ...]  #: node executables that publish (serve, for services)
    subscribers: tuple[str, ...]  #: node executables that subscribe (call, for services)
    purpose: str


INTERFACE: tuple[Interface, ...] = (
    Interface(
        CAMERA_IMAGE, "sensor_msgs/msg/Image", "CAMERA", ("sim_bridge",), ("perception",),
        "Observation o_t, rgb8. Published on reset, after every executed action and re-published "
        "with the same stamp every `republish_period` s (a best-effort stream may drop frames).",
    ),
    Interface(
        GOAL_IMAGE, "sensor_msgs/msg/Image", "LATCHED", ("sim_bridge", "submit_goal"),
        ("perception", "sim_bridge"),
        "Goal observation o_g, rgb8, latched. The sim bridge publishes the task's goal on reset; "
        "an image from anyone else (any QoS: the sim bridge subscribes with qos.GOAL_IN) replaces "
        "the goal of the running episode (external goal); the sim bridge stamps it on receipt "
        "and re-publishes it latched, so that perception and late joiners get the adopted goal.",
    ),
    Interface(
        CURRENT_ENTITIES, "sensor_msgs/msg/PointCloud2", "LATCHED", ("perception", "sim_bridge"),
        ("planner",),
        "Slot states h_t = (z, s, attn) of the newest observation, one point per slot, stamped "
        "like the image they came from. Latched so that a restarted planner can act at once. "
        "The sim bridge publishes ground truth here when `entities:=oracle`.",
    ),
    Interface(
        GOAL_ENTITIES, "sensor_msgs/msg/PointCloud2", "LATCHED", ("perception", "sim_bridge"),
        ("planner",),
        "Goal constraints h_g = (z, s, attn) of the goal image, stamped like it; latched.",
    ),
    Interface(
        ENTITIES_INFO, "std_msgs/msg/String", "LATCHED", ("perception", "sim_bridge"),
        ("planner",),
        "Which source makes the slot states (oracle | dslate), its checkpoint and the widths "
        "(Dz, Ds, N), as JSON (entities_info.EntitiesInfo); latched. The planner refuses slot "
        "states that do not match its graph.",
    ),
    Interface(
        ACTION, "geometry_msgs/msg/PoseArray", "ACTION", ("planner",), ("sim_bridge",),
        "Pick-and-place action as poses [pick w, place w + Δw] in the table frame, stamped with "
        "the observation it was chosen for.",
    ),
    Interface(
        EPISODE_STATUS, "diagnostic_msgs/msg/DiagnosticArray", "LATCHED", ("sim_bridge",),
        ("planner",),
        "Episode bookkeeping: episode id, step, horizon, satisfied constraints, fractional "
        "success, last action status, observation and goal stamps (see codecs.EpisodeStatus).",
    ),
    Interface(
        SLOT_OVERLAY, "sensor_msgs/msg/Image", "LATCHED", ("perception",), (),
        "Debug image, rgb8: the camera image with each slot's mask in its colour and its index at "
        "the mask's centre (`overlay_period` > 0 turns it on, at most once per period; off by "
        "default).",
    ),
    Interface(
        SLOT_ANNOTATIONS, "visualization_msgs/msg/ImageMarker", "LATCHED", ("perception",), (),
        "Each camera frame's slot centres (the overlay's label positions) as one image marker of "
        "points in pixels, a point per slot in its colour, stamped like the frame: Foxglove's "
        "Image panel draws them over the camera image (`annotations`, on by default).",
    ),
    Interface(
        MARKERS, "visualization_msgs/msg/MarkerArray", "LATCHED", ("planner",), (),
        "What the planner sees and does, in the table frame: a sphere per entity, a cube per goal "
        "position, and the chosen pick -> place arrow labelled with its source (edge, fallback); "
        "published latched after each action of auto mode (ha_planner.markers).",
    ),
    Interface(
        DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", "DEFAULT", ("sim_bridge", "planner"),
        ("run_stack",),
        "For diagnostic tools (rqt_robot_monitor, Foxglove's diagnostics panel): the episode "
        "status again (the same message as on the status topic), and each refusal of the "
        "planner as an ERROR entry ha/planner (refusals.py), which stops the stack runner.",
    ),
    Interface(
        RESET_SERVICE, "std_srvs/srv/Trigger", "service", ("sim_bridge",), ("run_stack",),
        "Start a new task: new scene and goal; the message is a JSON summary of the episode.",
    ),
    Interface(
        SELECT_ACTION_SERVICE, "std_srvs/srv/Trigger", "service", ("planner",), ("run_stack",),
        "Alg. 2 on the newest (current, goal) pair; the message is the chosen action as JSON "
        "(see codecs.action_to_json).",
    ),
)


#: the topics a recording holds (``ha_lab.recorder``): every topic of the stack, ``diagnostics``
#: too; all relative, so that a recorder in a namespace records that namespace's stack
RECORDED: tuple[Interface, ...] = tuple(i for i in INTERFACE if i.qos != "service")
