"""DBSCAN labels of the estimate's subsample, exactly as scikit-learn gives them, faster.

scikit-learn's DBSCAN spends most of its time building Python neighbour lists: once the
cloud has converged every one of the 2,000 subsample points is within ``eps`` of every
other, so the lists hold 4 M entries per frame (about 40 ms of a 100 ms filter step).
The labels are a function of the points alone, which :func:`dbscan_labels` computes with
three brute-force passes over the pairs and no lists (each stops as soon as its answer is
known, so a converged cloud costs little; the second once every core point is in one
cluster, and it skips a pair already joined with one load):

1. a point is *core* when at least ``min_samples`` points (itself included) lie within
   ``eps`` (Euclidean, ``<=``);
2. core points within ``eps`` of each other form clusters, numbered in the order of each
   cluster's lowest point index (the order scikit-learn finds them in);
3. a non-core point within ``eps`` of a core point joins the lowest-numbered such cluster
   (the first cluster scikit-learn's expansion reaches it from); the rest are noise (-1).

Above :data:`BRUTE_FORCE_LIMIT` points the quadratic passes would lose to a tree, so
scikit-learn's DBSCAN does the work. Both give the same labels (tested).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

BRUTE_FORCE_LIMIT = 6000
"""Most points clustered by the brute-force passes (the estimate uses 2,000)."""


@numba.njit(cache=True, inline="always")
def _within(points: NDArray[np.float64], i: int, j: int, eps2: float) -> bool:
    """Points ``i`` and ``j`` are at most ``eps`` apart (squared sums, as scikit-learn's
    tree compares them)."""
    dx = points[i, 0] - points[j, 0]
    dy = points[i, 1] - points[j, 1]
    dz = points[i, 2] - points[j, 2]
    return dx * dx + dy * dy + dz * dz <= eps2


@numba.njit(cache=True)
def _core_points(points: NDArray[np.float64], eps2: float, min_samples: int) -> NDArray[np.bool_]:
    """Serial: in a converged cloud each point stops after ``min_samples`` neighbours
    (microseconds for 2,000 points), where a parallel region's start-up and its workers'
    wait after it cost milliseconds on a busy machine."""
    n = points.shape[0]
    core = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        count = 0
        for j in range(n):  # itself included
            if _within(points, i, j, eps2):
                count += 1
                if count >= min_samples:
                    core[i] = True
                    break
    return core


@numba.njit(cache=True)
def _root(parent: NDArray[np.int64], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(cache=True)
def _labels(points: NDArray[np.float64], eps2: float, core: NDArray[np.bool_]) -> NDArray[np.int64]:
    n = points.shape[0]
    parent = np.arange(n)
    components = int(core.sum())  # of the core points; once one is left, no pair can join
    for i in range(n):
        if components <= 1:
            break
        if not core[i]:
            continue
        root_i = _root(parent, i)
        for j in range(i + 1, n):
            if not core[j] or parent[j] == root_i:
                continue
            root_j = _root(parent, j)
            if root_j != root_i and _within(points, i, j, eps2):
                low, high = min(root_i, root_j), max(root_i, root_j)
                parent[high] = low  # the root is the lowest index
                root_i = low
                components -= 1
    labels = np.full(n, -1, dtype=np.int64)
    cluster_of_root = np.full(n, -1, dtype=np.int64)
    clusters = 0
    for i in range(n):  # roots in index order: clusters numbered by their lowest index
        if core[i]:
            root = _root(parent, i)
            if cluster_of_root[root] < 0:
                cluster_of_root[root] = clusters
                clusters += 1
            labels[i] = cluster_of_root[root]
    for i in range(n):
        if core[i]:
            continue
        best = -1
        for j in range(n):
            if not core[j] or (best >= 0 and labels[j] >= best):
                continue
            if _within(points, i, j, eps2):
                best = labels[j]
                if best == 0:
                    break
        labels[i] = best
    return labels


def dbscan_labels(points: NDArray[np.float64], eps: float, min_samples: int) -> NDArray[np.int64]:
    """(N,) DBSCAN cluster labels (-1: noise) of (N, 3) points, in metres; the same labels
    as ``sklearn.cluster.DBSCAN(eps=eps, min_samples=min_samples).fit_predict(points)``."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"expected (N, 3) points, got shape {points.shape}")
    if len(points) > BRUTE_FORCE_LIMIT:
        from sklearn.cluster import DBSCAN

        labels = DBSCAN(eps=eps, min_samples=min_samples).fit_predict(points)
        return np.asarray(labels, dtype=np.int64)
    eps2 = float(eps) * float(eps)
    return _labels(points, eps2, _core_points(points, eps2, min_samples))
