"""The planner's markers: display points from a graph's node maps, the slots drawn, and the
MarkerArray itself."""
import dataclasses

import numpy as np
from visualization_msgs.msg import Marker

from ha_msgs_py import topics
from ha_msgs_py.entities import Entities
from ha_msgs_py.palette import PALETTE
from ha_planner.build import build_graph_from_arrays
from ha_planner.control import HAPolicy
from ha_planner.graph_meta import GraphConfig
from ha_planner.markers import display_points, planner_markers, publish_markers
from ha_planner.session import Choice, PlannerSession


def _entities(s, mass):
    k = len(s)
    attn = np.zeros((k, 16), np.float32)
    for i, m in enumerate(mass):
        attn[i, : int(m)] = 1.0
    return Entities(np.zeros((k, 2)), np.asarray(s, np.float32).reshape(k, 1), attn)


def _graph():
    """Two nodes on a 1-D state; node 0 maps s -> (s, 0, 0), node 1 is the point (5, 5, 0).

    Alg. 1 on one entity moving between s = 0 and s = 10 gives the two nodes; the maps are then
    set by hand (and the boxes dropped) so that the points are worked out here."""
    s = np.array([0.0, 10.0, 0.0, 10.0], np.float32).reshape(1, 4, 1)
    videos = Entities(np.zeros((1, 4, 1, 2)), s[..., None], np.ones((1, 4, 1, 16)) * 0.125)
    graph = build_graph_from_arrays(videos, np.zeros((1, 3, 6), np.float32),
                                    GraphConfig(representation="s", num_clusters=2,
                                                isolate_metric="sqeuclidean"))
    maps = np.zeros((2, 3, 2), np.float32)
    maps[0, 0, 0] = 1.0
    maps[1, :, 1] = (5.0, 5.0, 0.0)
    return dataclasses.replace(graph, centroids=np.array([[0.0], [10.0]], np.float32),
                               node_pick_map=maps, node_place_map=maps, node_pick_bounds=None,
                               node_place_bounds=None)


def test_display_points_bind_each_state_to_its_nearest_node_and_map_it():
    g = _graph()
    pts = display_points(np.array([[0.5], [9.0], [4.0]]), g.centroids, g.node_pick_map)
    assert np.allclose(pts, [[0.5, 0, 0], [5, 5, 0], [4.0, 0, 0]])


def test_only_present_non_background_slots_are_drawn():
    g = _graph()
    ent = _entities([0, 0, 0], [2, 0, 12])  # an object, an empty slot, the background
    out = planner_markers(g, ent, ent, None, "", 1)
    assert len({(m.ns, m.id): m for m in out.markers[1:]}["entities", 0].points) == 1
    assert [m.id for m in out.markers if m.ns == "labels"] == [0]


def test_the_marker_array_draws_entities_goals_and_the_labelled_action():
    g = _graph()
    cur, goal = _entities([1.0, 9.0, 0.0], [2, 3, 0]), _entities([2.0, 0.0, 0.0], [2, 0, 0])
    action = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    out = planner_markers(g, cur, goal, action, "edge", 7_000_000_001)
    first, *rest = out.markers
    assert first.action == Marker.DELETEALL
    assert all(m.header.frame_id == topics.TABLE_FRAME for m in out.markers)
    assert all((m.header.stamp.sec, m.header.stamp.nanosec) == (7, 1) for m in rest)
    by = {(m.ns, m.id): m for m in rest}
    assert len(by) == len(rest)  # no two markers share a (namespace, id)
    ents, goals = by["entities", 0], by["goals", 0]
    assert ents.type == Marker.SPHERE_LIST and goals.type == Marker.CUBE_LIST
    # slot 2 of the current set is empty: not drawn; the goal has one object
    assert [(p.x, p.y) for p in ents.points] == [(1.0, 0.0), (5.0, 5.0)]
    assert [(p.x, p.y) for p in goals.points] == [(2.0, 0.0)]
    assert np.allclose([(c.r, c.g, c.b) for c in ents.colors], PALETTE[:2] / 255.0)
    assert goals.colors[0].a < 1.0 == ents.colors[0].a
    assert [by["labels", k].text for k in (0, 1)] == ["0", "1"] and ("labels", 2) not in by
    assert by["labels", 1].pose.position.x == 5.0 and by["labels", 1].pose.position.z > 0
    arrow, text = by["action", 0], by["action", 1]
    assert arrow.type == Marker.ARROW and [(p.x, p.y, p.z) for p in arrow.points] == [
        (1.0, 0.0, 0.0), (2.0, 0.0, 0.0)]
    assert text.text == "edge" and arrow.color.g > arrow.color.r
    fallback = planner_markers(g, cur, goal, action, "random", 1)
    assert {(m.ns, m.id): m for m in fallback.markers[1:]}["action", 0].color.r == 1.0
    assert not [m for m in planner_markers(g, cur, goal, None, "", 1).markers
                if m.ns == "action"]


class _Publisher:
    def __init__(self) -> None:
        self.sent = []

    def publish(self, msg) -> None:
        self.sent.append(msg)


def test_markers_are_published_for_every_action_and_a_failure_only_reported():
    session = PlannerSession("oracle", HAPolicy(_graph()))
    cur = _entities([1.0, 9.0], [2, 3])
    assert session.on_entities("current", 5, cur) and session.on_entities("goal", 6, cur)
    choice = Choice(np.zeros(6), 5, 6, {"source": "edge", "constraint": 0, "edge": [0, 1]})
    reports = []
    watched = _Publisher()  # latched: with or without a subscriber now
    publish_markers(watched, session, choice, reports.append)
    assert len(watched.sent) == 1 and reports == []
    assert watched.sent[0].markers[1].header.stamp.nanosec == 5
    wide = Entities(cur.z, np.zeros((2, 3), np.float32), cur.attn)  # another state width
    session.current = (5, wide)
    publish_markers(watched, session, choice, reports.append)
    assert len(watched.sent) == 1 and len(reports) == 1 and reports[0].startswith("no markers: ")
