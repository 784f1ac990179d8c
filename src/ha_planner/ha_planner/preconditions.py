"""Preconditions of arriving at a node, counted while the graph is built (paper Appx. B.3).

"We represent the precondition of a transition into node [j] as the set of context states that
are always present whenever the state s_*^[j] is present": for every destination node j, the
nodes that context entities (the entities other than the moved one) held at each arrival.

Shapes: P transitions, K slots, M nodes.
"""
from __future__ import annotations

import numpy as np

__all__ = ["PreconditionCounts"]


class PreconditionCounts:
    """Running precondition statistics (Appx. B.3), [M, M] regardless of the buffer's size.

    ``co[j, j']`` counts arrivals at j with some context entity at j'; ``arrivals[j]`` counts all
    arrivals. With support 1 the precondition is exactly the running intersection of the
    context sets: co == arrivals.
    """

    def __init__(self, num_nodes: int) -> None:
        self.co = np.zeros((num_nodes, num_nodes), dtype=np.int64)
        self.arrivals = np.zeros(num_nodes, dtype=np.int64)

    def update(self, dst: np.ndarray, context: np.ndarray) -> None:
        """dst [P] nodes arrived at; context [P, K] nodes of the context entities (-1: none)."""
        from scipy.sparse import csr_matrix

        m, p = len(self.arrivals), len(dst)
        self.arrivals += np.bincount(dst, minlength=m)
        rows, cols = np.nonzero(context >= 0)
        arrive = csr_matrix((np.ones(p), (np.arange(p), dst)), shape=(p, m))
        seen = csr_matrix((np.ones(len(rows)), (rows, context[rows, cols])), shape=(p, m))
        seen.sum_duplicates()
        seen.data[:] = 1.0  # two context entities on one node still make one occurrence
        self.co += np.rint((arrive.T @ seen).toarray()).astype(np.int64)

    def result(self, support: float = 1.0) -> np.ndarray:
        """[M, M] bool precondition; a node is never its own precondition."""
        need = np.ceil(support * self.arrivals - 1e-9)[:, None]
        pre = (self.co >= need) & (self.arrivals[:, None] > 0)
        np.fill_diagonal(pre, False)
        return pre
