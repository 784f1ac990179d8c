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

Shapes: P samples, D state width, M nodes; a map is [3, D + 1] (the last column the intercept).
"""
from __future__ import annotations

import numpy as np

__all__ = ["fit_node_maps", "apply_node_map"]


def fit_node_maps(labels: np.ndarray, states: np.ndarray, points: np.ndarray, num_nodes: int,
                  ridge: float = 1e-3, max_samples: int = 2048, seed: int = 0) -> np.ndarray:
    """Fit one affine map per node: labels [P], states [P, D], points [P, 3] -> [M, 3, D + 1].

    A node with more than ``max_samples`` samples is fitted on a random subset of them (the fit
    costs samples x D^2, and D is 256-576 for attention masks).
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


def _fit_one(x: np.ndarray, y: np.ndarray, ridge: float) -> np.ndarray:
    """Ridge fit of y [n, 3] on x [n, D] with an unshrunk intercept -> [3, D + 1]."""
    d = x.shape[1]
    out = np.zeros((3, d + 1))
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    gram = xc.T @ xc
    scale = np.trace(gram) / d
    if scale <= 1e-12:  # the states never vary inside this node: the mean point
        out[:, d] = my
        return out
    w = np.linalg.solve(gram + ridge * scale * np.eye(d), xc.T @ yc)  # [D, 3]
    out[:, :d] = w.T
    out[:, d] = my - mx @ w
    return out


def apply_node_map(maps: np.ndarray, nodes: np.ndarray, states: np.ndarray) -> np.ndarray:
    """Points for entities bound to ``nodes`` [...] with ``states`` [..., D] -> [..., 3]."""
    a = maps[np.asarray(nodes)]  # [..., 3, D + 1]
    s = np.asarray(states, np.float32)
    return np.einsum("...cd,...d->...c", a[..., :-1], s) + a[..., -1]
