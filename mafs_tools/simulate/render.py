"""What a nadir camera sees of the world: semantic views and RGB frames.

Views are affine warps of the world layers (:func:`~mafs_tools.camera.frame_to_map_affine`),
so their cost grows with the frame, not the map. With perspective on, a roof at height
``h`` seen from height ``H`` appears scaled by ``H / (H - h)`` about the nadir point: the
roofs of each height level are rendered as if the camera flew ``h`` lower, and the part of
a footprint they no longer cover shows the wall facing the camera.

RGB comes from the map's ``img.png`` when there is one, otherwise from a procedural
texture evaluated in world coordinates, so that consecutive frames agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mafs_tools.camera import Camera, frame_to_map_affine
from mafs_tools.classes import IGNORE_INDEX, SemanticClass
from mafs_tools.simulate.world import World

MIN_CLEARANCE_M = 5.0
"""Roofs never come closer to the camera than this (a tall building under a low drone)."""


@dataclass(frozen=True)
class ViewPose:
    """Camera pose on the map: position in map pixels, height (m), yaw (deg)."""

    col: float
    row: float
    alt_m: float
    yaw_deg: float


@dataclass(frozen=True)
class View:
    """One rendered frame's semantic content: (H, W) uint8 layers."""

    labels: NDArray[np.uint8]
    tone: NDArray[np.uint8]


def warp_layer(
    layer: NDArray[np.uint8], affine: NDArray[np.float64], size: tuple[int, int], border: int
) -> NDArray[np.uint8]:
    """Nearest-neighbour sample ``layer`` at ``affine`` (frame index -> map index)."""
    import cv2

    return cv2.warpAffine(
        layer,
        affine,
        size,
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=border,
    ).astype(np.uint8, copy=False)


def render_view(
    world: World,
    camera: Camera,
    frame_size: tuple[int, int],
    pose: ViewPose,
    meters_per_pixel: float,
    perspective: bool,
) -> View:
    """The true semantic view (UAV class ids) of ``world`` from ``pose``.

    Off the map the view is 255 (ignore). Without perspective every building shows as
    roof (the view then equals the map crop with roof -> building).
    """
    width, height = frame_size

    def affine_at(alt: float) -> NDArray[np.float64]:
        return frame_to_map_affine(
            camera, width, height, pose.col, pose.row, alt, pose.yaw_deg, meters_per_pixel
        )

    base = affine_at(pose.alt_m)
    labels = warp_layer(world.labels, base, frame_size, IGNORE_INDEX)
    tone = warp_layer(world.tone, base, frame_size, 0)
    footprint = labels == SemanticClass.BUILDING
    if not perspective:
        labels[footprint] = SemanticClass.ROOF
        return View(labels, tone)
    roof = np.zeros_like(footprint)
    for level, height_m in enumerate(world.levels_m, start=1):
        alt = max(pose.alt_m - height_m, MIN_CLEARANCE_M)
        affine = affine_at(alt) if alt != pose.alt_m else base
        levels = warp_layer(world.height_level, affine, frame_size, 0)
        hit = levels == level
        if not hit.any():
            continue
        roof |= hit
        tone[hit] = warp_layer(world.tone, affine, frame_size, 0)[hit]
    labels[footprint] = SemanticClass.BUILDING  # walls, unless a roof covers them
    labels[roof] = SemanticClass.ROOF
    return View(labels, tone)


# ----------------------------------------------------------------------------- texture

ROOF_COLOURS = np.array(
    [(172, 74, 62), (122, 112, 104), (64, 64, 70), (204, 202, 196), (142, 94, 72), (92, 104, 116)],
    dtype=np.float32,
)
"""(6, 3) float32 RGB roof colours; a building's tone picks one."""
_VEHICLE_COLOURS = np.array(
    [(230, 230, 230), (25, 25, 28), (160, 160, 165), (170, 30, 30), (30, 60, 140), (200, 200, 60)],
    dtype=np.float32,
)
BASE_COLOURS: dict[int, tuple[float, float, float]] = {
    SemanticClass.GROUND: (152, 142, 122),
    SemanticClass.BUILDING: (92, 86, 80),
    SemanticClass.ROAD: (82, 82, 88),
    SemanticClass.VEGETATION: (64, 112, 52),
    SemanticClass.WATER: (38, 66, 96),
}
# (cell size m, amplitude) octaves per class: what makes the classes look different.
_TEXTURE: dict[int, tuple[tuple[float, float], ...]] = {
    SemanticClass.GROUND: ((0.6, 18.0), (6.0, 22.0)),
    SemanticClass.BUILDING: ((0.8, 10.0),),
    SemanticClass.ROAD: ((0.4, 8.0), (12.0, 10.0)),
    SemanticClass.VEGETATION: ((2.5, 42.0), (0.7, 16.0)),
    SemanticClass.VEHICLE: ((0.5, 6.0),),
    SemanticClass.ROOF: ((1.5, 14.0),),
    SemanticClass.WATER: ((10.0, 10.0), (1.0, 4.0)),
}


def value_noise(
    x: NDArray[np.float64], y: NDArray[np.float64], cell: float, seed: int
) -> NDArray[np.float32]:
    """Smooth lattice noise in [-1, 1] at world coordinates (metres), cell size ``cell``."""
    gx, gy = x / cell, y / cell
    ix, iy = np.floor(gx).astype(np.int64), np.floor(gy).astype(np.int64)
    fx, fy = gx - ix, gy - iy
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    mask = np.int64(0xFFFFFFFF)

    def corner(i: NDArray[np.int64], j: NDArray[np.int64]) -> NDArray[np.float64]:
        v = (i * 374761393 + j * 668265263 + seed * 1442695041) & mask
        v = ((v ^ (v >> 13)) * 1274126177) & mask
        return (v & 0xFFFF) / 32767.5 - 1.0

    top = corner(ix, iy) * (1 - fx) + corner(ix + 1, iy) * fx
    bottom = corner(ix, iy + 1) * (1 - fx) + corner(ix + 1, iy + 1) * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)


def texture_rgb(
    labels: NDArray[np.uint8],
    tone: NDArray[np.uint8],
    x_m: NDArray[np.float64],
    y_m: NDArray[np.float64],
    seed: int = 0,
) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB of a semantic layer, textured at world coordinates (metres)."""
    out = np.zeros((*labels.shape, 3), dtype=np.float32)
    for cls, octaves in _TEXTURE.items():
        where = labels == cls
        if not where.any():
            continue
        if cls == SemanticClass.ROOF:
            colour = ROOF_COLOURS[tone[where] % len(ROOF_COLOURS)]
        elif cls == SemanticClass.VEHICLE:
            colour = _VEHICLE_COLOURS[tone[where] % len(_VEHICLE_COLOURS)]
        else:
            colour = np.broadcast_to(
                np.asarray(BASE_COLOURS[cls], dtype=np.float32), (int(where.sum()), 3)
            )
        shade = np.zeros(int(where.sum()), dtype=np.float32)
        for octave, (cell, amplitude) in enumerate(octaves):
            shade += amplitude * value_noise(
                x_m[where], y_m[where], cell, seed * 31 + cls * 7 + octave
            )
        out[where] = colour + shade[:, None]
    return np.clip(out, 0, 255).astype(np.uint8)


def frame_world_coords(
    affine: NDArray[np.float64], frame_size: tuple[int, int], meters_per_pixel: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World coordinates (metres from the map's top-left corner, y southwards) per pixel."""
    width, height = frame_size
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    col = affine[0, 0] * u + affine[0, 1] * v + affine[0, 2] + 0.5
    row = affine[1, 0] * u + affine[1, 1] * v + affine[1, 2] + 0.5
    return col * meters_per_pixel, row * meters_per_pixel


class MapImage:
    """A real RGB map mosaic sampled at any scale (pyramid levels built on demand)."""

    def __init__(self, image: NDArray[np.uint8]) -> None:
        self.levels = [image]

    def level(self, k: int) -> NDArray[np.uint8]:
        import cv2

        while len(self.levels) <= k:
            self.levels.append(cv2.pyrDown(self.levels[-1]).astype(np.uint8, copy=False))
        return self.levels[k]

    def sample(self, affine: NDArray[np.float64], frame_size: tuple[int, int]) -> NDArray[np.uint8]:
        """Bilinear RGB view, from the pyramid level closest to one map pixel per frame pixel."""
        import cv2

        scale = math.hypot(affine[0, 0], affine[1, 0])
        k = max(0, math.floor(math.log2(max(scale, 1.0))))
        factor = 2.0**k
        scaled = affine.copy()
        scaled[:, :2] /= factor
        scaled[:, 2] = (affine[:, 2] + 0.5) / factor - 0.5
        return cv2.warpAffine(
            self.level(k),
            scaled,
            frame_size,
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(0, 0, 0),
        ).astype(np.uint8, copy=False)


def render_rgb(
    view: View,
    affine: NDArray[np.float64],
    frame_size: tuple[int, int],
    meters_per_pixel: float,
    blur_sigma_px: float,
    rng: np.random.Generator,
    map_image: MapImage | None = None,
    seed: int = 0,
    gain: NDArray[np.float64] | None = None,
) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB frame of ``view``: real imagery or texture, blur, colour balance
    (``gain`` per channel), sensor noise. ``seed`` 0 is the map image's texture."""
    import cv2

    if map_image is not None:
        rgb = map_image.sample(affine, frame_size)
    else:
        x_m, y_m = frame_world_coords(affine, frame_size, meters_per_pixel)
        rgb = texture_rgb(view.labels, view.tone, x_m, y_m, seed)
    if blur_sigma_px > 0.3:
        rgb = cv2.GaussianBlur(rgb, (0, 0), blur_sigma_px).astype(np.uint8, copy=False)
    noisy = rgb.astype(np.float32)
    if gain is not None:
        noisy *= gain.astype(np.float32)
    noisy += rng.normal(0, 3.0, rgb.shape).astype(np.float32)
    return np.clip(noisy, 0, 255).astype(np.uint8)


def render_map_image(labels: NDArray[np.uint8], meters_per_pixel: float) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 stand-in "satellite image" of a semantic map: the map itself
    (no flight-day changes), textured as the simulated frames are."""
    from mafs_tools.simulate.disagreement import Disagreement
    from mafs_tools.simulate.world import build_world

    world = build_world(labels, meters_per_pixel, Disagreement(), np.random.default_rng(0))
    return render_map_rgb(world, meters_per_pixel)


def render_map_rgb(
    world: World, meters_per_pixel: float, seed: int = 0, chunk_rows: int = 512
) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 textured rendering of the whole map (roofs flat), in row chunks."""
    height, width = world.shape
    out = np.empty((height, width, 3), dtype=np.uint8)
    cols = (np.arange(width, dtype=np.float64) + 0.5) * meters_per_pixel
    for start in range(0, height, chunk_rows):
        stop = min(start + chunk_rows, height)
        labels = world.labels[start:stop].copy()
        labels[labels == SemanticClass.BUILDING] = SemanticClass.ROOF
        rows = (np.arange(start, stop, dtype=np.float64) + 0.5) * meters_per_pixel
        x_m, y_m = np.meshgrid(cols, rows)
        out[start:stop] = texture_rgb(labels, world.tone[start:stop], x_m, y_m, seed)
    return out
