"""What the planner refuses, on ``/diagnostics`` (``topics.DIAGNOSTICS``), and its codec.

Each reason the planner logs when it refuses input (slot states that do not fit its graph, an
undecodable message) is also one ERROR entry named ``ha/planner`` of a DiagnosticArray, so that
diagnostic tools show it and the stack runner (``ha_lab.cli.stack``) stops with it in one line
instead of waiting for an episode that cannot end. The episode status shares the topic under
another name (:func:`ha_msgs_py.codecs.status_to_msg`).
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from .codecs import time_msg

__all__ = ["PLANNER_NAME", "refusal_to_msg", "msg_to_refusals"]

#: the name of the planner's entries
PLANNER_NAME = "ha/planner"


def refusal_to_msg(reason: str, stamp: int) -> DiagnosticArray:
    """One refusal of the planner -> DiagnosticArray with one ERROR entry named ``ha/planner``."""
    msg = DiagnosticArray()
    msg.header.stamp = time_msg(stamp)
    msg.status.append(DiagnosticStatus(level=DiagnosticStatus.ERROR, name=PLANNER_NAME,
                                       message=str(reason), hardware_id="planner"))
    return msg


def msg_to_refusals(msg: DiagnosticArray) -> list[str]:
    """The planner's refusals in a diagnostics message (none in another node's)."""
    return [s.message for s in msg.status
            if s.name == PLANNER_NAME and s.level == DiagnosticStatus.ERROR]
