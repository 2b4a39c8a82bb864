"""Small shared pieces of the localization tests: a tiny semantic map, seeded generators."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch

from localization.maps import SemanticMap
from mafs_tools.geo import Bounds, MapGeoref


def _seeded(seed: int = 0) -> torch.Generator:
    generator = torch.Generator()
    generator.manual_seed(seed)
    return generator


@pytest.fixture
def seeded() -> Callable[..., torch.Generator]:
    """``seeded(seed=0)``: a CPU ``torch.Generator`` seeded with ``seed``."""
    return _seeded


@pytest.fixture
def tiny_map() -> SemanticMap:
    """300 x 200 px: a building at rows 50-99, cols 50-119; a road at cols 200-209."""
    labels = np.zeros((200, 300), dtype=np.uint8)
    labels[50:100, 50:120] = 1
    labels[:, 200:210] = 2
    georef = MapGeoref(300, 200, Bounds(24.94, 60.17, 24.945, 60.1725))
    return SemanticMap.build(labels, georef, resolution_m=georef.meters_per_pixel, clip_m=100)
