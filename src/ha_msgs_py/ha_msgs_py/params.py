"""ROS parameters with descriptors, so that ``ros2 param describe`` says what each one does.

Each node lists its parameters once as :class:`Param` (default, description, and a range or the
allowed choices where one applies) and declares them with :func:`declare_all`. The type comes
from the default (``ros2 param set`` of another type is refused by rclpy); ranges are enforced by
rclpy itself, choices by the node's own validation (they are listed in the description's
``additional_constraints``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["Param", "declare_all"]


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
    """Declare every parameter of ``params`` on ``node`` with its descriptor."""
    for name, p in params.items():
        node.declare_parameter(name, p.default, _descriptor(name, p))
