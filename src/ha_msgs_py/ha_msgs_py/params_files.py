"""``--params-file`` files checked before a node starts (:func:`check_params_files`, which
``node_main.run_node`` calls before rcl reads them).

rcl applies a file's sections whose node name matches the node (``/**``, ``/ns/node``, ``node``
for ``/node``; ``*`` is one name token, ``**`` any number) and ignores every other section and,
in a matching section, every key the node does not declare: a misspelt key (``objets: 7``) or a
section under a wrong node name left the node on its defaults without a word (issue #40). Here
each file must be YAML holding node names with a ``ros__parameters`` mapping each; a section
must match one of HA's nodes (:data:`NODE_NAMES`, in any namespace: one file may serve a whole
stack); in each section that matches this node every key must be one of its parameters (or one
rclpy declares on every node); and a file whose sections name this node only under another
namespace is refused too. Each refusal is one line naming the file and the section or key.
Plain Python (PyYAML, which rclpy's own tools use).
"""
from __future__ import annotations

import difflib
from collections.abc import Iterable
from pathlib import Path

from .errors import UsageError

__all__ = ["NODE_NAMES", "check_params_files", "node_name", "params_files", "section_matches",
           "set_by"]

#: the names of HA's nodes, those ``node_main.run_node`` starts
NODE_NAMES = ("sim_bridge", "perception", "planner", "recorder")
#: parameters rclpy declares on every node (qos_overrides.* too: rclpy's QoS overrides)
STANDARD = ("use_sim_time", "start_type_description_service")
#: ROS arguments that take a value (rcl's), so that a value is never read as a flag
_WITH_VALUE = ("-r", "--remap", "-p", "--param", "--params-file", "--log-level",
               "--log-file-name", "--log-config-file", "-e", "--enclave")
#: the most parameters one section may hold (nested mappings counted by leaf)
_MOST = 10_000


def _ros_arguments(argv: Iterable[str]) -> list[tuple[str, str]]:
    """(flag, value) of each ROS argument that takes a value, in order (``--ros-args`` up to
    ``--`` or the end, as often as it comes)."""
    out, inside, pending = [], False, None
    for arg in argv:
        if pending is not None:
            out.append((pending, arg))
            pending = None
        elif arg == "--ros-args":
            inside = True
        elif arg == "--":
            inside = False
        elif inside and arg in _WITH_VALUE:
            pending = arg
    return out


def params_files(argv: Iterable[str]) -> list[str]:
    """The ``--params-file`` paths among ``argv``'s ROS arguments."""
    return [value for flag, value in _ros_arguments(argv) if flag == "--params-file"]


def node_name(argv: Iterable[str], name: str) -> str:
    """The fully qualified name of the node ``name`` under ``argv``'s remappings (``__ns:=``,
    ``__node:=`` or ``__name:=``, also as ``name:__ns:=``)."""
    namespace = "/"
    new = name
    for flag, rule in _ros_arguments(argv):
        if flag not in ("-r", "--remap") or ":=" not in rule:
            continue
        lhs, rhs = rule.split(":=", 1)
        target, _, what = lhs.rpartition(":")
        if target not in ("", name):
            continue
        if what == "__ns":
            namespace = "/" + rhs.strip("/")
        elif what in ("__node", "__name"):
            new = rhs
    return namespace.rstrip("/") + "/" + new


def section_matches(key: str, fqn: str) -> bool:
    """Whether a params-file section named ``key`` applies to the node ``fqn`` (rcl's rule)."""
    def match(pattern: list[str], tokens: list[str]) -> bool:
        if not pattern:
            return not tokens
        if pattern[0] == "**":
            return any(match(pattern[1:], tokens[i:]) for i in range(len(tokens) + 1))
        return bool(tokens) and pattern[0] in ("*", tokens[0]) and match(pattern[1:], tokens[1:])

    return match(str(key).strip("/").split("/"), fqn.strip("/").split("/"))


def _leaves(mapping: dict, prefix: str = "") -> list[str]:
    """The dotted names of ``mapping``'s values (a nested mapping is a dotted prefix)."""
    out: list[str] = []
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        out += _leaves(value, name + ".") if isinstance(value, dict) else [name]
        if len(out) > _MOST:
            raise UsageError(f"more than {_MOST} parameters")
    return out


def _load(path: str):
    import yaml

    try:
        text = Path(path).read_bytes()
    except OSError as exc:
        raise UsageError(f"params file {path}: {exc.strerror or exc}") from None
    try:
        return yaml.safe_load(text)
    except (yaml.YAMLError, ValueError) as exc:
        raise UsageError(f"params file {path} is not YAML: {_why(exc)}") from None


def _why(exc: Exception) -> str:
    """PyYAML's reason in one line, with where it is."""
    mark = getattr(exc, "problem_mark", None)
    if mark is not None:
        return f"{exc.problem} at line {mark.line + 1}, column {mark.column + 1}"
    if getattr(exc, "reason", None):  # a reader error: bytes that are no text
        return f"{exc.reason} at byte {exc.position}"
    return " ".join(str(exc).split())


def _unknown(path: str, key: str, param: str, name: str, params: tuple[str, ...]) -> UsageError:
    close = difflib.get_close_matches(param, params, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return UsageError(f"params file {path}: section {key!r}: {param!r} is not a parameter of "
                      f"{name}{hint}")


def check_params_file(path: str, fqn: str, params: Iterable[str]) -> None:
    """UsageError, one line, where the file ``path`` does not suit the node ``fqn`` of parameters
    ``params`` (module doc)."""
    name = fqn.rsplit("/", 1)[-1]
    doc = _load(path)
    if doc is None:
        return  # an empty file sets nothing (rcl agrees)
    if not isinstance(doc, dict):
        raise UsageError(f"params file {path} is not a parameters file: it holds a "
                         f"{type(doc).__name__}, not node names with ros__parameters")
    own = tuple(params)
    mine, elsewhere = [], []
    for key, section in doc.items():
        if not (isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict)
                and len(section) == 1):
            raise UsageError(f"params file {path}: section {key!r} is not a ros__parameters "
                             f"mapping (node name: ros__parameters: name: value)")
        last = str(key).rstrip("/").rsplit("/", 1)[-1]
        if section_matches(key, fqn):
            mine.append(key)
            try:
                leaves = _leaves(section["ros__parameters"])
            except UsageError as exc:
                raise UsageError(f"params file {path}: section {key!r}: {exc}") from None
            for param in leaves:
                if param not in own + STANDARD and not param.startswith("qos_overrides."):
                    raise _unknown(path, key, param, name, own)
        elif last == name:
            elsewhere.append(key)
        elif last not in NODE_NAMES + ("*", "**"):
            raise UsageError(f"params file {path}: section {key!r} matches no node of the stack "
                             f"({', '.join(NODE_NAMES)}, in any namespace; /** matches any)")
    if elsewhere and not mine:
        raise UsageError(f"params file {path}: section {elsewhere[0]!r} does not match this "
                         f"node, {fqn} (name it {fqn}, or /**/{name} for any namespace)")


def check_params_files(argv: Iterable[str], name: str, params: Iterable[str]) -> None:
    """:func:`check_params_file` for each ``--params-file`` among ``argv``'s ROS arguments, for
    the node ``name`` (as remapped there) of parameters ``params``."""
    argv, params = list(argv), tuple(params)
    fqn = node_name(argv, name)
    for path in params_files(argv):
        check_params_file(path, fqn, params)


def set_by(argv: Iterable[str], name: str, param: str) -> str | None:
    """Where ``argv``'s ROS arguments set the parameter ``param`` of the node ``name`` (each
    ``-p`` for it and each params file with a matching section that holds it), as words for an
    error line; None where nothing sets it."""
    argv = list(argv)
    fqn, where = node_name(argv, name), []
    for flag, value in _ros_arguments(argv):
        if flag in ("-p", "--param"):
            node, _, key = value.split(":=", 1)[0].rpartition(":")
            if key == param and node in ("", name):
                where.append(f"-p {value}")
        elif flag == "--params-file":
            try:
                doc = _load(value)
            except UsageError:
                continue
            for key, section in (doc.items() if isinstance(doc, dict) else ()):
                values = section.get("ros__parameters") if isinstance(section, dict) else None
                if (isinstance(values, dict) and section_matches(key, fqn)
                        and param in _leaves(values)):
                    where.append(f"params file {value}, section {key!r}")
    return " and ".join(where) or None
