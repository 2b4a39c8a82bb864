"""Localise a route: the glue between a route directory, a measurement model and the filter.

Ground truth (the telemetry's lat/lon/alt/yaw) is read only to score the estimate after
the run and to check the route lies on the map; the estimate never sees it. When the
telemetry has no odometry columns, odometry is derived from consecutive positions, as
the paper does with GNSS deltas (``odometry_source`` in ``metrics.json`` says which).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import replace
from functools import cache, partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from localization.config import FilterConfig
from localization.filter import ParticleFilter, StepResult
from localization.gis import write_gis
from localization.initial import PriorPose
from localization.maps import SemanticMap
from localization.measurement.swa import ChannelConfusion, FieldLevel, level_costs, swa_costs
from localization.metrics import METRIC_FIELDS, compute_metrics
from localization.motion import Odometry
from localization.observation import Observation, observation_from_mask
from localization.odometry import odometry_sequence
from localization.plots import plot_errors, plot_trajectory
from localization.scored import score, write_scored_csv
from localization.state import (
    CostFunction,
    Measurement,
    MeasurementFactory,
    Particles,
    YawPrior,
)
from localization.trajectory import FrameEstimate, trajectory_csv
from localization.types import LocalizeOptions, LocalizeResult, MaskSource
from mafs_tools.camera import Camera
from mafs_tools.classes import SemanticClass, uav_to_sat_lut
from mafs_tools.dataset import MapDir, RouteDir
from mafs_tools.dataset.atomic import atomic_write_json, atomic_write_text
from mafs_tools.dataset.frames import COMPASS_COLUMN
from mafs_tools.dataset.layout import RunLayout
from mafs_tools.errors import (
    ConfigError,
    DatasetError,
    GeoreferenceError,
    InputError,
    MissingFileError,
    ModelError,
)
from mafs_tools.geo import Pose
from mafs_tools.masks import Mask, mask_ids

__all__ = [
    "check_prior",
    "frame_estimate",
    "localize_route",
    "route_masks",
    "run_label",
    "semantic_map_for",
    "swa_measure",
    "write_outputs",
]

_log = logging.getLogger(__name__)

METHOD_NAMES: dict[str, str] = {
    "swa": "SWA-PF",
    "ncc": "NCC baseline",
    "hist": "histogram baseline",
    "mi": "mutual-information baseline",
    "orb": "ORB-feature baseline",
}
"""Human name of each method, for plot titles and reports."""


def route_masks(route: RouteDir) -> MaskSource:
    """Masks from the route's ``labels/<stem>.png``."""

    def read(index: int) -> NDArray[np.uint8]:
        return route.read_frame_labels(index)

    if not route.label_path(0).is_file():
        raise DatasetError(
            f"{route.label_path(0)}: no frame masks (route/labels/); use --model to segment frames"
        )
    return read


def _check_route(route: RouteDir) -> Camera:
    """The camera of a route the filter can run on (a camera model, frames, a path over
    the map)."""
    if route.camera is None:
        raise DatasetError(
            f"{route.layout.camera_json}: missing; the footprint needs the camera model"
        )
    if len(route.frames) == 0:
        raise DatasetError(f"{route.layout.telemetry_csv}: no frames")
    col, row = route.map.georef.lonlat_to_pixel(lon=route.frames.lon, lat=route.frames.lat)
    inside = route.map.georef.contains_pixel(col, row)
    if not inside.any():
        raise DatasetError(
            f"{route.layout.telemetry_csv}: the route lies entirely outside the map "
            f"{route.map.path}; is this the right map?"
        )
    return route.camera


def _frame_count(route: RouteDir, options: LocalizeOptions) -> int:
    """Frames a run localises: the route's, at most ``options.max_frames``."""
    frames = len(route.frames)
    return frames if options.max_frames is None else min(options.max_frames, frames)


def check_prior(prior: Pose, route: RouteDir, altitude_range_m: tuple[float, float]) -> None:
    """Refuse a prior pose that lies off the route's map (the filter would start, and
    report its first estimates, wherever it says: thousands of kilometres away) or whose
    altitude lies outside ``altitude_range_m`` (metres; the start would clamp every
    particle to the range's edge)."""
    georef = route.map.georef
    col, row = georef.lonlat_to_pixel(lon=prior.lon, lat=prior.lat)
    if not bool(georef.contains_pixel(col, row)):
        b = georef.bounds
        raise GeoreferenceError(
            f"prior lat={prior.lat:.6f} lon={prior.lon:.6f} lies outside the map "
            f"{route.map.path} (lon {b.west:.5f}..{b.east:.5f}, lat {b.south:.5f}..{b.north:.5f}); "
            "give a position on the map"
        )
    low, high = altitude_range_m
    if not low <= prior.alt_m <= high:
        raise ConfigError(
            f"prior altitude {prior.alt_m:g} m lies outside the altitude range {low:g}..{high:g} m "
            "(filter.altitude.range_m, --altitude-prior); give an altitude inside it or widen it"
        )


def iterate_filter(
    route: RouteDir,
    semantic_map: SemanticMap,
    config: FilterConfig,
    options: LocalizeOptions,
    measure_frame: MeasurementFactory,
    centre_class: int | None,
    odometry: list[Odometry | None],
    on_step: Callable[[int, Particles], None] | None = None,
) -> Iterator[tuple[int, StepResult, float]]:
    """Run the filter over the route's frames: yields (index, step result, seconds).
    ``on_step(index, particles)`` sees the particles after each frame (not timed)."""
    pf = ParticleFilter(config, semantic_map, seed=options.seed)
    prior = None
    if options.prior is not None:
        check_prior(options.prior, route, config.altitude.range_m)
        col, row = semantic_map.georef.lonlat_to_pixel(lon=options.prior.lon, lat=options.prior.lat)
        prior = PriorPose(
            col=float(col), row=float(row), alt=options.prior.alt_m, yaw=options.prior.yaw_deg
        )
    pf.initialise(centre_class=centre_class, prior=prior)
    headings = compass_headings(route, options.yaw_prior_deg)
    for index in range(_frame_count(route, options)):
        start = time.perf_counter()
        measurement = replace(measure_frame(index), heading=headings[index])
        result = pf.step(odometry[index], measurement)
        seconds = time.perf_counter() - start
        if on_step is not None and pf.particles is not None:
            on_step(index, pf.particles)
        yield index, result, seconds


def semantic_weights(
    options: LocalizeOptions, confusion: ChannelConfusion | None
) -> dict[SemanticClass, float] | None:
    """SWA's per-class weights for a run: measured from the segmenter's confusion matrix
    when one is known and ``options.semantic_weights`` is ``measured``; None (the fixed
    defaults) otherwise."""
    if confusion is None or options.semantic_weights == "fixed":
        return None
    return confusion.class_weights()


def compass_headings(route: RouteDir, sigma_deg: float | None) -> list[YawPrior | None]:
    """Each frame's yaw prior: the telemetry's ``compass_yaw_deg`` (the heading the drone
    reports, a sensor reading like the odometry columns, never the ``yaw_deg`` truth)
    good to ``sigma_deg``; None for every frame without the column, for a frame whose
    reading is missing, or when ``sigma_deg`` is None."""
    compass = route.frames.extra.get(COMPASS_COLUMN)
    if sigma_deg is None or compass is None:
        return [None] * len(route.frames)
    readings = np.asarray(compass, dtype=np.float64)
    return [
        YawPrior(float(value) % 360.0, sigma_deg) if np.isfinite(value) else None
        for value in readings
    ]


def swa_measure(
    semantic_map: SemanticMap,
    camera: Camera,
    options: LocalizeOptions,
    confusion: ChannelConfusion | None = None,
) -> Callable[[Mask], Measurement]:
    """``UAV mask -> Measurement`` of SWA: the cost at ``options.samples`` mask points, the
    search cost and the structured search's view at ``options.search_samples``, the
    coarse cost at ``options.coarse_samples`` on the map's coarse field level (built
    once, when the filter first reads it); the class weights measured from ``confusion``
    (see :func:`semantic_weights`)."""
    weights = semantic_weights(options, confusion)

    def observe(mask: Mask, samples: int) -> Observation:
        return observation_from_mask(
            mask,
            camera,
            samples,
            class_weights=weights,
            centre_weight=options.centre_weight,
            device=options.device,
        )

    def bind(obs: Observation) -> CostFunction:
        return lambda particles: swa_costs(particles, obs, semantic_map)

    level = cache(partial(FieldLevel.of, semantic_map))  # built when first read

    def bind_coarse(obs: Observation) -> CostFunction:
        return lambda particles: level_costs(particles, obs, level())

    def measure(mask: Mask) -> Measurement:
        cost = bind(observe(mask, options.samples))
        coarse = None
        if options.coarse_samples > 0:
            coarse = bind_coarse(observe(mask, options.coarse_samples))
        if options.search_samples <= 0:
            return Measurement(cost, coarse=coarse)
        view = observe(mask, options.search_samples)
        return Measurement(cost, bind(view), view, coarse=coarse)

    return measure


def _swa_measurements(
    route: RouteDir,
    semantic_map: SemanticMap,
    camera: Camera,
    options: LocalizeOptions,
    masks: MaskSource,
    confusion: ChannelConfusion | None = None,
) -> MeasurementFactory:
    """``frame index -> Measurement`` of SWA on the frame's semantic mask (see
    :func:`swa_measure`)."""
    measure = swa_measure(semantic_map, camera, options, confusion)

    def swa_measurement(index: int) -> Measurement:
        try:
            return measure(masks(index))
        except ModelError:
            raise  # names the model already; the frame has no label file to name
        except InputError as exc:
            raise InputError(f"{route.label_path(index)}: {exc}") from None

    return swa_measurement


def _measurements(
    route: RouteDir,
    semantic_map: SemanticMap,
    camera: Camera,
    config: FilterConfig,
    options: LocalizeOptions,
    masks: MaskSource | None,
    confusion: ChannelConfusion | None = None,
) -> tuple[MeasurementFactory, int | None]:
    """The measurement model of ``options.method`` (frame index -> that frame's
    measurement) and, for semantic initialisation, the satellite class under the first
    frame's centre."""
    if options.method != "swa":
        from localization.measurement.baselines import baseline_measurements

        nominal_alt_m = sum(config.altitude.range_m) / 2
        factory = baseline_measurements(
            options.method, route, semantic_map, camera, options, nominal_alt_m
        )
        if config.init.method == "semantic":
            raise InputError("semantic initialisation needs semantic masks (--method swa)")
        return factory, None
    if masks is None:
        masks = route_masks(route)
    centre_class = None
    if config.init.method == "semantic":
        first = mask_ids(masks(0))
        centre_class = int(uav_to_sat_lut()[first[first.shape[0] // 2, first.shape[1] // 2]])
    measurements = _swa_measurements(route, semantic_map, camera, options, masks, confusion)
    return measurements, centre_class


def semantic_map_for(map_dir: MapDir, options: LocalizeOptions) -> SemanticMap:
    """A map folder prepared for the filter: in RAM, or memory-mapped from
    ``options.fields_cache`` (the decoded labels are dropped once the fields exist). An
    RGB method on a map without ``label.png`` gets the bare working grid."""
    if map_dir.label_path is None:
        if options.method != "swa":
            return SemanticMap.imagery_only(
                map_dir.georef, options.map_resolution_m, options.device
            )
        raise MissingFileError(
            map_dir.layout.label_png,
            "semantic map label.png, which SWA-PF compares the frames' classes with (make it "
            "with 'mafs segment MODEL MAP_DIR' or 'mafs osm'; --method ncc|mi|orb|hist need "
            "only img.png)",
        )
    labels = map_dir.read_labels()
    if options.fields_cache is None:
        return SemanticMap.build(
            labels, map_dir.georef, options.map_resolution_m, options.clip_m, options.device
        )
    return SemanticMap.cached(
        Path(options.fields_cache),
        labels,
        map_dir.georef,
        options.map_resolution_m,
        options.clip_m,
    )


def localize_route(
    route: RouteDir,
    config: FilterConfig,
    options: LocalizeOptions,
    masks: MaskSource | None = None,
    progress: bool = True,
    on_step: Callable[[int, Particles], None] | None = None,
    confusion: ChannelConfusion | None = None,
) -> LocalizeResult:
    """Localise every frame of ``route``, then score the run against its telemetry once
    (:func:`localization.scored.score`). ``masks``: UAV masks per frame index (SWA);
    ``on_step(index, particles)``: called after each frame (e.g. a
    :class:`~localization.snapshots.ParticleRecorder`); ``confusion``: the segmenter's
    validation confusion (a model card's, a route's ``labels/confusion.json``), which
    SWA's class weights are measured from.

    An unset ``config.likelihood.scale`` takes the method's scale (``LIKELIHOOD_SCALE``).
    """
    from tqdm import tqdm

    config = config.with_likelihood_scale(options.method)
    camera = _check_route(route)
    semantic_map = semantic_map_for(route.map, options)
    odometry, odometry_source = odometry_sequence(route.frames)
    _log.info(
        "%s: %d frames, method %s, odometry from %s",
        route.root.name,
        _frame_count(route, options),
        options.method,
        odometry_source,
    )
    measure_frame, centre_class = _measurements(
        route, semantic_map, camera, config, options, masks, confusion
    )
    steps = iterate_filter(
        route, semantic_map, config, options, measure_frame, centre_class, odometry, on_step
    )
    bar = tqdm(
        steps,
        total=_frame_count(route, options),
        desc=f"localize ({options.method})",
        unit="frame",
        disable=not progress,
    )
    estimates: list[FrameEstimate] = []
    total = 0.0
    for index, result, seconds in bar:
        total += seconds
        estimates.append(frame_estimate(route, semantic_map, index, result, total))
        bar.set_postfix(spread=f"{estimates[-1].spread_m:.0f}m", n=result.particle_count)
    scored = score(estimates, route.frames) if estimates else None
    metrics = compute_metrics(scored) if scored is not None else None
    return LocalizeResult(estimates, scored, metrics, semantic_map, odometry_source, options.method)


def frame_estimate(
    route: RouteDir,
    semantic_map: SemanticMap,
    index: int,
    result: StepResult,
    processing_s: float,
) -> FrameEstimate:
    """Frame ``index``'s step result in degrees and metres; ``processing_s``: the run's
    cumulative processing time up to it."""
    e = result.estimate
    pose = e.mode
    lon, lat = semantic_map.georef.pixel_to_lonlat(pose.col, pose.row)
    return FrameEstimate(
        frame=route.frames.frame[index],
        time_s=float(route.frames.time_s[index]),
        lat=float(lat),
        lon=float(lon),
        alt_m=pose.alt,
        yaw_deg=pose.yaw,
        converged=e.converged,
        spread_m=pose.spread_m,
        particle_count=result.particle_count,
        processing_s=processing_s,
        modes=e.mode_count,
        top_two_ratio=e.top_two_ratio,
        inconsistent=result.inconsistent,
    )


def run_label(method: str, model: Path | None) -> str:
    """How plots and reports name a run: the method and where its masks came from."""
    name = METHOD_NAMES.get(method, method)
    if method != "swa":
        return f"{name} (RGB)"
    return f"{name} (model {model.name})" if model is not None else f"{name} (route masks)"


def write_outputs(
    out: Path,
    route: RouteDir,
    result: LocalizeResult,
    plots: bool = True,
    label: str | None = None,
    details: Mapping[str, Any] | None = None,
) -> None:
    """Every output of a run, each written atomically: ``trajectory.csv`` (the estimate),
    ``trajectory.geojson|gpx|kml``, ``scored.csv`` and ``metrics.json`` (against the
    telemetry), ``trajectory.png`` and ``error.png``. ``label`` names the run in titles
    (default: the method's name); ``details`` go into ``metrics.json`` as they are."""
    label = label or METHOD_NAMES.get(result.method, result.method)
    title = f"{route.root.name}: {label}"
    layout = RunLayout(out)
    atomic_write_text(layout.trajectory_csv, trajectory_csv(result.estimates))
    write_gis(out, result.estimates, title)
    if result.scored is None or result.metrics is None:
        return
    write_scored_csv(layout.scored_csv, result.scored)
    atomic_write_json(
        layout.metrics_json,
        {
            **result.metrics.to_json(),
            "odometry_source": result.odometry_source,
            "route": str(route.root),
            "method": result.method,
            "label": label,
            **(details or {}),
            "fields": METRIC_FIELDS,
        },
    )
    if plots:
        plot_trajectory(
            layout.trajectory_png,
            result.scored,
            result.semantic_map,
            route.map,
            title,
            result.metrics,
        )
        plot_errors(layout.error_png, result.scored, title, result.metrics)
