"""SWA's class weights measured from the segmenter's validation confusion matrix."""

from __future__ import annotations

import numpy as np
import pytest

from localization.maps import MODEL_CLASSES
from localization.measurement.swa import ChannelConfusion
from localization.observation import DEFAULT_CLASS_WEIGHTS
from mafs_tools.classes import NUM_CLASSES, SemanticClass
from mafs_tools.errors import InputError

C = SemanticClass


def _matrix(confused: float) -> np.ndarray:
    """A UAV-id confusion matrix: every class right, except that a share ``confused`` of
    the ground pixels is predicted as road."""
    m = np.diag(np.full(NUM_CLASSES, 1000)).astype(np.int64)
    moved = int(1000 * confused)
    m[C.GROUND, C.GROUND] -= moved
    m[C.GROUND, C.ROAD] += moved
    return m


def test_a_confused_class_weighs_less() -> None:
    """Ground mistaken for road makes road predictions unreliable: road's weight goes down
    with the confusion, the others keep their base weight."""
    clean = ChannelConfusion.from_uav_matrix(_matrix(0.0)).class_weights()
    assert clean == pytest.approx({c: DEFAULT_CLASS_WEIGHTS.get(c, 1.0) for c in MODEL_CLASSES})
    road = [
        ChannelConfusion.from_uav_matrix(_matrix(share)).class_weights()[C.ROAD]
        for share in (0.0, 0.2, 0.5, 0.9)
    ]
    assert road == sorted(road, reverse=True) and road[0] > road[-1]
    # Road keeps 1000 true pixels of 1000 + 1000 share predicted (plus vehicle, folded).
    assert road[2] == pytest.approx(DEFAULT_CLASS_WEIGHTS[C.ROAD] * 2000 / 2500)
    confused = ChannelConfusion.from_uav_matrix(_matrix(0.5)).class_weights()
    for cls in (C.GROUND, C.BUILDING, C.VEGETATION, C.WATER):
        assert confused[cls] == pytest.approx(DEFAULT_CLASS_WEIGHTS[cls])


def test_uav_classes_fold_into_the_channels() -> None:
    """Roof counts as building, vehicle as road: roof predicted for building pixels is no
    confusion at all in the fields."""
    m = np.diag(np.full(NUM_CLASSES, 100)).astype(np.int64)
    m[C.BUILDING, C.BUILDING] = 0
    m[C.BUILDING, C.ROOF] = 100
    confusion = ChannelConfusion.from_uav_matrix(m)
    assert confusion.counts.shape == (len(MODEL_CLASSES),) * 2
    assert confusion.counts.sum() == m.sum()
    assert np.allclose(confusion.precision(), 1.0)


def test_bad_matrices_are_refused() -> None:
    with pytest.raises(InputError, match="confusion matrix"):
        ChannelConfusion.from_uav_matrix(np.ones((3, 4)))
    with pytest.raises(InputError, match="confusion matrix"):
        ChannelConfusion.from_uav_matrix(-np.ones((7, 7)))
