"""Per-node affine maps from entity state to pick and place points (beyond the paper).

create-edge (Alg. 1 l.15) keeps one action per node pair, so a placement can only be as precise
as a cluster is small. These maps keep, per node m, the least-squares affine relation between
the states of the entities that arrived at m and the place points w + Δw that put them there
(and likewise between the states that left m and the pick points w). At control time the place
point for constraint h_g^k bound to node j is then ``place_map[j] @ [s_g^k, 1]``, which follows
the goal *within* the node. With one sample, or states that never vary inside a node (exactly
repeated oracle masks), a map reduces to the node's mean point.

The fit is ridge regression on centred data (the intercept is not shrunk):
    W = (Xc^T Xc + λ I)^-1 Xc^T Yc,  b = mean(Y) - mean(X) W,  λ = ridge * tr(Xc^T Xc) / D

``ridge=None`` (new builds) chooses λ per node by exact leave-one-out error over
:data:`RIDGE_GRID` and λ = ∞ (the mean point), and the build keeps each node's box of points
(per-axis ``point_quantile`` quantiles, :func:`node_bounds`) that :func:`apply_node_map` holds a
point inside: goal images are not dataset frames, and on block-stack a fixed-ridge map sent a
level-0 place, whose node's points all lie on one cell centre, 14 cm into the next column.

Shapes: P samples, D state width, M nodes; a map is [3, D + 1] (the last column the intercept).
"""
from __future__ import annotations

import numpy as np

from .grouped import group_quantile

__all__ = ["RIDGE_GRID", "fit_node_maps", "apply_node_map", "loo_ridge", "node_bounds"]

#: the ridges (relative to tr(Xc^T Xc) / D) that ``ridge=None`` chooses among, besides λ = ∞
RIDGE_GRID = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)


def fit_node_maps(labels: np.ndarray, states: np.ndarray, points: np.ndarray, num_nodes: int,
                  ridge: float | None = None, max_samples: int = 2048,
                  seed: int = 0) -> np.ndarray:
    """Fit one affine map per node: labels [P], states [P, D], points [P, 3] -> [M, 3, D + 1].

    ``ridge``: λ relative to tr(Xc^T Xc) / D, or None to choose it per node by leave-one-out
    error (:func:`loo_ridge`). A node with more than ``max_samples`` samples is fitted on a
    random subset of them (the fit costs samples x D^2, and D is 256-1024 for attention masks).
    """
    labels = np.asarray(labels, np.int64)
    states, points = np.asarray(states), np.asarray(points)
    d = states.shape[1]
    rng = np.random.default_rng(seed)
    maps = np.zeros((num_nodes, 3, d + 1))
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(num_nodes + 1))
    for m in range(num_nodes):
        rows = order[bounds[m]:bounds[m + 1]]
        if len(rows) > max_samples:
            rows = rng.choice(rows, size=max_samples, replace=False)
        if len(rows):
            maps[m] = _fit_one(states[rows].astype(np.float64), points[rows].astype(np.float64),
                               ridge)
    return maps.astype(np.float32)


def loo_ridge(x: np.ndarray, y: np.ndarray,
              grid: tuple[float, ...] = RIDGE_GRID) -> tuple[float, np.ndarray]:
    """The ridge of ``grid`` (or ``inf``, the mean point) with the least leave-one-out squared
    error of the fit of y [n, 3] on x [n, D], and every candidate's mean error [len(grid) + 1].

    Exact for ridge with an unshrunk intercept: with Xc = U S V^T, the hat matrix is
    1 1^T / n + U diag(s^2 / (s^2 + λ)) U^T, and a held-out residual is r_i / (1 - H_ii).
    """
    n, d = x.shape
    xc, yc = x - x.mean(0), y - y.mean(0)
    u, sv, _ = np.linalg.svd(xc, full_matrices=False)
    s2 = sv ** 2
    scale = s2.sum() / d
    uy = u.T @ yc  # [r, 3]
    errors = []
    for r in grid:
        shrink = s2 / (s2 + r * scale)  # [r]
        resid = yc - u @ (shrink[:, None] * uy)
        lev = 1.0 / n + (u ** 2) @ shrink
        errors.append(np.mean(np.sum((resid / np.maximum(1.0 - lev, 1e-9)[:, None]) ** 2, 1)))
    errors.append(np.mean(np.sum((yc / (1.0 - 1.0 / n)) ** 2, 1)))  # λ = ∞: the mean point
    errors = np.asarray(errors)
    best = int(np.argmin(errors))
    return (float(grid[best]) if best < len(grid) else float("inf")), errors


def _fit_one(x: np.ndarray, y: np.ndarray, ridge: float | None) -> np.ndarray:
    """Ridge fit of y [n, 3] on x [n, D] with an unshrunk intercept -> [3, D + 1]."""
    n, d = x.shape
    out = np.zeros((3, d + 1))
    mx, my = x.mean(0), y.mean(0)
    out[:, d] = my
    xc, yc = x - mx, y - my
    gram = xc.T @ xc
    scale = np.trace(gram) / d
    if scale <= 1e-12:  # the states never vary inside this node: the mean point
        return out
    if ridge is None:
        if n < 3:  # nothing to hold out against: the mean point
            return out
        ridge, _ = loo_ridge(x, y)
        if not np.isfinite(ridge):
            return out
    w = np.linalg.solve(gram + ridge * scale * np.eye(d), xc.T @ yc)  # [D, 3]
    out[:, :d] = w.T
    out[:, d] = my - mx @ w
    return out


def node_bounds(labels: np.ndarray, points: np.ndarray, num_nodes: int,
                quantile: float) -> np.ndarray:
    """Per node the low and high corner of its points: labels [P], points [P, 3] -> [M, 2, 3]
    (the ``quantile`` and 1 - ``quantile`` quantiles per axis; zeros for a node without points).
    """
    labels, points = np.asarray(labels, np.int64), np.asarray(points, np.float64)
    out = np.zeros((num_nodes, 2, points.shape[1]))
    for c in range(points.shape[1]):
        # nearest ranks rounded outwards (floor for the low corner): a small node keeps its
        # extremes
        out[:, 0, c] = -group_quantile(labels, -points[:, c], num_nodes, 1.0 - quantile)
        out[:, 1, c] = group_quantile(labels, points[:, c], num_nodes, 1.0 - quantile)
    return out.astype(np.float32)


def apply_node_map(maps: np.ndarray, nodes: np.ndarray, states: np.ndarray,
                   bounds: np.ndarray | None = None) -> np.ndarray:
    """Points for entities bound to ``nodes`` [...] with ``states`` [..., D] -> [..., 3], held
    inside the nodes' boxes where ``bounds`` [M, 2, 3] is given."""
    nodes = np.asarray(nodes)
    a = maps[nodes]  # [..., 3, D + 1]
    s = np.asarray(states, np.float32)
    points = np.einsum("...cd,...d->...c", a[..., :-1], s) + a[..., -1]
    if bounds is None:
        return points
    box = np.asarray(bounds)[nodes]  # [..., 2, 3]
    return np.clip(points, box[..., 0, :], box[..., 1, :])
