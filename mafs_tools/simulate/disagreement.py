"""How the simulated flight disagrees with the map: named, documented, seeded settings.

Three sources, kept apart because they land in different files:

* the **world** changed since the map was made (buildings added or removed, seasonal
  vegetation, parked vehicles) and the camera sees it in **perspective** (roofs of tall
  buildings displaced away from the nadir point, walls showing): real differences, part
  of the true view (``route/labels_true/``);
* the **segmenter** gets the view wrong (spatially correlated class confusion, boundary
  jitter, detail lost with altitude): ``route/labels/`` against ``labels_true/``;
* the drone's **sensors** are noisy (odometry, altitude, compass bias): the ``odom_*`` and
  ``compass_yaw_deg`` columns of ``telemetry.csv``.

Presets: ``clean`` (none of it: the view is the map crop), ``paper`` (calibrated so the
masks score about 79% mIoU against the true view, the paper's SegFormer-B0 figure) and
``hard`` (everything stronger), one YAML file each in ``mafs_tools/configs/presets/``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter

from mafs_tools.classes import IGNORE_INDEX, NUM_CLASSES, SemanticClass
from mafs_tools.config import Configured, Setting, build, read_yaml
from mafs_tools.configs import config_file, config_names
from mafs_tools.errors import ConfigError
from mafs_tools.geo import east_north_to_body


@dataclass(frozen=True)
class Disagreement:
    """Every knob of the disagreement model. Zero everywhere is the ``clean`` preset."""

    # -- the world has changed since the map was made (true view differs from the map)
    buildings_removed: float = 0.0
    """Share of the map's buildings demolished since."""
    buildings_added: float = 0.0
    """New buildings, as a share of the map's building count."""
    vegetation_change_m: float = 0.0
    """Seasonal foliage: vegetation grows (+) into open ground or shrinks (-), metres."""
    vehicles_per_hectare: float = 0.0
    """Parked vehicles per hectare of road."""
    building_height_m: tuple[float, float] = (0.0, 0.0)
    """Range of building heights; above zero, roofs are displaced away from the nadir
    point by perspective and the walls facing the camera show."""
    appearance_change: float = 0.0
    """Another day, another look: 0 textures the frames exactly like the map image; above
    0 the fine texture differs and each colour channel is scaled by up to 10% x this."""
    # -- the segmenter gets the view wrong (labels/ vs labels_true/)
    confusion_share: float = 0.0
    """Share of the frame covered by blobs whose class is confused."""
    confusion_blob_m: float = 15.0
    """Size (correlation length) of the confused blobs, ground metres."""
    boundary_jitter_m: float = 0.0
    """Amplitude of the smooth displacement of class boundaries, ground metres."""
    blur_px_per_100m: float = 0.0
    """Detail lost with height: the sigma (frame pixels) of a Gaussian class vote, per
    100 m of height."""
    # -- the drone's sensors are noisy (telemetry odometry columns)
    yaw_bias_deg: float = 0.0
    """Constant compass error of ``compass_yaw_deg``."""
    yaw_noise_deg: float = 0.0
    """Per-frame noise of the compass and of the odometry's yaw change (1 sigma)."""
    odometry_noise: float = 0.0
    """Relative error of the odometry displacement (1 sigma, share of the step)."""
    odometry_noise_m: float = 0.0
    """Absolute error of the odometry displacement per frame (1 sigma, metres)."""
    altitude_noise_m: float = 0.0
    """Error of the odometry's altitude change per frame (1 sigma, metres)."""

    def __post_init__(self) -> None:
        for name in ("buildings_removed", "confusion_share"):
            value = getattr(self, name)
            if not 0 <= value < 1:
                raise ConfigError(f"{name} must be in [0, 1), got {value}")
        for f in fields(self):
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if any(not math.isfinite(v) for v in values):
                raise ConfigError(f"{f.name} must be finite, got {value}")
            if f.name != "vegetation_change_m" and any(v < 0 for v in values):
                raise ConfigError(f"{f.name} must not be negative, got {value}")

    @property
    def perspective(self) -> bool:
        return self.building_height_m[1] > 0

    def to_json(self) -> dict[str, Any]:
        obj = asdict(self)
        obj["building_height_m"] = list(self.building_height_m)
        return obj


PRESET_NAMES: tuple[str, ...] = config_names("presets")
"""The presets, one YAML file each in ``mafs_tools/configs/presets/`` (the file says what it
models and how it was calibrated)."""


def preset_settings(name: str) -> list[Setting]:
    """The settings of preset ``name``, with its file as their source."""
    return read_yaml(config_file("presets", name), source=f"presets/{name}.yaml")


def preset(name: str, overrides: Sequence[str] = ()) -> Configured[Disagreement]:
    """Preset ``name`` with ``overrides`` (``--set KEY=VALUE`` strings) on top, and where
    each value came from (:func:`~mafs_tools.config.build`: the preset is the file layer)."""
    return build(Disagreement, preset_settings(name), overrides=overrides)


# ----------------------------------------------------------------------------- segmenter

SEGMENTER_KNOBS: tuple[str, ...] = ("confusion_share", "boundary_jitter_m", "blur_px_per_100m")
"""The segmenter's error knobs that :func:`with_segmenter_error` scales (the confused
blobs keep their size, ``confusion_blob_m``)."""


def with_segmenter_error(settings: Disagreement, error: float) -> Disagreement:
    """``settings`` with every segmenter knob (:data:`SEGMENTER_KNOBS`) times ``error``:
    0 a perfect segmenter, 1 ``settings`` as they are, 2 twice the confused area, boundary
    jitter and blur. The world and the sensors are kept, so a route seed flies the same
    flight over the same world at every ``error``; only its masks get worse.

    On the Helsinki map at 200 m the ``paper`` preset's masks score about 0.91 mIoU at
    0.5, 0.79 at 1, 0.61 at 2, 0.47 at 3 and 0.31 at 4.4 (three 4 km flights; the
    ``segmentation-quality`` bench suite reports each level's measured mIoU).
    """
    if not (math.isfinite(error) and error >= 0):
        raise ConfigError(f"a segmenter error is a finite scale >= 0, got {error}")
    share = settings.confusion_share * error
    if share >= 1:
        raise ConfigError(
            f"segmenter error {error:g} makes confusion_share {share:g} (the preset's "
            f"{settings.confusion_share:g} x {error:g}), which must stay below 1: use a "
            f"segmenter error below {1 / settings.confusion_share:g}"
        )
    return replace(settings, **{name: getattr(settings, name) * error for name in SEGMENTER_KNOBS})


CONFUSED_WITH: dict[int, tuple[int, ...]] = {
    SemanticClass.GROUND: (SemanticClass.ROAD, SemanticClass.VEGETATION, SemanticClass.ROOF),
    SemanticClass.BUILDING: (SemanticClass.ROOF, SemanticClass.GROUND),
    SemanticClass.ROAD: (SemanticClass.GROUND, SemanticClass.ROOF),
    SemanticClass.VEGETATION: (SemanticClass.GROUND, SemanticClass.ROAD),
    SemanticClass.VEHICLE: (SemanticClass.ROAD, SemanticClass.GROUND),
    SemanticClass.ROOF: (SemanticClass.GROUND, SemanticClass.ROAD, SemanticClass.BUILDING),
    SemanticClass.WATER: (SemanticClass.GROUND, SemanticClass.VEGETATION),
}
"""What a segmenter mistakes each UAV class for, in blobs (plausible SegFormer errors)."""


def _smooth_field(
    shape: tuple[int, int], sigma_px: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Gaussian-correlated noise with zero mean and unit variance."""
    field = gaussian_filter(rng.standard_normal(shape), max(sigma_px, 0.5), mode="wrap")
    return (field - field.mean()) / max(float(field.std()), 1e-12)


def soft_majority_filter(labels: NDArray[np.uint8], sigma_px: float) -> NDArray[np.uint8]:
    """Each pixel takes the class with the largest Gaussian-weighted vote (ignore kept).

    Continuous in ``sigma_px``: small details vanish gradually as the sigma grows.
    """
    import cv2

    if sigma_px < 0.3:
        return labels
    votes = np.stack(
        [
            cv2.GaussianBlur((labels == c).astype(np.float32), (0, 0), sigma_px)
            for c in range(NUM_CLASSES)
        ]
    )
    out = np.argmax(votes, axis=0).astype(np.uint8)
    out[labels == IGNORE_INDEX] = IGNORE_INDEX
    return out


def segmentation_errors(
    true_view: NDArray[np.uint8],
    alt_m: float,
    ground_m_per_px: float,
    settings: Disagreement,
    rng: np.random.Generator,
) -> NDArray[np.uint8]:
    """(H, W) uint8 mask a segmenter would produce for ``true_view`` (UAV class ids).

    ``ground_m_per_px`` is the frame's ground sample distance.
    """
    import cv2

    mask = true_view.copy()
    height, width = mask.shape
    mask = soft_majority_filter(mask, settings.blur_px_per_100m * alt_m / 100.0)
    if settings.boundary_jitter_m > 0:
        amplitude = settings.boundary_jitter_m / ground_m_per_px
        sigma = max(2.0, 4.0 * amplitude)
        dx = _smooth_field((height, width), sigma, rng) * amplitude
        dy = _smooth_field((height, width), sigma, rng) * amplitude
        grid_x, grid_y = np.meshgrid(
            np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32)
        )
        mask = cv2.remap(
            mask,
            grid_x + dx.astype(np.float32),
            grid_y + dy.astype(np.float32),
            cv2.INTER_NEAREST,
            borderMode=cv2.BORDER_REPLICATE,
        )
        mask[true_view == IGNORE_INDEX] = IGNORE_INDEX
    if settings.confusion_share > 0:
        sigma = settings.confusion_blob_m / ground_m_per_px / 2.0
        blob_field = _smooth_field((height, width), sigma, rng)
        threshold = np.quantile(blob_field, 1.0 - settings.confusion_share)
        blobs = blob_field > threshold
        choice = _smooth_field((height, width), sigma, rng)
        pick = np.clip(((choice + 3.0) / 6.0 * 6).astype(np.int64), 0, 5)
        confused = mask.copy()
        for cls, targets in CONFUSED_WITH.items():
            where = blobs & (mask == cls)
            confused[where] = np.asarray(targets, dtype=np.uint8)[pick[where] % len(targets)]
        mask = confused
    return mask


# ----------------------------------------------------------------------------- sensors


def odometry_columns(
    east_m: NDArray[np.float64],
    north_m: NDArray[np.float64],
    alt_m: NDArray[np.float64],
    yaw_deg: NDArray[np.float64],
    settings: Disagreement,
    rng: np.random.Generator,
) -> dict[str, NDArray[np.float64]]:
    """Noisy odometry per frame, relative to the previous frame (zeros on the first).

    ``odom_forward_m`` / ``odom_right_m``: displacement in the body frame of the previous
    frame (forward = top edge of the image); ``odom_dyaw_deg``, ``odom_dalt_m``: yaw and
    altitude change; ``compass_yaw_deg``: the heading the drone reports, with its bias.
    """
    n = len(east_m)
    de = np.diff(east_m, prepend=east_m[:1])
    dn = np.diff(north_m, prepend=north_m[:1])
    forward, right = east_north_to_body(de, dn, np.concatenate([yaw_deg[:1], yaw_deg[:-1]]))
    step = np.hypot(forward, right)
    sigma = settings.odometry_noise * step + settings.odometry_noise_m
    forward = forward + rng.normal(0, 1, n) * sigma
    right = right + rng.normal(0, 1, n) * sigma
    dyaw = np.mod(np.diff(yaw_deg, prepend=yaw_deg[:1]) + 180.0, 360.0) - 180.0
    dyaw = dyaw + rng.normal(0, settings.yaw_noise_deg, n)
    dalt = np.diff(alt_m, prepend=alt_m[:1]) + rng.normal(0, settings.altitude_noise_m, n)
    compass = np.mod(
        yaw_deg + settings.yaw_bias_deg + rng.normal(0, settings.yaw_noise_deg, n), 360.0
    )
    for array in (forward, right, dyaw, dalt):
        array[0] = 0.0
    return {
        "odom_forward_m": forward,
        "odom_right_m": right,
        "odom_dyaw_deg": dyaw,
        "odom_dalt_m": dalt,
        "compass_yaw_deg": compass,
    }
