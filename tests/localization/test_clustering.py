"""The brute-force DBSCAN labels equal scikit-learn's, cluster numbers and noise included."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import DBSCAN

from localization.clustering import BRUTE_FORCE_LIMIT, dbscan_labels


def _cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    """Blobs of every tightness (a converged cloud to a global spread), some points drawn
    several times (as a weight-resampled subsample is), plus scattered outliers."""
    k = int(rng.integers(1, 6))
    centres = rng.uniform(0, 400, (k, 3))
    spread = rng.uniform(0.5, 25.0, k)
    which = rng.integers(0, k, n)
    points = centres[which] + rng.normal(0, 1, (n, 3)) * spread[which, None]
    outliers = rng.random(n) < rng.uniform(0, 0.2)
    points[outliers] = rng.uniform(-100, 500, (int(outliers.sum()), 3))
    copies = rng.random(n) < 0.3
    points[copies] = points[rng.integers(0, n, int(copies.sum()))]
    return points


@pytest.mark.parametrize("seed", range(60))
def test_labels_equal_scikit_learn(seed: int) -> None:
    rng = np.random.default_rng(seed)
    points = _cloud(rng, int(rng.integers(20, 2500)))
    eps, min_samples = float(rng.uniform(2, 20)), int(rng.integers(2, 40))
    expected = DBSCAN(eps=eps, min_samples=min_samples).fit_predict(points)
    np.testing.assert_array_equal(dbscan_labels(points, eps, min_samples), expected)


def test_points_on_the_radius_are_neighbours() -> None:
    points = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [6.0, 8.0, 0.0], [20.0, 0.0, 0.0]])
    assert dbscan_labels(points, 5.0, 2).tolist() == [0, 0, 0, -1]
    assert dbscan_labels(points, 4.999, 2).tolist() == [-1, -1, -1, -1]


def test_a_border_point_joins_the_first_cluster_found() -> None:
    # two dense groups, each 4 points; the middle point touches one core of each group
    left = [[0.0, 0, 0], [0.5, 0, 0], [0, 0.5, 0], [1.0, 0, 0]]
    right = [[3.0, 0, 0], [3.5, 0, 0], [3.5, 0.5, 0], [4.0, 0, 0]]
    middle = [[2.0, 0, 0]]
    for order in (left + right + middle, right + middle + left, middle + right + left):
        points = np.array(order)
        expected = DBSCAN(eps=1.0, min_samples=4).fit_predict(points)
        np.testing.assert_array_equal(dbscan_labels(points, 1.0, 4), expected)


def test_large_inputs_go_to_scikit_learn_with_the_same_result() -> None:
    rng = np.random.default_rng(7)
    points = _cloud(rng, BRUTE_FORCE_LIMIT + 10)
    expected = DBSCAN(eps=8.0, min_samples=20).fit_predict(points)
    np.testing.assert_array_equal(dbscan_labels(points, 8.0, 20), expected)


def test_shape_is_checked() -> None:
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        dbscan_labels(np.zeros((4, 2)), 1.0, 2)
