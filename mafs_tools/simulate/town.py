"""A generated suburb of near-identical detached houses: the look-alike places where a
global localiser is most easily fooled.

A regular street grid; every block holds two rows of houses of one design (footprint
jittered by a few decimetres), each on its own plot; what tells places apart is sparse:
a tree in some gardens, a missing house here and there, a few parks and a pond.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mafs_tools.classes import SemanticClass
from mafs_tools.geo import Bounds, MapGeoref


@dataclass(frozen=True)
class TownLayout:
    """Sizes in metres; ``tree_share``, ``vacant_share``: share of plots with a tree /
    without a house; ``parks``: number of open green blocks; ``ponds``: small water
    bodies in them."""

    size_m: float = 1200.0
    block_m: tuple[float, float] = (84.0, 56.0)
    street_m: float = 8.0
    house_m: tuple[float, float] = (11.0, 9.0)
    jitter_m: float = 0.4
    tree_share: float = 0.3
    tree_radius_m: tuple[float, float] = (2.0, 3.5)
    vacant_share: float = 0.04
    parks: int = 3
    ponds: int = 1


def town_georef(size_m: float, zoom: int, lat: float = 60.25, lon: float = 25.05) -> MapGeoref:
    """A square ``size_m`` map at XYZ ``zoom`` around (``lat``, ``lon``)."""
    import math

    half_lat = size_m / 2 / 111_320.0
    half_lon = half_lat / math.cos(math.radians(lat))
    bounds = Bounds(lon - half_lon, lat - half_lat, lon + half_lon, lat + half_lat)
    return MapGeoref.from_bounds_at_zoom(bounds, zoom)


def generate_town(
    georef: MapGeoref, layout: TownLayout, rng: np.random.Generator
) -> NDArray[np.uint8]:
    """(H, W) satellite class ids of a generated suburb on ``georef``'s grid."""
    mpp = georef.meters_per_pixel
    labels = np.full((georef.height, georef.width), int(SemanticClass.GROUND), dtype=np.uint8)

    def px(metres: float) -> int:
        return max(1, round(metres / mpp))

    block_w, block_h = layout.block_m
    street = layout.street_m
    pitch_x, pitch_y = block_w + street, block_h + street
    cols = int(georef.width * mpp // pitch_x) + 1
    rows = int(georef.height * mpp // pitch_y) + 1
    parks = {
        (int(r), int(c))
        for r, c in zip(
            rng.integers(0, rows, layout.parks), rng.integers(0, cols, layout.parks), strict=True
        )
    }
    road = int(SemanticClass.ROAD)
    for i in range(rows + 1):  # streets
        y = round(i * pitch_y / mpp)
        labels[y : y + px(street), :] = road
    for j in range(cols + 1):
        x = round(j * pitch_x / mpp)
        labels[:, x : x + px(street)] = road
    house_w, house_h = layout.house_m
    per_row = max(1, int(block_w // (house_w + 8.0)))
    plot_w = block_w / per_row
    for r in range(rows):
        for c in range(cols):
            x0, y0 = c * pitch_x + street, r * pitch_y + street
            if (r, c) in parks:
                _park(labels, x0, y0, block_w, block_h, mpp, rng, layout.ponds > 0)
                continue
            for side in (0, 1):
                for k in range(per_row):
                    if rng.random() < layout.vacant_share:
                        continue
                    w = house_w + rng.normal(0, layout.jitter_m)
                    h = house_h + rng.normal(0, layout.jitter_m)
                    cx = x0 + (k + 0.5) * plot_w
                    # front rows face the street: houses 5 m back from it
                    cy = y0 + 5.0 + h / 2 if side == 0 else y0 + block_h - 5.0 - h / 2
                    _rect(labels, cx - w / 2, cy - h / 2, w, h, mpp, int(SemanticClass.BUILDING))
                    if rng.random() < layout.tree_share:
                        radius = rng.uniform(*layout.tree_radius_m)
                        tx = cx + rng.uniform(-plot_w / 2 + radius, plot_w / 2 - radius)
                        ty = y0 + block_h / 2 + rng.uniform(-3.0, 3.0)
                        _disc(labels, tx, ty, radius, mpp, int(SemanticClass.VEGETATION))
    return labels


def _rect(
    labels: NDArray[np.uint8], x: float, y: float, w: float, h: float, mpp: float, value: int
) -> None:
    r0, r1 = max(0, round(y / mpp)), min(labels.shape[0], round((y + h) / mpp))
    c0, c1 = max(0, round(x / mpp)), min(labels.shape[1], round((x + w) / mpp))
    labels[r0:r1, c0:c1] = value


def _disc(
    labels: NDArray[np.uint8], x: float, y: float, radius: float, mpp: float, value: int
) -> None:
    import cv2

    cv2.circle(labels, (round(x / mpp), round(y / mpp)), max(1, round(radius / mpp)), value, -1)


def _park(
    labels: NDArray[np.uint8],
    x0: float,
    y0: float,
    w: float,
    h: float,
    mpp: float,
    rng: np.random.Generator,
    pond: bool,
) -> None:
    _rect(labels, x0, y0, w, h, mpp, int(SemanticClass.VEGETATION))
    _rect(labels, x0 + 0.2 * w, y0 + 0.3 * h, 0.6 * w, 0.4 * h, mpp, int(SemanticClass.GROUND))
    if pond:
        radius = rng.uniform(6.0, 10.0)
        _disc(labels, x0 + w / 2, y0 + h / 2, radius, mpp, int(SemanticClass.WATER))
