"""The planner's markers: display points from a graph's node maps, the slots drawn, and the
MarkerArray itself."""
from types import SimpleNamespace

import numpy as np
from visualization_msgs.msg import Marker

from ha_msgs_py import topics
from ha_msgs_py.entities import Entities
from ha_msgs_py.markers import PALETTE, display_points, planner_markers, publish_markers, shown


def _graph():
    """Two nodes on a 1-D state; node 0 maps s -> (s, 0, 0), node 1 is the point (5, 5, 0)."""
    maps = np.zeros((2, 3, 2), np.float32)
    maps[0, 0, 0] = 1.0
    maps[1, :, 1] = (5.0, 5.0, 0.0)
    return SimpleNamespace(representation="s", centroids=np.array([[0.0], [10.0]], np.float32),
                           node_pick_map=maps, node_place_map=maps, node_pick_bounds=None,
                           node_place_bounds=None)


def _entities(s, mass):
    k = len(s)
    attn = np.zeros((k, 16), np.float32)
    for i, m in enumerate(mass):
        attn[i, : int(m)] = 1.0
    return Entities(np.zeros((k, 2)), np.asarray(s, np.float32).reshape(k, 1), attn)


def test_display_points_bind_each_state_to_its_nearest_node_and_map_it():
    g = _graph()
    pts = display_points(np.array([[0.5], [9.0], [4.0]]), g.centroids, g.node_pick_map)
    assert np.allclose(pts, [[0.5, 0, 0], [5, 5, 0], [4.0, 0, 0]])


def test_only_present_non_background_slots_are_shown():
    ent = _entities([0, 0, 0], [2, 0, 12])  # an object, an empty slot, the background
    assert shown(ent).tolist() == [True, False, False]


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
    # slot 2 of the current set is the background: not drawn; the goal has one object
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
    def __init__(self, subscribers: int) -> None:
        self.subscribers, self.sent = subscribers, []

    def get_subscription_count(self) -> int:
        return self.subscribers

    def publish(self, msg) -> None:
        self.sent.append(msg)


def _session(graph):
    cur = _entities([1.0, 9.0], [2, 3])
    return SimpleNamespace(policy=SimpleNamespace(graph=graph), current=(5, cur), goal=(6, cur))


def test_markers_are_built_only_for_a_subscriber_and_a_failure_only_reported():
    g = _graph()
    g.meta = SimpleNamespace(build=SimpleNamespace(background_fraction=0.5))
    choice = SimpleNamespace(action=np.zeros(6), decision={"source": "edge"},
                             observation_stamp_ns=5)
    reports = []
    idle, watched = _Publisher(0), _Publisher(1)
    publish_markers(idle, _session(g), choice, reports.append)
    publish_markers(watched, _session(g), choice, reports.append)
    assert idle.sent == [] and len(watched.sent) == 1 and reports == []
    assert watched.sent[0].markers[1].header.stamp.nanosec == 5
    broken = SimpleNamespace(**vars(g))
    broken.centroids = np.zeros((2, 3), np.float32)  # another state width than the slots'
    publish_markers(watched, _session(broken), choice, reports.append)
    assert len(watched.sent) == 1 and len(reports) == 1 and reports[0].startswith("no markers: ")
