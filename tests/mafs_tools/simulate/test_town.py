from __future__ import annotations

import numpy as np

from mafs_tools.classes import SemanticClass
from mafs_tools.simulate.town import TownLayout, generate_town, town_georef


def test_generated_town_is_a_grid_of_near_identical_houses() -> None:
    import cv2

    layout = TownLayout(size_m=400.0, parks=1)
    georef = town_georef(layout.size_m, 18)
    assert abs(georef.width * georef.meters_per_pixel - 400.0) < 2.0
    labels = generate_town(georef, layout, np.random.default_rng(0))
    assert labels.shape == (georef.height, georef.width)
    assert set(np.unique(labels)) <= {0, 1, 2, 3, 6}
    buildings = (labels == SemanticClass.BUILDING).astype(np.uint8)
    count, _, stats, _ = cv2.connectedComponentsWithStats(buildings)
    area = stats[1:, cv2.CC_STAT_AREA] * georef.meters_per_pixel**2
    x, y, w, h = (stats[1:, k] for k in range(4))
    whole = (x > 0) & (y > 0) & (x + w < georef.width) & (y + h < georef.height)
    inner = area[whole]  # not cut by the map edge
    assert count - 1 > 60  # many houses ...
    assert np.median(inner) == np.clip(np.median(inner), 90.0, 110.0)  # ... of 11 x 9 m
    assert np.std(inner) / np.mean(inner) < 0.15  # ... nearly identical
    assert 0.15 < np.mean(labels == SemanticClass.ROAD) < 0.3
    again = generate_town(georef, layout, np.random.default_rng(0))
    other = generate_town(georef, layout, np.random.default_rng(1))
    assert np.array_equal(labels, again) and not np.array_equal(labels, other)
