"""K-means and nearest-centroid binding with the paper's distance metrics (Table 6).

``cluster`` (Alg. 1 l.9) partitions entity states into M groups whose centroids become the
graph's nodes; ``bind`` (Alg. 1 l.13, Alg. 2 l.12) maps a state to its nearest centroid.

Metrics (``d(x, c)``, smaller is nearer):
    sqeuclidean  ||x - c||^2                                  (s, robogym / tabletop)
    cosine       1 - <x, c> / (|x| |c|); a zero vector has similarity 0 to any non-zero one,
                 1 to another zero one
    iou          -(IoU_fg + IoU_bg) on soft masks in [0, 1], with IoU = sum(x*c) / sum(x + c - x*c)
                 and bg = (1 - x, 1 - c); in [-2, 0] (attention masks, block tasks)

The squared-Euclidean case is scikit-learn's ``KMeans`` (k-means++, restarts); the others run
:func:`lloyd`, a capped Lloyd loop with k-means++ seeding, restarts and mean centroids (the
mean of soft masks is again a soft mask, as the paper's "mean attention mask" centroids).
Exactly repeated points (oracle masks are) are collapsed first and carried as weights, and a
set with no more distinct points than clusters returns those points as the centroids.

Shapes:
    P  points          M  clusters          D  feature width (N tokens for attn, Ds for s)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ha_msgs_py.errors import UsageError

__all__ = ["METRICS", "KMeansConfig", "KMeansResult", "pairwise_distance", "rowwise_distance",
           "nearest", "kmeans", "lloyd", "kmeans_plus_plus", "distinct_rows"]

METRICS = ("sqeuclidean", "cosine", "iou")
#: the smallest value each metric takes; k-means++ needs a potential that is >= 0
_LOWER_BOUND = {"sqeuclidean": 0.0, "cosine": 0.0, "iou": -2.0}
_EPS = 1e-7


def _check_metric(metric: str) -> None:
    if metric not in METRICS:
        raise UsageError(f"unknown metric {metric!r}; choose one of {', '.join(METRICS)}")


def _row_stat(x: np.ndarray, metric: str) -> np.ndarray:
    """The per-row quantity each metric needs besides the dot product: [P] float32."""
    if metric == "sqeuclidean":
        return np.einsum("pd,pd->p", x, x, dtype=np.float64).astype(np.float32)
    if metric == "cosine":
        return np.sqrt(np.einsum("pd,pd->p", x, x, dtype=np.float64)).astype(np.float32)
    return x.sum(1, dtype=np.float64).astype(np.float32)


def _pairwise(x: np.ndarray, xs: np.ndarray, c: np.ndarray, metric: str) -> np.ndarray:
    """pairwise_distance with x's row statistic ``xs`` precomputed (Lloyd calls this repeatedly).

    x [P, D] float32, xs [P] -> [P, M] float32.
    """
    # float32 throughout: the [P, M] matrix only feeds argmin and sums, where float64 buys no
    # choice and costs time (benchmarks/results/design-choices.md)
    c = np.asarray(c, dtype=np.float32)
    dot = x @ c.T
    cs = _row_stat(c, metric)[None, :]
    xs = xs[:, None]
    if metric == "sqeuclidean":
        return np.maximum(xs + cs - 2.0 * dot, 0.0)
    if metric == "cosine":  # as in rowwise_distance: two zero vectors are the same (distance 0)
        norm = xs * cs
        sim = np.divide(dot, norm, out=np.zeros_like(dot), where=norm > 0)
        return 1.0 - np.where((xs == 0) & (cs == 0), np.float32(1.0), sim)
    n = x.shape[1]
    # background terms follow from the foreground ones: sum((1-x)(1-c)) = N - sx - sc + dot
    iou_fg = dot / (xs + cs - dot + _EPS)
    iou_bg = (n - xs - cs + dot) / (n - dot + _EPS)
    return -(iou_fg + iou_bg)


def pairwise_distance(x: np.ndarray, c: np.ndarray, metric: str) -> np.ndarray:
    """d(x_p, c_m) for all pairs: x [P, D], c [M, D] -> [P, M] float32."""
    _check_metric(metric)
    x = np.asarray(x, dtype=np.float32)
    return _pairwise(x, _row_stat(x, metric), c, metric)


def rowwise_distance(a: np.ndarray, b: np.ndarray, metric: str) -> np.ndarray:
    """d(a_i, b_i) along the last axis: a, b [..., D] -> [...] float64.

    For cosine, two zero vectors (two empty slots) are at distance 0, not 1: nothing changed.
    Sums run in float32 (the inputs' precision) and the results are float64.
    """
    _check_metric(metric)
    a = np.asarray(a, dtype=np.float32)
    b = np.asarray(b, dtype=np.float32)
    dot = np.einsum("...d,...d->...", a, b).astype(np.float64)
    if metric == "sqeuclidean":
        diff = a - b
        return np.einsum("...d,...d->...", diff, diff).astype(np.float64)
    if metric == "cosine":
        na = np.sqrt(np.einsum("...d,...d->...", a, a).astype(np.float64))
        nb = np.sqrt(np.einsum("...d,...d->...", b, b).astype(np.float64))
        norm = na * nb
        sim = np.divide(dot, norm, out=np.zeros_like(dot), where=norm > 0)
        sim = np.where((na == 0) & (nb == 0), 1.0, sim)
        return 1.0 - sim
    n = a.shape[-1]
    sa, sb = a.sum(-1, dtype=np.float64), b.sum(-1, dtype=np.float64)
    return -(dot / (sa + sb - dot + _EPS) + (n - sa - sb + dot) / (n - dot + _EPS))


def nearest(x: np.ndarray, c: np.ndarray, metric: str, chunk: int = 65536,
            xs: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Nearest centroid (``bind``): x [P, D], c [M, D] -> (labels [P] int64, distances [P]
    float64).

    ``xs`` is x's row statistic when the caller already has it (the Lloyd loop).
    """
    _check_metric(metric)
    x = np.asarray(x, dtype=np.float32)
    xs = _row_stat(x, metric) if xs is None else xs
    labels = np.empty(len(x), dtype=np.int64)
    dist = np.empty(len(x), dtype=np.float64)
    for lo in range(0, len(x), chunk):  # chunks bound the [P, M] matrix's memory
        d = _pairwise(x[lo:lo + chunk], xs[lo:lo + chunk], c, metric)
        labels[lo:lo + chunk] = d.argmin(1)
        dist[lo:lo + chunk] = d[np.arange(len(d)), labels[lo:lo + chunk]]
    return labels, dist


def distinct_rows(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exactly repeated rows collapsed: x [P, D] -> (unique [U, D], inverse [P], counts [U]).

    Rows are compared as raw bytes, far faster than numpy's ``unique(axis=0)`` on a graph's
    buffer (benchmarks/results/design-choices.md).
    """
    x = np.ascontiguousarray(x)
    rows = x.view(np.dtype((np.void, x.dtype.itemsize * x.shape[1]))).ravel()
    _, first, inverse, counts = np.unique(rows, return_index=True, return_inverse=True,
                                          return_counts=True)
    return x[first], inverse.ravel(), counts


@dataclass(frozen=True)
class KMeansConfig:
    """cluster (Alg. 1 l.9). Defaults follow Table 6/7 for block-rearrange."""

    num_clusters: int = 30  # M; Table 7: 30 block-rearrange, 45 robogym, 47 block-stack
    metric: str = "iou"  # Table 6: iou for attn, sqeuclidean for s
    max_iter: int = 100  # Lloyd iteration cap (the paper's reference k-means had none)
    restarts: int = 3  # independent k-means++ seedings; the lowest inertia wins
    tol: float = 1e-4  # stop when the inertia improves by less than this fraction
    seed: int = 0
    # fit on a random subset of distinct points, then assign all
    max_fit_points: int | None = 50_000

    def __post_init__(self) -> None:
        _check_metric(self.metric)
        if self.num_clusters < 1 or self.max_iter < 1 or self.restarts < 1:
            raise UsageError("num_clusters, max_iter and restarts must be >= 1")


@dataclass(frozen=True)
class KMeansResult:
    """centroids [M', D] (M' <= M: empty clusters dropped), labels [P], and fit statistics."""

    centroids: np.ndarray
    labels: np.ndarray
    inertia: float  # sum over points of d(x, centroid) - lower bound of the metric
    iterations: int  # Lloyd iterations of the winning restart (0 when points <= clusters)
    distinct: int  # distinct points in the input


def kmeans_plus_plus(x: np.ndarray, weights: np.ndarray, m: int, metric: str,
                     rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding: each next centroid drawn with probability ∝ weight x potential. -> [m,
    D].

    The potential is d - lower bound, squared for iou (the Jaccard distance is a metric, like
    Euclidean distance, whose square k-means++ uses); sqeuclidean and cosine are squares already.
    """
    low = _LOWER_BOUND[metric]
    power = 2.0 if metric == "iou" else 1.0
    x = np.asarray(x, dtype=np.float32)
    xs = _row_stat(x, metric)
    first = rng.choice(len(x), p=weights / weights.sum())
    centroids = [x[first]]
    potential = _pairwise(x, xs, x[first:first + 1], metric)[:, 0] - low
    for _ in range(1, m):
        p = weights * np.maximum(potential, 0.0) ** power
        idx = rng.choice(len(x), p=p / p.sum()) if p.sum() > 0 else rng.integers(len(x))
        centroids.append(x[idx])
        potential = np.minimum(potential, _pairwise(x, xs, x[idx:idx + 1], metric)[:, 0] - low)
    return np.stack(centroids)


def lloyd(x: np.ndarray, weights: np.ndarray, m: int, metric: str, rng: np.random.Generator,
          max_iter: int = 100, tol: float = 1e-4) -> tuple[np.ndarray, np.ndarray, float, int]:
    """One weighted Lloyd run from k-means++: x [P, D], weights [P] -> (centroids [m, D], labels
    [P], inertia, iterations). An emptied cluster is re-seeded at the point farthest from its
    centroid (in at most 5 iterations; clusters still empty after that are dropped by the
    caller)."""
    low = _LOWER_BOUND[metric]
    x = np.asarray(x, dtype=np.float32)
    xs = _row_stat(x, metric)
    c = kmeans_plus_plus(x, weights, m, metric, rng)
    prev, labels = np.inf, np.full(len(x), -1, dtype=np.int64)
    reseeds = 5
    for it in range(1, max_iter + 1):
        new_labels, dist = nearest(x, c, metric, xs=xs)
        inertia = float((weights * (dist - low)).sum())
        # a fixed point, or changes below tol. Mean centroids need not lower a non-Euclidean
        # inertia (a mean of masks is blurrier than its members), so a rise does not stop the loop
        if np.array_equal(new_labels,
                          labels) or (np.isfinite(prev) and abs(prev - inertia) <= tol * prev):
            break
        labels, prev = new_labels, inertia
        mass = np.bincount(labels, weights=weights, minlength=m)
        sums = _cluster_sums(x, weights, labels, m)
        empty = mass <= 0
        c = np.where(empty[:, None], c, sums / np.maximum(mass, 1e-12)[:, None])
        if empty.any() and reseeds > 0:  # farthest points make new clusters, a few times only:
            # with fewer natural groups than m they empty again, and would never settle
            reseeds -= 1
            for e in np.flatnonzero(empty):
                far = int(np.argmax(dist))
                c[e], dist[far] = x[far], low
            prev = np.inf  # a re-seeded cluster must get its own update before stopping
    else:  # the iteration cap: assign to the last update's centroids
        new_labels, dist = nearest(x, c, metric, xs=xs)
    return c, new_labels, float((weights * (dist - low)).sum()), it


def _cluster_sums(x: np.ndarray, weights: np.ndarray, labels: np.ndarray, m: int) -> np.ndarray:
    """sum_p w_p x_p per cluster, as a sparse one-hot product ([m, D]; np.add.at is ~20x
    slower)."""
    from scipy.sparse import csr_matrix

    # float32 keeps x uncopied; the accumulation error (~sqrt(P) eps) is far below any tolerance
    onehot = csr_matrix((weights.astype(np.float32), (labels, np.arange(len(labels)))),
                        shape=(m, len(labels)))
    return np.asarray(onehot @ x, dtype=np.float64)


def kmeans(x: np.ndarray, config: KMeansConfig, weights: np.ndarray | None = None) -> KMeansResult:
    """cluster (Alg. 1 l.9): x [P, D] (optionally weighted) -> :class:`KMeansResult`."""
    x = np.asarray(x, dtype=np.float32)
    if x.ndim != 2 or len(x) == 0:
        raise UsageError(f"kmeans needs a non-empty [P, D] array, got shape {x.shape}")
    w = np.ones(len(x)) if weights is None else np.asarray(weights, dtype=np.float64)
    uniq, inverse, counts = distinct_rows(x)
    uw = np.bincount(inverse, weights=w, minlength=len(uniq))
    if len(uniq) <= config.num_clusters:  # every distinct point is its own node
        return KMeansResult(uniq.copy(), inverse.astype(np.int64), 0.0, 0, len(uniq))
    rng = np.random.default_rng(config.seed)
    fit_x, fit_w = uniq, uw
    if config.max_fit_points is not None and len(uniq) > config.max_fit_points:
        pick = rng.choice(len(uniq), size=config.max_fit_points, replace=False, p=uw / uw.sum())
        fit_x, fit_w = uniq[pick], np.ones(len(pick))
    if config.metric == "sqeuclidean":
        centroids, iters = _sklearn_kmeans(fit_x, fit_w, config)
    else:
        best = None
        for _ in range(config.restarts):
            run = lloyd(fit_x, fit_w, config.num_clusters, config.metric, rng, config.max_iter,
                        config.tol)
            if best is None or run[2] < best[2]:
                best = run
        centroids, iters = best[0], best[3]
    return _finish(uniq, uw, inverse, centroids, config.metric, iters)


def _sklearn_kmeans(x: np.ndarray, w: np.ndarray, config: KMeansConfig) -> tuple[np.ndarray, int]:
    from sklearn.cluster import KMeans

    km = KMeans(n_clusters=config.num_clusters, init="k-means++", n_init=config.restarts,
                max_iter=config.max_iter, tol=config.tol, random_state=config.seed)
    km.fit(x, sample_weight=w)
    return km.cluster_centers_.astype(np.float64), int(km.n_iter_)


def _finish(uniq, uw, inverse, centroids, metric, iters) -> KMeansResult:
    """Assign every distinct point, drop clusters left empty, and map back to all points."""
    labels, dist = nearest(uniq, centroids, metric)
    used = np.flatnonzero(np.bincount(labels, minlength=len(centroids)) > 0)
    remap = np.full(len(centroids), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    inertia = float((uw * (dist - _LOWER_BOUND[metric])).sum())
    return KMeansResult(centroids[used].astype(np.float32), remap[labels][inverse], inertia, iters,
                        len(uniq))
