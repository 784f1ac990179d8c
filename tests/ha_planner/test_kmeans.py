"""K-means and the paper's distance metrics (Table 6): hand-computed values and known
clusterings."""
import numpy as np
import pytest

from ha_planner.kmeans import (
    KMeansConfig,
    distinct_rows,
    kmeans,
    kmeans_plus_plus,
    lloyd,
    nearest,
    pairwise_distance,
    rowwise_distance,
)


def test_iou_metric_matches_hand_computation():
    a = np.array([[1.0, 1.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5]])
    d = pairwise_distance(a, b, "iou")
    # a vs b0: fg inter 1, union 2 -> 0.5; bg (0,0,1,1) vs (0,1,1,1): inter 2, union 3 -> 2/3
    # a vs b1: fg inter 1, union 2+2-1=3 -> 1/3; bg inter 1, union 2+2-1=3 -> 1/3
    assert d[0] == pytest.approx([-(0.5 + 2 / 3), -(2 / 3)], abs=1e-6)
    # identical binary masks reach the lower bound -2; rowwise agrees with pairwise
    assert rowwise_distance(a, a, "iou")[0] == pytest.approx(-2.0, abs=1e-6)
    assert rowwise_distance(np.repeat(a, 2, 0), b, "iou") == pytest.approx(d[0], abs=1e-6)


def test_cosine_and_sqeuclidean_by_hand_and_zero_vectors():
    x = np.array([[3.0, 4.0], [0.0, 0.0]])
    c = np.array([[4.0, 3.0], [1.0, 0.0]])
    assert (pairwise_distance(x, c, "cosine")[0]
            == pytest.approx([1 - 24 / 25, 1 - 3 / 5], abs=1e-6))
    # a zero vector is like nothing
    assert pairwise_distance(x, c, "cosine")[1] == pytest.approx([1.0, 1.0])
    assert pairwise_distance(x, c, "sqeuclidean")[0] == pytest.approx([2.0, 20.0], abs=1e-5)
    # two empty slots did not change (isolate must not pick them)
    assert rowwise_distance(np.zeros((1, 2)), np.zeros((1, 2)), "cosine")[0] == 0.0
    with pytest.raises(ValueError, match="unknown metric"):
        pairwise_distance(x, c, "manhattan")


def test_nearest_chunks_agree_with_one_pass():
    rng = np.random.default_rng(0)
    x, c = rng.random((1000, 8)), rng.random((7, 8))
    full = pairwise_distance(x, c, "iou").argmin(1)
    labels, dist = nearest(x, c, "iou", chunk=97)
    assert np.array_equal(labels, full)
    assert dist == pytest.approx(pairwise_distance(x, c, "iou").min(1), abs=1e-5)


def _blobs(rng, m=6, n=64, per=200, noise=0.08):
    centres = np.zeros((m, n), np.float32)
    for k in range(m):
        centres[k, k * 8:(k + 1) * 8] = 1.0  # disjoint masks
    labels = np.repeat(np.arange(m), per)
    x = np.clip(centres[labels] + rng.normal(0, noise, (len(labels), n)), 0, 1).astype(np.float32)
    return x, labels, centres


@pytest.mark.parametrize("metric", ["iou", "sqeuclidean", "cosine"])
def test_kmeans_recovers_separated_clusters(metric):
    from sklearn.metrics import adjusted_rand_score

    x, labels, _ = _blobs(np.random.default_rng(1))
    res = kmeans(x, KMeansConfig(num_clusters=6, metric=metric, restarts=2, seed=0))
    assert res.centroids.shape == (6, 64)
    assert adjusted_rand_score(labels, res.labels) == pytest.approx(1.0)
    assert res.iterations >= 1 and res.distinct == len(x)


def test_iou_centroids_are_mean_masks():
    x, labels, centres = _blobs(np.random.default_rng(2), noise=0.0)
    x = x + 0.0
    x[::2] *= 0.5  # two intensities per cluster: the centroid is their mean, 0.75
    res = kmeans(x, KMeansConfig(num_clusters=6, metric="iou", seed=0))
    for k in range(6):
        members = x[res.labels == k]
        assert res.centroids[k] == pytest.approx(members.mean(0), abs=1e-5)


def test_fewer_distinct_points_than_clusters():
    base = np.eye(4, dtype=np.float32)
    x = base[np.random.default_rng(0).integers(0, 4, 500)]  # oracle masks repeat exactly
    res = kmeans(x, KMeansConfig(num_clusters=30, metric="iou"))
    assert res.distinct == 4 and len(res.centroids) == 4
    assert np.array_equal(res.centroids[res.labels], x)


def test_distinct_rows_round_trip():
    x = np.array([[1, 2], [3, 4], [1, 2]], np.float32)
    uniq, inverse, counts = distinct_rows(x)
    assert len(uniq) == 2 and sorted(counts.tolist()) == [1, 2]
    assert np.array_equal(uniq[inverse], x)


def test_lloyd_respects_iteration_cap_and_kmeanspp_spreads():
    rng = np.random.default_rng(3)
    x, _, _ = _blobs(rng, m=4, noise=0.02)
    w = np.ones(len(x))
    # k-means++ picks one seed per well-separated blob (almost always: it samples)
    spread = [len({int(np.argmax(s[:32].reshape(4, 8).sum(1)))
                   for s in kmeans_plus_plus(x, w, 4, "iou", np.random.default_rng(r))}) == 4
              for r in range(20)]
    assert sum(spread) >= 17
    _, _, _, iters = lloyd(x, w, 4, "iou", np.random.default_rng(0), max_iter=1)
    assert iters == 1


def test_weights_count_like_repeats():
    x = np.array([[0.0], [1.0], [10.0]], np.float32)
    a = kmeans(np.repeat(x, [5, 1, 1], axis=0),
               KMeansConfig(num_clusters=2, metric="sqeuclidean", seed=0))
    b = kmeans(x, KMeansConfig(num_clusters=2, metric="sqeuclidean", seed=0),
               weights=np.array([5, 1, 1]))
    assert sorted(a.centroids.ravel()) == pytest.approx(sorted(b.centroids.ravel()), abs=1e-5)
    assert sorted(a.centroids.ravel()) == pytest.approx([1 / 6, 10.0], abs=1e-5)
