"""ROS parameters with descriptors, so that ``ros2 param describe`` says what each one does.

Each node lists its parameters once as :class:`Param` (default, description, and a range or the
allowed choices where one applies) and declares them with :func:`declare_all`. The type comes
from the default (``ros2 param set`` of another type is refused by rclpy); ranges are enforced by
rclpy itself, choices by the node's own validation (they are listed in the description's
``additional_constraints``).

rclpy also declares ``use_sim_time`` (and the read-only ``start_type_description_service``) on
every node. No HA config owns them, so every node's parameter callback
(:func:`on_set_parameters`) hands the node only its own changes (:func:`owned`) and refuses what
the stack cannot honour (:func:`standard_refusal`): ``use_sim_time`` true, since the live stack
runs on the sim bridge's wall-clock stamps and no node publishes ``/clock``. A node started with
it is refused by :func:`declare_all`. So ``ros2 param set /planner use_sim_time false`` and
``ros2 param load`` of a node's own ``ros2 param dump`` leave it running.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .errors import UsageError

__all__ = ["Param", "SIM_TIME_REFUSED", "declare_all", "on_set_parameters", "owned",
           "standard_refusal"]

#: why ``use_sim_time`` true is refused, on every node
SIM_TIME_REFUSED = ("use_sim_time true is refused: HA's stack runs on the sim bridge's wall-clock "
                    "stamps and no node publishes /clock; leave it false")


@dataclass(frozen=True)
class Param:
    """One ROS parameter of a node."""

    default: Any
    description: str
    range: tuple[float, float] | None = None  #: inclusive (from, to) for int and float parameters
    choices: tuple[str, ...] | None = None  #: allowed string values


def _descriptor(name: str, p: Param):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    d = ParameterDescriptor(name=name, description=p.description)
    if p.choices:
        d.additional_constraints = "one of: " + ", ".join(p.choices)
    if p.range is not None:
        lo, hi = p.range
        if isinstance(p.default, bool) or not isinstance(p.default, (int, float)):
            raise TypeError(f"parameter {name}: a range needs an int or float default")
        if isinstance(p.default, int):
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                         step=0.0)]
    return d


def declare_all(node, params: dict[str, Param]) -> None:
    """Declare every parameter of ``params`` on ``node`` with its descriptor; UsageError (the node
    does not start) when it was started with ``use_sim_time`` true."""
    if node.get_parameter("use_sim_time").value is True:
        raise UsageError(SIM_TIME_REFUSED)
    for name, p in params.items():
        node.declare_parameter(name, p.default, _descriptor(name, p))


def standard_refusal(params) -> str | None:
    """Why a change among ``params`` (rclpy Parameters) to a parameter that rclpy declares on
    every node is refused (module doc); None: nothing to refuse."""
    if any(p.name == "use_sim_time" and p.value is True for p in params):
        return SIM_TIME_REFUSED
    return None


def owned(params, names) -> dict[str, Any]:
    """The changes among ``params`` (rclpy Parameters) to the node's own parameters ``names``."""
    return {p.name: p.value for p in params if p.name in names}


def on_set_parameters(node, names, apply: Callable[[dict[str, Any]], None],
                      refused: tuple[type[BaseException], ...] = (ValueError, OSError)) -> None:
    """Add ``node``'s set-parameters callback: ``apply(changes)`` with its own changes by name
    (:func:`owned`), which proves and takes them or raises one of ``refused`` to refuse them. A
    refusal (also :func:`standard_refusal`'s) is logged as a warning and is the result's one-line
    reason; a change to rclpy's parameters alone is accepted without calling ``apply``."""
    from rcl_interfaces.msg import SetParametersResult

    def callback(params) -> SetParametersResult:
        reason = standard_refusal(params)
        changes = owned(params, names)
        if reason is None and changes:
            try:
                apply(changes)
            except refused as exc:
                reason = " ".join(str(exc).split())
        if reason is not None:
            node.get_logger().warning(f"parameters refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)
