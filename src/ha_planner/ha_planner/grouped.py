"""Reductions of values within groups of labels, for Alg. 1's per-node statistics
(:mod:`.build`)."""
from __future__ import annotations

import numpy as np

__all__ = ["group_quantile", "group_mean"]


def group_quantile(labels: np.ndarray, values: np.ndarray, m: int, q: float) -> np.ndarray:
    """The q-quantile (nearest rank, rounded up) of ``values`` within each label: [m] (0 if
    empty)."""
    order = np.lexsort((values, labels))
    sl, sv = labels[order], values[order]
    starts = np.searchsorted(sl, np.arange(m), "left")
    n = np.searchsorted(sl, np.arange(m), "right") - starts
    pos = starts + np.ceil(q * np.maximum(n - 1, 0)).astype(np.int64)
    return np.where(n > 0, sv[np.minimum(pos, max(len(sv) - 1, 0))] if len(sv) else 0.0, 0.0)


def group_mean(labels: np.ndarray, values: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-label sums of rows and counts: labels [P], values [P, F] -> (sums [m, F], counts
    [m])."""
    from scipy.sparse import csr_matrix

    onehot = csr_matrix((np.ones(len(labels), np.float32), (labels, np.arange(len(labels)))),
                        shape=(m, len(labels)))
    return np.asarray(onehot @ np.asarray(values, np.float32),
                      np.float64), np.bincount(labels, minlength=m)
