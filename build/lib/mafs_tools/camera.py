"""Nadir camera model: field of view, image size, ground footprint."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mafs_tools.errors import InputError
from mafs_tools.geo import MapGeoref


def hfov_from_equivalent_focal_length(focal_mm_35: float) -> float:
    """Horizontal field of view (degrees) of a lens given its 35-mm equivalent focal length."""
    return math.degrees(2 * math.atan(36.0 / (2 * focal_mm_35)))


@dataclass(frozen=True)
class Camera:
    """A nadir (straight-down) camera.

    ``width``/``height`` are the native image size in pixels; ``hfov_deg`` the horizontal
    field of view. Frames may be resized copies; the field of view stays the same.
    """

    model: str
    width: int
    height: int
    hfov_deg: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"camera size must be positive, got {self.width}x{self.height}")
        if not (0 < self.hfov_deg < 180):
            raise InputError(f"camera hfov_deg must be in (0, 180), got {self.hfov_deg}")

    @property
    def aspect(self) -> float:
        """height / width."""
        return self.height / self.width

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view, degrees (pinhole, square pixels)."""
        half = math.tan(math.radians(self.hfov_deg) / 2) * self.aspect
        return math.degrees(2 * math.atan(half))

    def footprint_m(self, alt_m: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Ground footprint (width, height) in metres at height ``alt_m`` above the ground."""
        alt = np.asarray(alt_m, dtype=np.float64)
        width = 2.0 * alt * math.tan(math.radians(self.hfov_deg) / 2)
        return width, width * self.aspect

    def footprint_px(
        self, alt_m: ArrayLike, georef: MapGeoref, lat: ArrayLike | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Ground footprint (width, height) in map pixels at height ``alt_m``."""
        width_m, height_m = self.footprint_m(alt_m)
        return georef.meters_to_pixels(width_m, lat), georef.meters_to_pixels(height_m, lat)

    def ground_sample_distance_m(self, alt_m: ArrayLike) -> NDArray[np.float64]:
        """Ground metres covered by one image pixel at height ``alt_m``."""
        return self.footprint_m(alt_m)[0] / self.width

    def resized(self, width: int, height: int) -> Camera:
        """The same camera producing frames of another size (same field of view)."""
        return replace(self, width=width, height=height)


def _preset(model: str, focal_mm_35: float, width: int = 3840, height: int = 2160) -> Camera:
    return Camera(model, width, height, round(hfov_from_equivalent_focal_length(focal_mm_35), 2))


CAMERA_PRESETS: dict[str, Camera] = {
    # 4K video; horizontal FOV from the published 35-mm equivalent focal lengths.
    "mavic3e-wide": _preset("DJI Mavic 3E wide", 24.0),
    "mavic3": _preset("DJI Mavic 3 (Hasselblad L2D-20c)", 24.0),
    "mini": _preset("DJI Mini 2/3", 24.0),
    "phantom4": _preset("DJI Phantom 4", 20.0),
    "phantom4-pro": _preset("DJI Phantom 4 Pro", 24.0),
}
"""Presets of real drones (4K video frames). Names are what ``--camera`` accepts."""


def camera_preset(name: str) -> Camera:
    """A preset by name; raises :class:`InputError` listing the choices."""
    try:
        return CAMERA_PRESETS[name]
    except KeyError:
        choices = ", ".join(sorted(CAMERA_PRESETS))
        raise InputError(f"unknown camera preset {name!r}: choose one of {choices}") from None


def frame_to_map_affine(
    camera: Camera,
    frame_width: int,
    frame_height: int,
    col: float,
    row: float,
    alt_m: float,
    yaw_deg: float,
    meters_per_pixel: float,
) -> NDArray[np.float64]:
    """(2, 3) affine taking frame pixel indices to map pixel indices (OpenCV convention).

    The camera looks straight down from map position ``(col, row)`` (outer-corner
    convention, as :class:`~mafs_tools.geo.MapGeoref` uses) at ``alt_m`` above the
    ground, the top edge of the frame pointing at ``yaw_deg`` (clockwise from north).
    ``meters_per_pixel`` is the map's ground resolution at the camera. The result maps
    index space (pixel ``i`` centred at ``i``) and is what ``cv2.warpAffine`` wants with
    ``WARP_INVERSE_MAP``.
    """
    footprint_px = float(camera.footprint_m(alt_m)[0]) / meters_per_pixel
    scale = footprint_px / frame_width
    yaw = math.radians(yaw_deg)
    cos, sin = math.cos(yaw), math.sin(yaw)
    # Frame right -> map (cos, sin); frame down -> map (-sin, cos) (rows grow southwards).
    linear = scale * np.array([[cos, -sin], [sin, cos]], dtype=np.float64)
    centre_frame = np.array([frame_width / 2 - 0.5, frame_height / 2 - 0.5])
    centre_map = np.array([col - 0.5, row - 0.5])
    offset = centre_map - linear @ centre_frame
    return np.hstack([linear, offset[:, None]])
