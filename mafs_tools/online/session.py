"""One ``mafs run`` session: its sources, segmenter, filter and sinks set up from an
:class:`OnlineJob`, the loop run until the source ends or a signal stops it, and the run
folder written (:func:`run_session`)."""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from localization.config import FilterConfig
from localization.online import CapturedFrame, FixSink, FrameSource, MotionSource, OnlineRun
from localization.types import LocalizeOptions
from mafs_tools.camera import Camera
from mafs_tools.dataset import MapDir, RouteDir
from mafs_tools.dataset.frames import COMPASS_COLUMN
from mafs_tools.dataset.layout import RouteLayout, RunLayout
from mafs_tools.errors import InputError
from mafs_tools.masks import Mask
from mafs_tools.online.sinks import LocalOrigin

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SinkOptions:
    """Where fixes go: MAVLink (``mavlink_out``, with its ids and message), NMEA, JSON lines."""

    mavlink_out: str | None = None
    system_id: int = 1
    component_id: int = 220
    nmea_out: str | None = None
    jsonl: str | None = None
    ground_amsl_m: float | None = None
    """Height of the mapped ground above mean sea level (MAVLink/NMEA altitudes); None:
    the altitude is left out."""
    mavlink_message: str = "gps_input"
    """``gps_input`` or ``vision_position_estimate``."""
    vision_origin: LocalOrigin | None = None
    """The local NED origin of ``vision_position_estimate`` (None: the first valid fix)."""


@dataclass(frozen=True)
class OnlineJob:
    """Everything one ``mafs run`` needs."""

    source: str
    """A route folder (replayed), a video file, an image folder, or a stream URL."""
    config: FilterConfig
    options: LocalizeOptions
    map_dir: Path | None = None
    """None: the route's own ``map/`` (route sources only)."""
    out: Path | None = None
    masks: bool = False
    model: Path | None = None
    telemetry: Path | None = None
    mavlink: str | None = None
    mavlink_clock: str = "host"
    mavlink_horizontal: str = "auto"
    """``auto``, or the one MAVLink message the horizontal step comes from
    (:data:`mafs_tools.online.mavlink.HORIZONTAL_SOURCES`)."""
    camera_json: Path | None = None
    hfov_deg: float | None = None
    speed: float | None = 1.0
    """Replay speed of a route or video; None: every frame, unpaced (no drop)."""
    watch: bool = False
    time_offset_s: float = 0.0
    sinks: SinkOptions = SinkOptions()


@dataclass
class Inputs:
    """The opened inputs of a job."""

    frames: FrameSource
    motion: MotionSource
    camera: Camera
    map_dir: MapDir
    route: RouteDir | None


def _is_route(path: Path) -> bool:
    return path.is_dir() and RouteLayout.at(path).telemetry_csv.is_file()


def _camera(job: OnlineJob, size: tuple[int, int] | None) -> Camera:
    """The camera of a non-route source: ``--camera`` or ``--hfov`` at the frames' size."""
    from mafs_tools.dataset import read_camera_json

    if job.camera_json is not None:
        return read_camera_json(job.camera_json)
    if job.hfov_deg is None or size is None:
        raise InputError(
            f"--source {job.source}: no camera model; give --camera camera.json or --hfov DEG"
        )
    return Camera("mafs run --hfov", size[0], size[1], job.hfov_deg)


def _track_motion(path: Path, time_offset_s: float) -> MotionSource:
    """The track of a video's SRT or flight log (local metres from its first row)."""
    from mafs_tools.geo import local_offsets_m
    from mafs_tools.online.motion import TrackMotion
    from mafs_tools.telemetry.read import read_telemetry

    telemetry = read_telemetry(path)
    east, north = local_offsets_m(
        lon=telemetry.lon, lat=telemetry.lat,
        lon0=float(telemetry.lon[0]), lat0=float(telemetry.lat[0]),
    )  # fmt: skip
    track = TrackMotion()
    for i, t in enumerate(telemetry.time_s):
        track.add_position(float(t) + time_offset_s, float(east[i]), float(north[i]),
                           float(telemetry.alt_m[i]))  # fmt: skip
        if math.isfinite(float(telemetry.yaw_deg[i])):
            track.add_heading(float(t) + time_offset_s, float(telemetry.yaw_deg[i]))
    return track


def _motion(job: OnlineJob, route: RouteDir | None) -> MotionSource:
    from mafs_tools.online.mavlink import MavlinkMotion
    from mafs_tools.online.motion import RecordedOdometry

    if job.mavlink is not None:
        return MavlinkMotion(job.mavlink, clock=job.mavlink_clock,
                             horizontal=job.mavlink_horizontal)  # fmt: skip
    if job.telemetry is not None:
        return _track_motion(job.telemetry, job.time_offset_s)
    if route is not None:
        from localization.odometry import odometry_sequence

        compass = route.frames.extra.get(COMPASS_COLUMN)
        headings = None if compass is None else [float(h) for h in compass]
        return RecordedOdometry(odometry_sequence(route.frames)[0], headings)
    raise InputError(
        f"--source {job.source}: no odometry; give --telemetry (SRT or flight log) or --mavlink"
    )


def open_inputs(job: OnlineJob) -> Inputs:
    """Open the job's frame source, motion source, camera and map (every input is
    checked here, before the filter is built)."""
    from mafs_tools.online.frames import FolderFrames, RouteFrames, StreamFrames, VideoFrames

    path = Path(job.source)
    route = RouteDir.open(path) if _is_route(path) else None
    if route is None and job.masks:
        raise InputError("--masks replays a route's labels/: give a route folder as --source")
    if route is not None:
        frames: Any = RouteFrames(route, job.speed)
        given = job.camera_json is not None or job.hfov_deg is not None
        if route.camera is not None and not given:
            camera = route.camera
        else:
            first = route.read_frame(0)
            camera = _camera(job, (first.shape[1], first.shape[0]))
    elif path.is_file():
        frames = VideoFrames(path, job.speed, job.time_offset_s)
        camera = _camera(job, frames.size)
    elif path.is_dir():
        frames = FolderFrames(path, watch=job.watch)
        camera = _camera(job, frames.size)
    else:
        frames = StreamFrames(job.source)
        camera = _camera(job, frames.size)
    if job.map_dir is not None:
        map_dir = MapDir.open(job.map_dir)
    elif route is not None:
        map_dir = route.map
    else:
        raise InputError("--map is required unless --source is a route folder")
    return Inputs(frames, _motion(job, route), camera, map_dir, route)


def preparer(job: OnlineJob, route: RouteDir | None) -> Callable[[CapturedFrame], Mask]:
    """What the worker thread does to a frame: read its route mask, segment it (its class
    ids, or with ``localize.soft_masks`` its soft mask), or make it grey (RGB methods)."""
    if job.options.method != "swa":
        from localization.measurement.baselines import frame_gray

        return lambda frame: frame_gray(frame.image)
    if job.masks and route is not None:
        return lambda frame: route.read_frame_labels(frame.sequence)
    if job.model is None:
        raise InputError("--method swa needs --model (or --masks for a route replay)")
    from mafs_tools.inference import Segmenter

    segmenter = Segmenter(job.model, device=job.options.device)
    segmenter.probe()
    if job.options.soft_masks:
        return lambda frame: segmenter.soft_segment([frame.image])[0]
    return lambda frame: segmenter.segment([frame.image])[0]


def open_sinks(options: SinkOptions) -> list[FixSink]:
    """Every sink the options ask for, opened."""
    from mafs_tools.online.sinks import JsonLinesSink, MavlinkSink, NmeaSink

    sinks: list[FixSink] = []
    if options.mavlink_out is not None:
        sinks.append(MavlinkSink(options.mavlink_out, options.system_id, options.component_id,
                                 options.ground_amsl_m, message=options.mavlink_message,
                                 origin=options.vision_origin))  # fmt: skip
    if options.nmea_out is not None:
        sinks.append(NmeaSink(options.nmea_out, options.ground_amsl_m))
    if options.jsonl is not None:
        sinks.append(JsonLinesSink(options.jsonl))
    return sinks


def build_localizer(job: OnlineJob, inputs: Inputs) -> Any:
    """The filter on the job's map, with the measurement of its method."""
    from localization.filter import ParticleFilter
    from localization.initial import PriorPose
    from localization.measurement.baselines import gray_measure
    from localization.measurement.swa import validation_confusion
    from localization.online import OnlineLocalizer
    from localization.run import semantic_map_for, swa_measure
    from mafs_tools.modelcard import read_model_card

    options = job.options
    config = job.config.with_likelihood_scale(options.method)
    semantic_map = semantic_map_for(inputs.map_dir, options)
    if options.method == "swa":
        confusion = None  # the model's validation confusion: measured class weights
        if job.model is not None and not job.masks:
            confusion = validation_confusion(read_model_card(job.model).validation)
        measure = swa_measure(semantic_map, inputs.camera, options, confusion)
    else:
        nominal_alt_m = sum(config.altitude.range_m) / 2
        gray = gray_measure(options.method, inputs.map_dir, semantic_map, inputs.camera,
                            options, nominal_alt_m)  # fmt: skip
        measure = cast(Callable[[Mask], Any], gray)  # its preparer gives grey images
    if config.init.method == "semantic":
        raise InputError("--init semantic is for offline runs; use uniform, layered or prior")
    pf = ParticleFilter(config, semantic_map, seed=options.seed)
    prior = None
    if options.prior is not None:
        col, row = semantic_map.georef.lonlat_to_pixel(lon=options.prior.lon, lat=options.prior.lat)
        if not bool(semantic_map.georef.contains_pixel(col, row)):
            raise InputError(f"--prior {options.prior.lat},{options.prior.lon}: off the map")
        prior = PriorPose(col=float(col), row=float(row), alt=options.prior.alt_m,
                          yaw=options.prior.yaw_deg)  # fmt: skip
    pf.initialise(prior=prior)
    return OnlineLocalizer(pf, semantic_map, measure, options.yaw_prior_deg)


def run_session(
    job: OnlineJob, stop: threading.Event, progress: bool = True
) -> tuple[OnlineRun, Inputs, dict[str, float]]:
    """Set the job up, run the loop until the source ends or ``stop`` is set, close
    everything, and write the run folder (when ``job.out`` is set); the run, its inputs
    and its MAVLink links' :func:`link_counts`."""
    from tqdm import tqdm

    from localization.online import run_online

    inputs = open_inputs(job)
    sinks: list[FixSink] = []
    try:
        prepare = preparer(job, inputs.route)
        localizer = build_localizer(job, inputs)
        sinks = open_sinks(job.sinks)
        with tqdm(desc="mafs run", unit="frame", disable=not progress) as bar:

            def shown(fix: Any) -> None:
                bar.update(1)
                bar.set_postfix(fix="yes" if fix.valid else "no", ms=f"{fix.latency_s * 1000:.0f}")

            run = run_online(
                inputs.frames, inputs.motion, prepare, localizer, sinks, stop,
                every_frame=job.speed is None, max_frames=job.options.max_frames, on_fix=shown,
            )  # fmt: skip
    finally:
        for sink in sinks:
            sink.close()
        close = getattr(inputs.motion, "close", None)
        if close is not None:
            close()
    links = link_counts(inputs.motion, sinks)
    if job.out is not None:
        write_run_folder(job.out, run, inputs, localizer.semantic_map, job, links)
    return run, inputs, links


def link_counts(motion: MotionSource, sinks: list[FixSink]) -> dict[str, float]:
    """How often the MAVLink links were lost and reopened, the fixes that could not be sent
    meanwhile, the heartbeats sent, the spells without the autopilot's heartbeat (and
    the longest, seconds), and the ``OPTICAL_FLOW_RAD`` messages used and skipped (only
    for the links the run had)."""
    from mafs_tools.online.mavlink import MavlinkMotion
    from mafs_tools.online.sinks import MavlinkSink

    counts: dict[str, float] = {}
    if isinstance(motion, MavlinkMotion):
        counts |= {"mavlink_in_lost": motion.link.losses,
                   "mavlink_in_reopened": motion.link.reopened,
                   "mavlink_flow_used": motion.flow.used,
                   "mavlink_flow_quality_0": motion.flow.quality_0,
                   "mavlink_flow_unusable": motion.flow.unusable,
                   "mavlink_in_heartbeat_gaps": motion.heartbeat.gaps,
                   "mavlink_in_heartbeat_longest_gap_s": round(motion.heartbeat.longest_gap_s, 1)}  # fmt: skip
    for sink in sinks:
        if isinstance(sink, MavlinkSink):
            counts |= {"mavlink_out_lost": sink.link.losses,
                       "mavlink_out_reopened": sink.link.reopened,
                       "mavlink_out_unsent": sink.unsent,
                       "mavlink_out_heartbeats": sink.heartbeats}  # fmt: skip
    return counts


def summary(run: OnlineRun, links: dict[str, float] | None = None) -> dict[str, Any]:
    """The counters and latency figures of a run (``online.json``), with the MAVLink
    links' :func:`link_counts` when given."""
    c = run.counters
    seen = c.processed + c.dropped
    valid = [f for f in run.fixes if f.valid]
    return {
        "frames_processed": c.processed,
        "frames_dropped": c.dropped,
        "frames_bad": c.bad,
        "drop_rate": c.dropped / seen if seen else 0.0,
        "latency_ms_p50": c.latency_ms(0.5),
        "latency_ms_p95": c.latency_ms(0.95),
        "latency_ms_max": c.latency_ms(1.0),
        "valid_fixes": len(valid),
        "first_valid_fix": valid[0].frame if valid else None,
    } | (links or {})


def write_run_folder(
    out: Path,
    run: OnlineRun,
    inputs: Inputs,
    semantic_map: Any,
    job: OnlineJob,
    links: dict[str, float] | None = None,
) -> None:
    """``trajectory.csv`` (+ GIS tracks), ``online.json``; for a replayed route also its
    scored outputs against the route's telemetry (the frames processed only)."""
    from localization.gis import write_gis
    from localization.metrics import compute_metrics
    from localization.run import write_outputs
    from localization.scored import score
    from localization.trajectory import trajectory_csv
    from localization.types import LocalizeResult
    from mafs_tools.dataset.atomic import atomic_write_json, atomic_write_text, json_safe

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(RunLayout(out).online_json, json_safe(summary(run, links)))
    if inputs.route is None or not run.estimates:
        atomic_write_text(RunLayout(out).trajectory_csv, trajectory_csv(run.estimates))
        write_gis(out, run.estimates, f"mafs run: {job.source}")
        return
    rows = np.array([f.sequence for f in run.fixes])
    scored = score(run.estimates, inputs.route.frames.take(rows))
    result = LocalizeResult(run.estimates, scored, compute_metrics(scored), semantic_map,
                            "online", job.options.method)  # fmt: skip
    write_outputs(out, inputs.route, result, plots=False, label=f"online {job.options.method}")
