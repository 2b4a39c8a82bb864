"""The semantic class-id table and the two label schemas (``mafs-sat``, ``mafs-uav``)."""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import NDArray


class SemanticClass(IntEnum):
    """Class ids shared by satellite and UAV labels (as in the public MAFS ``label.png``)."""

    GROUND = 0
    BUILDING = 1
    ROAD = 2
    VEGETATION = 3
    VEHICLE = 4
    ROOF = 5
    WATER = 6


NUM_CLASSES = len(SemanticClass)
"""Class ids are 0..NUM_CLASSES-1 in both schemas."""

IGNORE_INDEX = 255
"""Label value for unlabelled / ignored pixels, allowed in both schemas."""

SAT_SCHEMA = "mafs-sat"
UAV_SCHEMA = "mafs-uav"

SCHEMA_CLASSES: dict[str, tuple[SemanticClass, ...]] = {
    SAT_SCHEMA: (
        SemanticClass.GROUND,
        SemanticClass.BUILDING,
        SemanticClass.ROAD,
        SemanticClass.VEGETATION,
        SemanticClass.WATER,
    ),
    UAV_SCHEMA: tuple(SemanticClass),
}

CLASS_COLOURS_RGB: dict[int, tuple[int, int, int]] = {
    SemanticClass.GROUND: (160, 150, 130),
    SemanticClass.BUILDING: (200, 60, 50),
    SemanticClass.ROAD: (90, 90, 90),
    SemanticClass.VEGETATION: (60, 160, 60),
    SemanticClass.VEHICLE: (240, 200, 30),
    SemanticClass.ROOF: (230, 120, 60),
    SemanticClass.WATER: (40, 100, 200),
    IGNORE_INDEX: (0, 0, 0),
}
"""Preview colours of each class id."""


def allowed_values(schema: str) -> NDArray[np.bool_]:
    """(256,) bool lookup table: which label values a schema allows (ignore included)."""
    if schema not in SCHEMA_CLASSES:
        raise ValueError(f"unknown label schema {schema!r}: use {SAT_SCHEMA} or {UAV_SCHEMA}")
    table = np.zeros(256, dtype=bool)
    table[[int(c) for c in SCHEMA_CLASSES[schema]]] = True
    table[IGNORE_INDEX] = True
    return table


def uav_to_sat_lut(vehicle_as_road: bool = True) -> NDArray[np.uint8]:
    """(256,) uint8 lookup table mapping UAV class ids onto the satellite schema.

    Roof counts as building; vehicle counts as road (or ground when ``vehicle_as_road`` is
    False); ignore stays ignore.
    """
    lut = np.arange(256, dtype=np.uint8)
    lut[SemanticClass.ROOF] = SemanticClass.BUILDING
    lut[SemanticClass.VEHICLE] = SemanticClass.ROAD if vehicle_as_road else SemanticClass.GROUND
    return lut


def colourise(labels: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(H, W) class ids -> (H, W, 3) uint8 RGB preview; unknown ids render black."""
    palette = np.zeros((256, 3), dtype=np.uint8)
    for value, rgb in CLASS_COLOURS_RGB.items():
        palette[value] = rgb
    return palette[labels]
