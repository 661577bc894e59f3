"""k-d tree with Best-Bin-First search (thesis §3.3; Beis & Lowe 1997): the reference.

The thesis matches SIFT descriptors with a k-d tree searched Best-Bin-First: bins are
visited in order of their distance from the query (a priority queue of unexplored
branches) and the search stops after a fixed number of checked points (``max_checks``,
Lowe uses 200) — an approximate nearest neighbour found with high probability at a
small, bounded cost.

This numpy implementation is the thesis's reference algorithm. The tree is built with
vectorised ``argpartition`` splits at the median of the dimension of largest variance;
each query runs its own priority queue (Python ``heapq``), which is acceptable for a
reference but slow. The fast path is the exhaustive batched matcher
:func:`fishtrack_jax.matching.match_descriptors`, which on an accelerator is both exact
and faster.

Bins' priorities are exact squared distances from the query to the bin's hyper-rectangle
(kept incrementally per queue entry, Arya & Mount), so with ``max_checks=None`` the search
is exact: it stops only when no unexplored bin can hold a nearer point.

References:
    J. S. Beis, D. G. Lowe, "Shape indexing using approximate nearest-neighbour search in
    high-dimensional spaces", CVPR 1997, doi:10.1109/CVPR.1997.609451.
"""

from __future__ import annotations

import heapq
import itertools
from typing import NamedTuple

import numpy as np

__all__ = ["BBFMatches", "KDTree", "bbf_match"]

#: Lowe's number of checked points for BBF (Lowe 2004 §7.1: 200 nearest-neighbour
#: candidates).
DEFAULT_MAX_CHECKS = 200


class KDTree:
    """Balanced k-d tree over ``points``: median splits on the widest-variance dimension.

    Args:
        points: (N, D) float data points (e.g. SIFT descriptors), N ≥ 1.
        leaf_size: points per leaf at most (the thesis splits down to one point per leaf).

    Attributes:
        points: (N, D) float64 copy of the data.
        n_nodes: number of nodes.

    Raises:
        ValueError: empty or non-finite points, or leaf_size < 1.
    """

    def __init__(self, points, leaf_size: int = 1):
        pts = np.asarray(points, np.float64)
        if pts.ndim != 2 or pts.shape[0] < 1:
            raise ValueError(f"points must be (N, D) with N >= 1, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points must be finite")
        if leaf_size < 1:
            raise ValueError(f"leaf_size must be >= 1, got {leaf_size}")
        self.points = pts
        self.leaf_size = leaf_size
        n = pts.shape[0]
        cap = 2 * n  # a binary tree over n points with >= 1 point per leaf
        self._dim = np.full(cap, -1, np.int64)
        self._split = np.zeros(cap, np.float64)
        self._left = np.full(cap, -1, np.int64)
        self._right = np.full(cap, -1, np.int64)
        self._start = np.zeros(cap, np.int64)
        self._stop = np.zeros(cap, np.int64)
        self._order = np.arange(n)
        count = 1
        stack = [(0, 0, n)]  # (node, start, stop) into _order
        while stack:
            node, lo, hi = stack.pop()
            self._start[node], self._stop[node] = lo, hi
            if hi - lo <= leaf_size:
                continue
            idx = self._order[lo:hi]
            sub = pts[idx]
            dim = int(np.argmax(sub.var(axis=0)))
            if sub[:, dim].max() == sub[:, dim].min():
                continue  # all points equal in every dimension: keep as one leaf
            mid = (hi - lo) // 2
            part = np.argpartition(sub[:, dim], mid)
            self._order[lo:hi] = idx[part]
            self._dim[node] = dim
            self._split[node] = pts[self._order[lo + mid], dim]
            self._left[node], self._right[node] = count, count + 1
            stack.append((count, lo, lo + mid))
            stack.append((count + 1, lo + mid, hi))
            count += 2
        self.n_nodes = count

    def query(self, queries, k: int = 2, max_checks: int | None = DEFAULT_MAX_CHECKS):
        """Best-Bin-First k nearest neighbours of each query (thesis §3.3).

        Args:
            queries: (Q, D) float query points.
            k: neighbours per query (2 for the ratio test).
            max_checks: stop after checking this many data points (None: exact search).

        Returns:
            (distances (Q, k) float64 ascending, indices (Q, k) int64); +inf / -1 where
            fewer than k points were found.
        """
        q = np.asarray(queries, np.float64)
        if q.ndim != 2 or q.shape[1] != self.points.shape[1]:
            raise ValueError(f"queries must be (Q, {self.points.shape[1]}), got shape {q.shape}")
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        dist = np.full((q.shape[0], k), np.inf)
        index = np.full((q.shape[0], k), -1, np.int64)
        for i in range(q.shape[0]):
            d2, ix = self._query_one(q[i], k, max_checks)
            dist[i, : len(d2)] = np.sqrt(d2)
            index[i, : len(ix)] = ix
        return dist, index

    def _query_one(self, q: np.ndarray, k: int, max_checks: int | None):
        best_d2 = np.full(k, np.inf)  # ascending
        best_ix = np.full(k, -1, np.int64)
        tie = itertools.count()
        # Queue entries: (squared distance to the bin's rectangle, tie, node, offsets).
        heap = [(0.0, next(tie), 0, np.zeros_like(q))]
        checks = 0
        pts, order = self.points, self._order
        while heap:
            bound, _, node, off = heapq.heappop(heap)
            if bound >= best_d2[-1]:
                break  # no unexplored bin can hold a nearer point
            # Descend to the leaf nearest the query, queueing each far sibling.
            while self._dim[node] >= 0:
                d = self._dim[node]
                diff = q[d] - self._split[node]
                near, far = (self._left[node], self._right[node]) if diff < 0 else (self._right[node], self._left[node])
                far_bound = bound - off[d] * off[d] + diff * diff
                if far_bound < best_d2[-1]:
                    far_off = off.copy()
                    far_off[d] = diff
                    heapq.heappush(heap, (far_bound, next(tie), far, far_off))
                node = near
            ids = order[self._start[node]:self._stop[node]]
            diff_q = pts[ids] - q
            d2 = np.einsum("nd,nd->n", diff_q, diff_q)
            checks += len(ids)
            if d2.min() < best_d2[-1]:
                cand_d2 = np.concatenate([best_d2, d2])
                cand_ix = np.concatenate([best_ix, ids])
                keep = np.argsort(cand_d2, kind="stable")[:k]
                best_d2, best_ix = cand_d2[keep], cand_ix[keep]
            if max_checks is not None and checks >= max_checks:
                break
        found = best_ix >= 0
        return best_d2[found], best_ix[found]


class BBFMatches(NamedTuple):
    """numpy twin of :class:`fishtrack_jax.matching.Matches` (same fields)."""

    index: np.ndarray
    distance: np.ndarray
    ratio: np.ndarray
    valid: np.ndarray


def bbf_match(desc_a, valid_a, desc_b, valid_b, ratio: float = 0.8,
              max_checks: int | None = DEFAULT_MAX_CHECKS, leaf_size: int = 1) -> BBFMatches:
    """Match ``a`` to ``b`` with a BBF k-d tree on ``b`` and Lowe's ratio test (§3.3).

    The same semantics as :func:`fishtrack_jax.matching.match_descriptors` for one frame
    (valid when ``d1 < ratio * d2``; fewer than two valid ``b`` never match), but
    approximate: the neighbours are the best found within ``max_checks`` checks.

    Args:
        desc_a: (Ka, D) descriptors to match.
        valid_a: (Ka,) bool.
        desc_b: (Kb, D) descriptors searched (the tree is built on the valid ones).
        valid_b: (Kb,) bool.
        ratio: Lowe's ratio threshold.
        max_checks: BBF budget (None: exact).
        leaf_size: tree leaf size.

    Returns:
        :class:`BBFMatches` with (Ka,) fields.
    """
    a = np.asarray(desc_a, np.float64)
    b = np.asarray(desc_b, np.float64)
    va = np.asarray(valid_a, bool)
    vb = np.asarray(valid_b, bool)
    ka = a.shape[0]
    out = BBFMatches(np.full(ka, -1, np.int32), np.full(ka, np.inf, np.float32),
                     np.full(ka, np.inf, np.float32), np.zeros(ka, bool))
    ib = np.flatnonzero(vb)
    ia = np.flatnonzero(va)
    if len(ib) == 0 or len(ia) == 0:
        return out
    tree = KDTree(b[ib], leaf_size=leaf_size)
    dist, idx = tree.query(a[ia], k=2, max_checks=max_checks)
    d1, d2 = dist[:, 0], dist[:, 1]
    has_two = np.isfinite(d2)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(d2 > 0, d1 / np.where(d2 > 0, d2, 1.0), 1.0)
    r = np.where(has_two, r, np.inf)
    ok = has_two & (d1 < ratio * d2)
    out.distance[ia] = d1
    out.ratio[ia] = r
    out.valid[ia] = ok
    out.index[ia] = np.where(ok, ib[np.clip(idx[:, 0], 0, None)], -1)
    return out
