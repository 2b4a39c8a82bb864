"""Glue: the per-frame measurement of a baseline method on a route (no search cost: the
filter's global moves draw uniformly for the baselines)."""

from __future__ import annotations

import math

import numpy as np
import torch

from localization.maps import SemanticMap
from localization.measurement.features import FeatureMap, feature_costs, match_frame
from localization.measurement.intensity import GrayMap, hist_costs, mi_costs, ncc_costs
from localization.observation import observation_from_gray
from localization.state import Measurement, MeasurementFactory
from localization.types import LocalizeOptions
from mafs_tools.camera import Camera
from mafs_tools.dataset import RouteDir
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
    """``frame index -> Measurement`` of an RGB baseline on ``route``.

    Frame samples average a grid cell of the view; the map is smoothed to the cell size
    the view has at ``nominal_alt_m`` so both are compared at the same scale.
    """
    import cv2

    if route.map.image_path is None:
        raise MissingFileError(
            route.map.layout.image_png, f"RGB map image (the {method} baseline needs it)"
        )
    rgb, covered = route.map.read_image_and_coverage()
    cell_m = float(camera.footprint_m(nominal_alt_m)[0]) / math.sqrt(
        options.samples / camera.aspect
    )
    smooth = cell_m / 2 if method in INTENSITY_MODELS else 0.0
    mpp = semantic_map.meters_per_pixel
    gray_map = GrayMap.from_rgb(
        rgb, semantic_map.factor, mpp, smooth, options.device, covered=covered
    )
    del rgb, covered

    def frame_gray(index: int) -> np.ndarray:
        return cv2.cvtColor(route.read_frame(index), cv2.COLOR_RGB2GRAY)

    if method in INTENSITY_MODELS:
        model = INTENSITY_MODELS[method]

        def intensity_for_frame(index: int) -> Measurement:
            obs = observation_from_gray(
                frame_gray(index), camera, options.samples, device=options.device
            )
            return Measurement(lambda particles: model(particles, obs, gray_map))

        return intensity_for_frame

    feature_map = FeatureMap.from_gray(
        gray_map.gray.to(torch.uint8).cpu().numpy(),
        FEATURE_DETECTORS[method],
        covered=None if gray_map.covered is None else gray_map.covered.cpu().numpy(),
    )

    def features_for_frame(index: int) -> Measurement:
        frame = match_frame(frame_gray(index), feature_map, camera.hfov_deg, device=options.device)
        if frame is None:
            return Measurement(
                lambda particles: torch.ones(len(particles), device=particles.device)
            )
        return Measurement(lambda particles: feature_costs(particles, frame, mpp))

    return features_for_frame
