"""The world as it is on the day of the flight, built once from the semantic map.

Layers share the map's pixel grid (uint8 each, so a 7,600 x 7,600 px map costs ~170 MB):

* ``labels``: ground-level UAV class ids (building footprints are 1, parked vehicles 4);
* ``height_level``: 0 off buildings, ``k`` on a building of height ``levels_m[k - 1]``;
* ``tone``: a per-object colour index (roof colour, vehicle paint) for the RGB renderer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mafs_tools.classes import IGNORE_INDEX, SemanticClass
from mafs_tools.simulate.disagreement import Disagreement

HEIGHT_LEVELS = 4
"""Building heights are quantised to this many levels (one warp per level per frame)."""
VEHICLE_SIZE_M = (4.6, 1.9)


@dataclass(frozen=True)
class World:
    labels: NDArray[np.uint8]
    height_level: NDArray[np.uint8]
    tone: NDArray[np.uint8]
    levels_m: tuple[float, ...]

    @property
    def shape(self) -> tuple[int, int]:
        height, width = self.labels.shape
        return height, width


def _rotated_box(
    centre: tuple[float, float], size_px: tuple[float, float], angle_deg: float
) -> NDArray[np.int32]:
    import cv2

    box = cv2.boxPoints(((centre[0], centre[1]), size_px, angle_deg))
    return np.round(box).astype(np.int32)


def building_tones(count: int) -> NDArray[np.uint8]:
    """(count,) colour index per building component: a hash of its id, so the map image
    and every flight over the map agree on each roof's colour whatever the seed."""
    ids = np.arange(count, dtype=np.uint64)
    tones = ((ids * np.uint64(2654435761)) >> np.uint64(7)) % np.uint64(255) + np.uint64(1)
    tones = tones.astype(np.uint8)
    tones[0] = 0
    return tones


def _change_buildings(
    labels: NDArray[np.uint8], settings: Disagreement, rng: np.random.Generator
) -> tuple[NDArray[np.uint8], NDArray[np.uint8], tuple[float, ...], int]:
    """Remove buildings of the map (in place) as ``settings`` say. Returns the height level
    and tone of every pixel, the heights of the levels (metres) and the building count."""
    import cv2

    height_level = np.zeros_like(labels)
    tone = np.zeros_like(labels)
    count, ids = cv2.connectedComponents(
        (labels == SemanticClass.BUILDING).astype(np.uint8), connectivity=8
    )
    count = int(count)
    low, high = settings.building_height_m
    levels = tuple(float(v) for v in np.linspace(low, high, HEIGHT_LEVELS)) if high > 0 else (0.0,)
    # Per-building attributes, drawn in one go so the result does not depend on order.
    removed = rng.random(count) < settings.buildings_removed
    removed[0] = False
    level_of = rng.integers(1, len(levels) + 1, count).astype(np.uint8)
    level_of[0] = 0
    tone_of = building_tones(count)
    if removed.any():
        labels[removed[ids]] = SemanticClass.GROUND
    keep = (~removed)[ids] & (ids > 0)
    height_level[keep] = level_of[ids[keep]]
    tone[keep] = tone_of[ids[keep]]
    return height_level, tone, levels, count - 1


def _add_buildings(
    world: World, count: int, meters_per_pixel: float, rng: np.random.Generator
) -> None:
    """Place up to ``count`` new 10-30 m buildings on open ground (in place)."""
    import cv2

    labels = world.labels
    ground_rows, ground_cols = np.nonzero(labels == SemanticClass.GROUND)
    if not len(ground_rows):
        return
    placed = 0
    for index in rng.integers(0, len(ground_rows), count * 4):
        if placed >= count:
            break
        centre = (float(ground_cols[index]), float(ground_rows[index]))
        size_m = rng.uniform(10, 30, 2)
        box = _rotated_box(centre, tuple(size_m / meters_per_pixel), rng.uniform(0, 180))
        x0, y0 = np.maximum(box.min(axis=0), 0)
        x1, y1 = box.max(axis=0) + 1
        window = labels[y0:y1, x0:x1]
        if window.size == 0 or np.mean(window == SemanticClass.GROUND) < 0.95:
            continue
        footprint = np.zeros_like(window)
        cv2.fillPoly(footprint, [box - np.array([x0, y0])], 1)
        inside = footprint > 0
        window[inside] = SemanticClass.BUILDING
        world.height_level[y0:y1, x0:x1][inside] = rng.integers(1, len(world.levels_m) + 1)
        world.tone[y0:y1, x0:x1][inside] = rng.integers(1, 256)
        placed += 1


def _change_vegetation(labels: NDArray[np.uint8], change_m: float, meters_per_pixel: float) -> None:
    """Seasonal vegetation (in place): grows ``change_m`` into open ground, or shrinks back
    to ground when negative."""
    import cv2

    radius = round(abs(change_m) / meters_per_pixel)
    if radius <= 0:
        return
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    vegetation = (labels == SemanticClass.VEGETATION).astype(np.uint8)
    if change_m > 0:
        grown = cv2.dilate(vegetation, kernel).astype(bool)
        labels[grown & (labels == SemanticClass.GROUND)] = SemanticClass.VEGETATION
    else:
        kept = cv2.erode(vegetation, kernel).astype(bool)
        labels[(vegetation > 0) & ~kept] = SemanticClass.GROUND


def _park_vehicles(
    world: World, per_hectare: float, meters_per_pixel: float, rng: np.random.Generator
) -> None:
    """Parked vehicles on roads (in place), aligned with the road direction."""
    import cv2

    labels = world.labels
    road = labels == SemanticClass.ROAD
    road_area_ha = float(road.sum()) * meters_per_pixel**2 / 1e4
    count = round(per_hectare * road_area_ha)
    if not count:
        return
    distance = cv2.distanceTransform(road.astype(np.uint8), cv2.DIST_L2, 3)
    road_rows, road_cols = np.nonzero(road)
    length_px, width_px = (s / meters_per_pixel for s in VEHICLE_SIZE_M)
    vehicles = np.zeros_like(labels)
    for index in rng.integers(0, len(road_rows), count):
        r, c = int(road_rows[index]), int(road_cols[index])
        if not (0 < r < labels.shape[0] - 1 and 0 < c < labels.shape[1] - 1):
            continue
        gy, gx = np.gradient(distance[r - 1 : r + 2, c - 1 : c + 2])
        # Along the road = perpendicular to the gradient of the distance to its edge.
        angle = math.degrees(math.atan2(float(gy[1, 1]), float(gx[1, 1]))) + 90.0
        cv2.fillPoly(
            vehicles,
            [_rotated_box((c, r), (length_px, width_px), angle)],
            int(rng.integers(1, 256)),
        )
    on_road = (vehicles > 0) & road
    labels[on_road] = SemanticClass.VEHICLE
    world.tone[on_road] = vehicles[on_road]


def build_world(
    map_labels: NDArray[np.uint8],
    meters_per_pixel: float,
    settings: Disagreement,
    rng: np.random.Generator,
) -> World:
    """The world on the flight day: the map, changed as ``settings`` say. Seeded by ``rng``
    (buildings removed, buildings added, vegetation grown or shrunk, vehicles parked)."""
    labels = map_labels.copy()
    labels[labels == IGNORE_INDEX] = SemanticClass.GROUND
    height_level, tone, levels, n_buildings = _change_buildings(labels, settings, rng)
    world = World(labels, height_level, tone, levels)
    n_new = round(settings.buildings_added * n_buildings)
    if n_new:
        _add_buildings(world, n_new, meters_per_pixel, rng)
    _change_vegetation(labels, settings.vegetation_change_m, meters_per_pixel)
    _park_vehicles(world, settings.vehicles_per_hectare, meters_per_pixel, rng)
    return world
