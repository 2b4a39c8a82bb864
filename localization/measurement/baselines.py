"""Glue: the per-frame measurement of a baseline method on a route (no search cost: the
filter's global moves draw uniformly for the baselines)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from numpy.typing import NDArray

from localization.maps import SemanticMap
from localization.measurement.features import FeatureMap, feature_costs, match_frame
from localization.measurement.intensity import GrayMap, hist_costs, mi_costs, ncc_costs
from localization.observation import observation_from_gray
from localization.state import Measurement, MeasurementFactory
from localization.types import LocalizeOptions
from mafs_tools.camera import Camera
from mafs_tools.dataset import MapDir, RouteDir
from mafs_tools.errors import MissingFileError

INTENSITY_MODELS = {"ncc": ncc_costs, "hist": hist_costs, "mi": mi_costs}
FEATURE_DETECTORS = {"orb": "orb"}


def baseline_measurements(
    method: str,
    route: RouteDir,
    semantic_map: SemanticMap,
    camera: Camera,
    options: LocalizeOptions,
    nominal_alt_m: float,
) -> MeasurementFactory:
    """``frame index -> Measurement`` of an RGB baseline on ``route``'s frames (see
    :func:`gray_measure`)."""
    measure = gray_measure(method, route.map, semantic_map, camera, options, nominal_alt_m)
    return lambda index: measure(frame_gray(route.read_frame(index)))


def frame_gray(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(H, W) uint8 grey of an (H, W, 3) RGB frame."""
    import cv2

    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)  # type: ignore[return-value]


def gray_measure(
    method: str,
    map_dir: MapDir,
    semantic_map: SemanticMap,
    camera: Camera,
    options: LocalizeOptions,
    nominal_alt_m: float,
) -> Callable[[NDArray[np.uint8]], Measurement]:
    """``grey frame -> Measurement`` of an RGB baseline on ``map_dir``'s image.

    Frame samples average a grid cell of the view; the map is smoothed to the cell size
    the view has at ``nominal_alt_m`` so both are compared at the same scale.
    """
    if map_dir.image_path is None:
        raise MissingFileError(
            map_dir.layout.image_png, f"RGB map image (the {method} baseline needs it)"
        )
    rgb, covered = map_dir.read_image_and_coverage()
    cell_m = float(camera.footprint_m(nominal_alt_m)[0]) / math.sqrt(
        options.samples / camera.aspect
    )
    smooth = cell_m / 2 if method in INTENSITY_MODELS else 0.0
    mpp = semantic_map.meters_per_pixel
    gray_map = GrayMap.from_rgb(
        rgb, semantic_map.factor, mpp, smooth, options.device, covered=covered
    )
    del rgb, covered

    if method in INTENSITY_MODELS:
        model = INTENSITY_MODELS[method]

        def intensity_of(gray: NDArray[np.uint8]) -> Measurement:
            obs = observation_from_gray(gray, camera, options.samples, device=options.device)
            return Measurement(lambda particles: model(particles, obs, gray_map))

        return intensity_of

    feature_map = FeatureMap.from_gray(
        gray_map.gray.to(torch.uint8).cpu().numpy(),
        FEATURE_DETECTORS[method],
        covered=None if gray_map.covered is None else gray_map.covered.cpu().numpy(),
    )

    def features_of(gray: NDArray[np.uint8]) -> Measurement:
        frame = match_frame(gray, feature_map, camera.hfov_deg, device=options.device)
        if frame is None:
            return Measurement(
                lambda particles: torch.ones(len(particles), device=particles.device)
            )
        return Measurement(lambda particles: feature_costs(particles, frame, mpp))

    return features_of
