"""Properties that hold for all inputs, checked on many generated ones (hypothesis).

Examples are derandomized, so the suite draws the same ones on every run and machine.
"""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ha_msgs_py.codecs import (
    entities_to_msg,
    image_to_msg,
    msg_to_entities,
    msg_to_image,
    stamp_ns,
)
from ha_msgs_py.entities import Entities
from ha_planner.build import bind
from ha_planner.kmeans import rowwise_distance
from ha_sim_bridge.envs.task import fractional_success

FINITE = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=32)
#: state values on a 0.01 grid: no subnormal or underflowing squares, where float32 and float64
#: norms disagree on what is zero (no entity state comes near 1e-19)
STATE = st.integers(-1000, 1000).map(lambda i: i / 100.0)
UNIT = st.integers(0, 100).map(lambda i: i / 100.0)
STAMPS = st.integers(0, 2**63 - 1)


@st.composite
def entity_sets(draw):
    k, dz, ds, n = (draw(st.integers(1, hi)) for hi in (12, 8, 6, 40))
    return Entities(*(draw(arrays(np.float32, (k, d), elements=FINITE)) for d in (dz, ds, n)))


@settings(max_examples=150, deadline=None, derandomize=True)
@given(entity_sets(), STAMPS)
def test_slot_states_round_trip_through_pointcloud2(entities, stamp):
    msg = entities_to_msg(entities, stamp)
    back = msg_to_entities(msg)
    assert stamp_ns(msg) == stamp
    for a, b in ((entities.z, back.z), (entities.s, back.s), (entities.attn, back.attn)):
        assert a.shape == b.shape and np.array_equal(a, b)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(1, 48), st.integers(1, 48), st.data(), STAMPS)
def test_images_round_trip_through_sensor_msgs_image(h, w, data, stamp):
    image = data.draw(arrays(np.uint8, (h, w, 3)))
    msg = image_to_msg(image, stamp)
    assert np.array_equal(msg_to_image(msg), image) and stamp_ns(msg) == stamp


@settings(deadline=None, derandomize=True)
@given(st.integers(1, 30), st.data())
def test_fractional_success_is_one_exactly_when_every_constraint_holds(n, data):
    start = data.draw(st.integers(0, n))
    now = data.draw(st.integers(0, n))
    f = fractional_success(start, now, n)
    if start == n:  # nothing was left to do
        assert f == 1.0
    else:
        assert (f == 1.0) == (now == n)
        # the paper's definition, negative when things got worse
        assert f == (now - start) / (n - start)
        if now < n:
            assert f < fractional_success(start, now + 1, n)


@st.composite
def states_and_centroids(draw):
    metric = draw(st.sampled_from(["sqeuclidean", "cosine", "iou"]))
    d = draw(st.integers(2, 16))
    unit = UNIT if metric == "iou" else STATE
    c = draw(arrays(np.float32, (draw(st.integers(1, 9)), d), elements=unit, unique=False))
    x = draw(arrays(np.float32, (draw(st.integers(1, 9)), d), elements=unit))
    return metric, x, c


@settings(max_examples=150, deadline=None, derandomize=True)
@given(states_and_centroids())
def test_bind_returns_a_nearest_centroid(case):
    metric, x, c = case
    nodes, dist = bind(x, c, metric)
    # every centroid's distance to every state, one pair at a time
    every = np.array([[rowwise_distance(xi, cj, metric) for cj in c] for xi in x])
    scale = 1e-4 * max(1.0, float(np.abs(every).max()))
    assert np.all(every[np.arange(len(x)), nodes] <= every.min(1) + scale)
    assert np.allclose(dist, every[np.arange(len(x)), nodes], atol=scale)
