"""What the planner sees and does, as a visualization_msgs/MarkerArray in the table frame (RViz,
Foxglove), on ``ha/planner/markers``.

Slot states carry no position, so the points shown come from the planner's graph: each slot is
bound to its nearest node (Euclidean, on the graph's state representation) and that node's
affine state -> point map (:mod:`ha_planner.action_model`: ``node_pick_map`` for current
entities, ``node_place_map`` for goals) puts it on the table; a node's map is its mean point where
the states inside it never vary. Only slots that hold an object are drawn
(``Entities.holds_object`` with the graph's ``background_fraction``, the rule Alg. 2 plans by).

Markers (namespace, id): ``entities`` 0 a sphere list (a sphere per current slot), ``goals`` 0
a translucent cube list (a cube per goal slot), each point in its slot's colour
(``ha_msgs_py.palette``, the overlay's), ``labels`` k the index of entity k above it, ``action`` 0
the pick -> place arrow (green when it is a graph edge's, orange for a fallback) and 1 its source
as text. Every array starts with a DELETEALL, so markers of slots that left vanish. Plain numpy
except :func:`planner_markers`, which builds the message (its types imported on first use, so
that the planner's core imports no ROS).

The planner node publishes them after each action of ``mode:=auto`` (after the action itself,
so the action does not wait for them), latched: RViz, Foxglove, ``ros2 topic echo --once`` or a
recorder that joins late gets the last ones.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ha_msgs_py.entities import Entities
from ha_msgs_py.palette import PALETTE
from ha_msgs_py.topics import TABLE_FRAME

from .graph import TransitionGraph
from .session import Choice, PlannerSession

__all__ = ["display_points", "planner_markers", "publish_markers", "session_markers"]

_SIZE = 0.04  # m: about a block


def display_points(states: np.ndarray, centroids: np.ndarray, maps: np.ndarray,
                   bounds: np.ndarray | None = None) -> np.ndarray:
    """Table points [K, 3] of states [K, D]: each slot's nearest centroid [M, D], then that node's
    affine map [M, 3, D + 1] (module doc), held inside the node's box [M, 2, 3] where given."""
    s = np.asarray(states, np.float32)
    c = np.asarray(centroids, np.float32)
    d2 = (s * s).sum(1)[:, None] - 2.0 * s @ c.T + (c * c).sum(1)[None, :]
    node = np.argmin(d2, axis=1)
    a = np.asarray(maps)[node]  # [K, 3, D + 1]
    points = np.einsum("kcd,kd->kc", a[..., :-1], s) + a[..., -1]
    if bounds is None:
        return points
    box = np.asarray(bounds)[node]
    return np.clip(points, box[:, 0], box[:, 1])


def _marker(msgs, kind: int, ns: str, ident: int, stamp, rgba, scale, point=None):
    m = msgs.Marker(type=kind, ns=ns, id=int(ident), action=msgs.Marker.ADD)
    m.header.frame_id, m.header.stamp = TABLE_FRAME, stamp
    m.pose.orientation.w = 1.0
    if point is not None:
        m.pose.position = msgs.Point(x=float(point[0]), y=float(point[1]), z=float(point[2]))
    m.scale.x, m.scale.y, m.scale.z = (float(v) for v in scale)
    m.color = msgs.ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]),
                             a=float(rgba[3]))
    return m


def _rgba(k: int, alpha: float) -> tuple[float, ...]:
    return (*(PALETTE[k % len(PALETTE)] / 255.0), alpha)


class _Msgs:
    """The message classes, imported on first use (the planner's core imports no ROS)."""

    def __init__(self) -> None:
        from geometry_msgs.msg import Point
        from std_msgs.msg import ColorRGBA
        from visualization_msgs.msg import Marker, MarkerArray

        self.Point, self.ColorRGBA, self.Marker, self.MarkerArray = (Point, ColorRGBA, Marker,
                                                                     MarkerArray)


_MSGS: list[_Msgs] = []


def planner_markers(graph: TransitionGraph, current: Entities, goal: Entities,
                    action: np.ndarray | None, source: str, stamp_ns: int):
    """The MarkerArray of one planning step (module doc) on the planner's ``graph`` (its
    representation, centroids, node maps and background fraction); ``action`` (w, Δw) [6] and
    ``source`` Alg. 2's choice (None: no action)."""
    from ha_msgs_py.codecs import time_msg

    if not _MSGS:
        _MSGS.append(_Msgs())
    msgs = _MSGS[0]
    marker = msgs.Marker
    stamp, rep = time_msg(stamp_ns), graph.representation
    background = graph.meta.build.background_fraction
    out = msgs.MarkerArray(markers=[marker(action=marker.DELETEALL)])
    out.markers[0].header.frame_id = TABLE_FRAME
    for ents, maps, box, ns, kind, alpha in (
            (current, graph.node_pick_map, graph.node_pick_bounds, "entities", marker.SPHERE_LIST,
             1.0),
            (goal, graph.node_place_map, graph.node_place_bounds, "goals", marker.CUBE_LIST, 0.4)):
        on = np.flatnonzero(ents.holds_object(background=background))
        if not len(on):
            continue
        points = display_points(ents.state(rep), graph.centroids, maps, box)
        many = _marker(msgs, kind, ns, 0, stamp, (1, 1, 1, alpha), (_SIZE,) * 3)
        many.points = [msgs.Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                       for p in points[on]]
        many.colors = [msgs.ColorRGBA(r=c[0], g=c[1], b=c[2], a=c[3])
                       for c in (_rgba(k, alpha) for k in on)]
        out.markers.append(many)
        if ns == "entities":  # each entity's slot index above it
            for k in on:
                label = _marker(msgs, marker.TEXT_VIEW_FACING, "labels", k, stamp, (1, 1, 1, 1),
                                (0, 0, _SIZE), points[k] + (0.0, 0.0, 1.5 * _SIZE))
                label.text = str(k)
                out.markers.append(label)
    if action is not None:
        a = np.asarray(action, np.float64)
        colour = (0.1, 0.8, 0.1, 1.0) if source == "edge" else (1.0, 0.55, 0.0, 1.0)
        arrow = _marker(msgs, marker.ARROW, "action", 0, stamp, colour, (0.01, 0.02, 0.02))
        arrow.points = [msgs.Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                        for p in (a[:3], a[:3] + a[3:])]
        text = _marker(msgs, marker.TEXT_VIEW_FACING, "action", 1, stamp, colour,
                       (0, 0, _SIZE), a[:3] + (0.0, 0.0, 2.5 * _SIZE))
        text.text = source
        out.markers += [arrow, text]
    return out


def session_markers(session: PlannerSession, choice: Choice):
    """:func:`planner_markers` of a session (its graph and newest pair) and the choice it just
    made."""
    return planner_markers(session.policy.graph, session.current[1], session.goal[1],
                           choice.action, choice.decision["source"], choice.observation_stamp_ns)


def publish_markers(publisher, session: PlannerSession, choice: Choice,
                    report: Callable[[str], None]) -> None:
    """The planner's step: the markers of ``session`` and ``choice`` (:func:`session_markers`)
    on ``publisher``, which is latched, so a viewer that joins later gets the last ones. Drawing
    must never stop the planner: a failure goes to ``report`` (the node logs it once, as no
    refusal) and the action stands."""
    try:
        publisher.publish(session_markers(session, choice))
    except (ValueError, IndexError, TypeError, AttributeError) as exc:
        report(f"no markers: {type(exc).__name__}: {exc}")
