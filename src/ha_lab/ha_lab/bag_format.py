"""rosbag2's text formats, as its Jazzy storage layer writes and reads them (no rclpy here):

* ``metadata.yaml`` (format version 9, ``rosbag2_storage/yaml.hpp``), emitted in yaml-cpp's
  block layout; versions 4 to 9 are read;
* a topic's offered QoS profiles (``rosbag2_storage/qos.cpp``): version 9 names the policies
  (``keep_last``, ``reliable``, ``transient_local``), older versions number them; the MCAP
  channel's ``offered_qos_profiles`` metadata is that list dumped as YAML text;
* a type's ``ros2msg`` message definition (the root definition, then each dependency after a line
  of 80 ``=`` and ``MSG: package/msg/Type``, as docs/message_definition_encoding.md of rosbag2
  says) and its type hash (``RIHS01_...``), both from ``rosbags``' Jazzy type store.

A QoS profile is a plain dict in version 9's form (:func:`qos_dict`); :class:`TopicInfo` is one
entry of ``topics_with_message_count``.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field, replace
from functools import lru_cache

from ha_msgs_py.errors import UsageError

__all__ = ["BAG_VERSION", "ROS_DISTRO", "TopicInfo", "metadata_dict", "metadata_yaml",
           "msgdef", "parse_metadata", "parse_qos", "qos_dict", "qos_yaml", "serialized_metadata",
           "type_hash"]

#: rosbag2 metadata version written (Jazzy's)
BAG_VERSION = 9
#: the distribution whose message definitions and type hashes the bags carry
ROS_DISTRO = "jazzy"

# rmw's policy enums (rmw/types.h) by value, named as rmw_qos_*_policy_to_str names them
_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
               "best_available")
_POLICIES = {"history": _HISTORY, "reliability": _RELIABILITY, "durability": _DURABILITY,
             "liveliness": _LIVELINESS}
_TIMES = ("deadline", "lifespan", "liveliness_lease_duration")
_QOS_KEYS = ("history", "depth", "reliability", "durability", "deadline", "lifespan",
             "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions")


def _time(nanoseconds: int) -> dict[str, int]:
    return {"sec": nanoseconds // 10**9, "nsec": nanoseconds % 10**9}


def qos_dict(profile) -> dict:
    """A QoS profile in metadata version 9's form. ``profile`` is an rclpy ``QoSProfile`` (or
    anything with its policy enums, ``depth`` and durations), or such a dict already."""
    if isinstance(profile, dict):
        return parse_qos([profile])[0]

    def duration(name: str) -> dict[str, int]:
        value = getattr(profile, name, None)
        return _time(int(getattr(value, "nanoseconds", 0)) if value is not None else 0)

    liveliness = getattr(profile, "liveliness", None)
    return {"history": _HISTORY[int(profile.history.value)], "depth": int(profile.depth),
            "reliability": _RELIABILITY[int(profile.reliability.value)],
            "durability": _DURABILITY[int(profile.durability.value)],
            "deadline": duration("deadline"), "lifespan": duration("lifespan"),
            "liveliness": _LIVELINESS[int(liveliness.value) if liveliness is not None else 1],
            "liveliness_lease_duration": duration("liveliness_lease_duration"),
            "avoid_ros_namespace_conventions": bool(
                getattr(profile, "avoid_ros_namespace_conventions", False))}


def parse_qos(profiles) -> list[dict]:
    """Offered QoS profiles as any metadata version holds them (YAML text or a list; policies
    named or numbered) -> version 9's dicts. UsageError names what is wrong."""
    import yaml

    if isinstance(profiles, str):
        try:
            profiles = yaml.safe_load(profiles) if profiles.strip() else []
        except yaml.YAMLError as exc:
            raise UsageError(f"offered_qos_profiles is no YAML: {exc}") from None
    if not isinstance(profiles, list):
        raise UsageError(f"offered_qos_profiles is no list: {profiles!r}")
    out = []
    for p in profiles:
        if not isinstance(p, dict) or set(p) != set(_QOS_KEYS):
            raise UsageError(f"a QoS profile needs the keys {', '.join(_QOS_KEYS)}: {p!r}")
        q = dict(p)
        for key, names in _POLICIES.items():
            value = q[key]
            if isinstance(value, int) and 0 <= value < len(names):
                q[key] = names[value]
            elif value not in names:
                raise UsageError(f"QoS {key} {value!r} is none of {', '.join(names)}")
        for key in _TIMES:
            t = q[key]
            if not (isinstance(t, dict) and set(t) == {"sec", "nsec"}
                    and all(isinstance(v, int) and v >= 0 for v in t.values())):
                raise UsageError(f"QoS {key} {t!r} is no {{sec, nsec}} of integers")
            q[key] = {"sec": t["sec"], "nsec": t["nsec"]}
        if not isinstance(q["depth"], int) or q["depth"] < 0:
            raise UsageError(f"QoS depth {q['depth']!r} is no count")
        q["avoid_ros_namespace_conventions"] = bool(q["avoid_ros_namespace_conventions"])
        out.append({k: q[k] for k in _QOS_KEYS})
    return out


# ---- yaml-cpp's block layout ---------------------------------------------------------------
_PLAIN = re.compile(r"^[A-Za-z_/][A-Za-z0-9_./-]*$")


def _scalar(value) -> str:
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    text = str(value)
    if _PLAIN.match(text) and text.lower() not in ("true", "false", "yes", "no", "on", "off",
                                                   "null", "y", "n"):
        return text
    return json.dumps(text)  # a double-quoted YAML scalar ("" for an empty one)


def _emit(value, indent: int, lines: list[str], lead: str = "") -> None:
    """``value`` (a dict, list or scalar) at ``indent`` spaces; ``lead`` is a pending ``- ``."""
    pad = " " * indent
    if isinstance(value, dict):
        for i, (key, item) in enumerate(value.items()):
            head = ((lead or pad) if i == 0 else pad) + f"{key}:"
            if isinstance(item, (dict, list)) and item:
                lines.append(head)
                _emit(item, indent + 2, lines)
            elif isinstance(item, (dict, list)):
                lines.append(head)
                lines.append(pad + "  " + ("{}" if isinstance(item, dict) else "[]"))
            else:
                lines.append(f"{head} {_scalar(item)}")
    elif isinstance(value, list):
        for item in value:
            if isinstance(item, dict) and item:
                _emit(item, indent + 2, lines, lead=pad + "- ")
            else:
                lines.append(pad + "- " + _scalar(item))
    else:
        lines.append(lead + _scalar(value))


def _yaml(value) -> str:
    lines: list[str] = []
    _emit(value, 0, lines)
    return "\n".join(lines)


def qos_yaml(profiles: list[dict]) -> str:
    """The MCAP channel's ``offered_qos_profiles`` text (yaml-cpp's ``YAML::Dump``)."""
    return _yaml([qos_dict(p) for p in profiles])


# ---- metadata.yaml -------------------------------------------------------------------------
@dataclass(frozen=True)
class TopicInfo:
    """One recorded topic: its resolved name, ROS type, serialization format, offered QoS
    profiles (version 9 dicts), type hash (empty where unknown) and message count."""

    name: str
    type: str
    serialization_format: str = "cdr"
    offered_qos_profiles: list = field(default_factory=list)
    type_description_hash: str = ""
    message_count: int = 0

    def counted(self, n: int) -> TopicInfo:
        return replace(self, message_count=n)


def metadata_dict(files: list[tuple[str, int, int, int]], topics: list[TopicInfo],
                  ros_distro: str = ROS_DISTRO) -> dict:
    """``rosbag2_bagfile_information`` of a bag whose ``files`` are (relative path, first and
    last receive time in ns, messages) each; times of a file without messages are 0."""
    timed = [(s, e) for _, s, e, n in files if n]
    start = min((s for s, _ in timed), default=0)
    end = max((e for _, e in timed), default=0)
    return {
        "version": BAG_VERSION, "storage_identifier": "mcap",
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(n for *_, n in files),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type,
                                "serialization_format": t.serialization_format,
                                "offered_qos_profiles": [qos_dict(q)
                                                         for q in t.offered_qos_profiles],
                                "type_description_hash": t.type_description_hash},
             "message_count": t.message_count} for t in topics],
        "compression_format": "", "compression_mode": "",
        "relative_file_paths": [f for f, *_ in files],
        "files": [{"path": f, "starting_time": {"nanoseconds_since_epoch": s if n else 0},
                   "duration": {"nanoseconds": e - s if n else 0}, "message_count": n}
                  for f, s, e, n in files],
        "custom_data": None, "ros_distro": ros_distro,
    }


def metadata_yaml(info: dict) -> str:
    """metadata.yaml's text of :func:`metadata_dict`'s ``info``."""
    return _yaml({"rosbag2_bagfile_information": info}) + "\n"


def serialized_metadata(info: dict) -> str:
    """The ``serialized_metadata`` of the MCAP file's ``rosbag2`` metadata record: ``info``
    itself, as rosbag2's ``update_metadata`` dumps it."""
    return _yaml(info)


def _get(node: dict, key: str, kind, where: str):
    if not isinstance(node, dict) or key not in node:
        raise UsageError(f"{where} has no {key!r}")
    value = node[key]
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise UsageError(f"{where}: {key} {value!r} is no {getattr(kind, '__name__', kind)}")
    return value


def parse_metadata(text: str) -> dict:
    """metadata.yaml's text (versions 4 to 9) -> ``{"version", "storage_identifier",
    "relative_file_paths", "ros_distro", "topics": [TopicInfo], "message_count",
    "starting_time", "duration"}`` (times in ns). UsageError names what is wrong."""
    import yaml

    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise UsageError(f"no YAML: {' '.join(str(exc).split())}") from None
    info = _get(doc, "rosbag2_bagfile_information", dict, "the file")
    version = _get(info, "version", int, "rosbag2_bagfile_information")
    if not 4 <= version <= BAG_VERSION:
        raise UsageError(f"metadata version {version} is not one of 4..{BAG_VERSION}")
    topics = []
    for i, entry in enumerate(_get(info, "topics_with_message_count", list, "the bag")):
        where = f"topics_with_message_count[{i}]"
        meta = _get(entry, "topic_metadata", dict, where)
        topics.append(TopicInfo(
            _get(meta, "name", str, where), _get(meta, "type", str, where),
            _get(meta, "serialization_format", str, where),
            parse_qos(meta.get("offered_qos_profiles", [])),
            str(meta.get("type_description_hash") or ""),
            _get(entry, "message_count", int, where)))
    files = _get(info, "relative_file_paths", list, "the bag")
    if not all(isinstance(f, str) and f for f in files):
        raise UsageError(f"relative_file_paths {files!r} are not all file names")
    return {"version": version,
            "storage_identifier": _get(info, "storage_identifier", str, "the bag"),
            "relative_file_paths": files, "ros_distro": str(info.get("ros_distro") or ""),
            "topics": topics, "message_count": _get(info, "message_count", int, "the bag"),
            "starting_time": _get(_get(info, "starting_time", dict, "the bag"),
                                  "nanoseconds_since_epoch", int, "starting_time"),
            "duration": _get(_get(info, "duration", dict, "the bag"), "nanoseconds", int,
                             "duration")}


# ---- message definitions and type hashes ---------------------------------------------------
@lru_cache(maxsize=1)
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


_DELIMITER = re.compile(r"^MSG: ([^/\s]+)/([^/\s]+)$", re.M)


@lru_cache(maxsize=None)
def msgdef(msgtype: str) -> str:
    """The ``ros2msg`` definition of ``msgtype`` (e.g. ``sensor_msgs/msg/Image``), every
    dependency named ``package/msg/Type`` as rosbag2 names them; KeyError for an unknown type."""
    text, _ = _typestore().generate_msgdef(msgtype, ros_version=2)
    return _DELIMITER.sub(r"MSG: \1/msg/\2", text)


@lru_cache(maxsize=None)
def type_hash(msgtype: str) -> str:
    """The RIHS01 type hash of ``msgtype`` (what rclpy's publishers announce)."""
    return _typestore().hash_rihs01(msgtype)
