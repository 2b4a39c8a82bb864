"""``mafs extract``: a drone video + synchronised telemetry -> georeferenced frames.

Frames are chosen every N seconds, every N metres travelled or every Nth frame; blurred
ones (variance of the Laplacian below a threshold, reported per frame) and near-duplicates
while hovering are skipped. Each kept frame gets the telemetry interpolated at its
presentation timestamp.

Nothing partial looks complete: frames go to ``ROUTE_DIR/route.partial/`` with a state
file of their hashes; ``telemetry.csv`` and friends are written last, then the folder is
renamed to ``route/`` and ``manifest.json`` is written. Re-running the same command after
an interruption keeps the frames already written whose hashes check out.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import shutil
import warnings
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.camera import Camera
from mafs_tools.dataset import FrameTable
from mafs_tools.dataset.atomic import atomic_write_bytes, atomic_write_json, encode_image
from mafs_tools.dataset.frames import COMPASS_COLUMN, SENSOR_YAW_SOURCES, YAW_UNKNOWN
from mafs_tools.dataset.guard import remove_previous_run, remove_stale_temp_files
from mafs_tools.dataset.layout import RouteLayout
from mafs_tools.dataset.plausible import MAX_ALTITUDE_M, altitude_problem, first_jump, jump_message
from mafs_tools.dataset.route import MapDir, write_route_detail
from mafs_tools.errors import ConfigError, FormatError, InputError
from mafs_tools.geo import angle_difference_deg, local_offsets_m
from mafs_tools.photos import PhotoMeta, list_photos, read_photo_meta
from mafs_tools.telemetry.series import Telemetry, interpolate, track_heading
from mafs_tools.video import DecodedFrame, decode, probe

STATE_FILE = ".extract-state.json"
EXTRACT_FILE = "extract.json"
"""Settings and report of the run, in the route folder."""


@dataclass(frozen=True)
class FrameEncoding:
    """How frames are written: ``jpg`` (with GPS EXIF when ``exif``) or ``png``."""

    image_format: str = "jpg"
    quality: int = 92
    exif: bool = True

    def __post_init__(self) -> None:
        if self.image_format not in ("jpg", "png"):
            raise ConfigError(f"image format must be jpg or png, got {self.image_format!r}")


@dataclass(frozen=True)
class ExtractConfig:
    """Frame selection and output settings."""

    every_s: float | None = 1.0
    every_m: float | None = None
    every_n: int | None = None
    blur_threshold: float = 10.0
    """Minimum variance of the Laplacian (on a 640-px-wide gray copy); 0 disables."""
    hover_move_m: float = 0.5
    """A frame closer than this to the last kept one, with the same yaw, is a duplicate."""
    hover_yaw_deg: float = 2.0
    max_frames: int | None = None
    long_side: int | None = None
    image_format: str = "jpg"
    quality: int = 92
    exif: bool = True

    def __post_init__(self) -> None:
        chosen = [v for v in (self.every_s, self.every_m, self.every_n) if v is not None]
        if len(chosen) != 1:
            raise ConfigError(
                "choose exactly one of every N seconds, every N metres, every Nth frame"
            )
        if chosen[0] <= 0:
            raise ConfigError("the selection interval must be positive")
        FrameEncoding(self.image_format, self.quality, self.exif)  # checks the format

    @property
    def encoding(self) -> FrameEncoding:
        return FrameEncoding(self.image_format, self.quality, self.exif)


@dataclass
class ExtractReport:
    decoded: int = 0
    kept: int = 0
    reused: int = 0
    rejected_blur: list[dict[str, float]] = field(default_factory=list)
    skipped_hover: int = 0
    outside_telemetry: int = 0
    yaw_source: str = ""


def _gps_exif(lat: float, lon: float, alt: float) -> object:
    from PIL import ExifTags, Image

    def dms(value: float) -> tuple[float, float, float]:
        value = abs(value)
        degrees = math.floor(value)
        minutes = math.floor((value - degrees) * 60)
        return (float(degrees), float(minutes), round((value - degrees - minutes / 60) * 3600, 4))

    exif = Image.Exif()
    gps = exif.get_ifd(ExifTags.IFD.GPSInfo)
    gps[ExifTags.GPS.GPSLatitudeRef] = "N" if lat >= 0 else "S"
    gps[ExifTags.GPS.GPSLatitude] = dms(lat)
    gps[ExifTags.GPS.GPSLongitudeRef] = "E" if lon >= 0 else "W"
    gps[ExifTags.GPS.GPSLongitude] = dms(lon)
    if math.isfinite(alt):
        gps[ExifTags.GPS.GPSAltitudeRef] = 0 if alt >= 0 else 1
        gps[ExifTags.GPS.GPSAltitude] = round(abs(alt), 2)
    return exif


def _encode(
    path: Path, rgb: NDArray[np.uint8], config: FrameEncoding, lat: float, lon: float, alt: float
) -> bytes:
    if config.image_format == "jpg" and config.exif:
        from PIL import Image

        buffer = io.BytesIO()
        Image.fromarray(rgb).save(
            buffer, "JPEG", quality=config.quality, exif=_gps_exif(lat, lon, alt)
        )
        return buffer.getvalue()
    return encode_image(path, rgb, config.quality)


def _write_frame(
    path: Path, rgb: NDArray[np.uint8], config: FrameEncoding, lat: float, lon: float, alt: float
) -> str:
    """Encode and atomically write one frame; returns its sha256."""
    data = _encode(path, rgb, config, lat, lon, alt)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def frame_sharpness(frame: DecodedFrame) -> float:
    """:func:`sharpness` of a small grayscale copy of ``frame``."""
    return sharpness(frame.gray_small())


def sharpness(gray: NDArray[np.uint8]) -> float:
    """Variance of the Laplacian: low for blurred frames."""
    import cv2

    return float(cv2.Laplacian(gray, cv2.CV_64F).var())


def _camera_yaw(telemetry: Telemetry) -> tuple[Telemetry, str, NDArray[np.bool_] | None]:
    """Telemetry whose ``yaw_deg`` is the camera heading, where it came from, and (track
    headings only) which records had a defined heading."""
    if np.isfinite(telemetry.gimbal_yaw_deg).any():
        return replace(telemetry, yaw_deg=telemetry.camera_yaw_deg), "gimbal", None
    if np.isfinite(telemetry.yaw_deg).any():
        return telemetry, "drone", None
    heading, defined = track_heading(telemetry)
    if not np.isfinite(heading).any():
        warnings.warn(
            f"{telemetry.source}: no yaw and the drone hardly moves, so the heading is unknown: "
            "frames get an empty yaw_deg and yaw_source=unknown (localisation starts with "
            "every heading possible; pass a flight log with --yaw-from to record it)",
            stacklevel=3,
        )
        return replace(telemetry, yaw_deg=np.full(len(telemetry.time_s), np.nan)), YAW_UNKNOWN, None
    return replace(telemetry, yaw_deg=heading), "track", defined


def check_heights(telemetry: Telemetry, name: str) -> None:
    """Refuse telemetry without a usable height above ground, before any frame is decoded.

    A route's ``alt_m`` must be a finite height above the ground (``mafs check``'s rule);
    the SRT's ``rel_alt`` and a flight log's height above take-off stand in for it. No
    value is derived when it is missing or not above the take-off point: the footprint of
    a frame would be wrong, so the extraction is refused with what to pass instead.
    """
    alt = np.asarray(telemetry.alt_m, dtype=np.float64)
    if not np.isfinite(alt).any():
        raise InputError(
            f"{name}: no height column: the frames' height above ground is unknown; for a "
            "flight log pass --columns alt_m=COLUMN (metres) or alt_ft=COLUMN (feet)"
        )
    bad = np.flatnonzero(~np.isfinite(alt) | (alt <= 0))
    if len(bad):
        i = int(bad[0])
        raise InputError(
            f"{name}: height {alt[i]:.1f} m above take-off at t={telemetry.time_s[i]:.2f} s "
            f"({len(bad)} of {len(alt)} records not above the take-off point); mafs needs the "
            "height above ground: use --telemetry with a flight log that has it"
        )


def check_plausible(telemetry: Telemetry, name: str) -> None:
    """Refuse telemetry no UAV can have recorded, before any frame is decoded: a height
    above :data:`~mafs_tools.dataset.plausible.MAX_ALTITUDE_M`, or a record reached from
    the previous one faster than :data:`~mafs_tools.dataset.plausible.MAX_SPEED_MPS` (a
    position glitch would put frames thousands of kilometres off)."""
    alt = np.asarray(telemetry.alt_m, dtype=np.float64)
    high = np.flatnonzero(alt > MAX_ALTITUDE_M)
    if len(high):
        i = int(high[0])
        raise InputError(
            f"{name}: height at t={telemetry.time_s[i]:.2f} s {altitude_problem(float(alt[i]))} "
            f"({len(high)} of {len(alt)} records); the telemetry is damaged"
        )
    jump = first_jump(telemetry.time_s, telemetry.lat, telemetry.lon)
    if jump is not None:
        i, metres, seconds = jump
        raise InputError(
            f"{name}: the record at t={telemetry.time_s[i]:.2f} s "
            f"{jump_message(metres, seconds)} from the previous record; remove or fix it"
        )


def check_overlap(telemetry: Telemetry, duration_s: float, name: str) -> None:
    t0, t1 = float(telemetry.time_s[0]), float(telemetry.time_s[-1])
    if duration_s > 0 and (t1 < 0 or t0 > duration_s):
        raise InputError(
            f"{name}: telemetry covers {t0:.1f}..{t1:.1f} s, the video 0..{duration_s:.1f} s: "
            "they do not overlap (wrong file, or pass --time-offset)"
        )


@dataclass(frozen=True)
class SelectedFrame:
    """One kept frame and the telemetry interpolated at its timestamp (degrees, metres)."""

    video_frame: int
    time_s: float
    lat: float
    lon: float
    alt_m: float
    yaw_deg: float
    gimbal_yaw_deg: float
    laplacian_var: float
    """Variance of the Laplacian; NaN when the blur check is disabled."""
    yaw_source: str

    def name(self, image_format: str) -> str:
        return f"{self.video_frame:06d}.{image_format}"


class FrameSelector:
    """Which decoded frames to keep: pure, no I/O.

    Offer frames in decoding order with :meth:`offer`; it returns the frame's
    :class:`SelectedFrame` when it is kept and counts why the others are not in ``report``.
    """

    def __init__(self, telemetry: Telemetry, config: ExtractConfig, report: ExtractReport) -> None:
        self.config = config
        self.report = report
        self.telemetry, report.yaw_source, self._heading_defined = _camera_yaw(telemetry)
        t = self.telemetry
        self._origin = (float(t.lon[0]), float(t.lat[0]))
        east, north = local_offsets_m(
            lon=t.lon, lat=t.lat, lon0=self._origin[0], lat0=self._origin[1]
        )
        self._travelled = np.concatenate(
            [[0.0], np.cumsum(np.hypot(np.diff(east), np.diff(north)))]
        )
        self._span = (float(t.time_s[0]), float(t.time_s[-1]))
        self._step = float(
            next(v for v in (config.every_s, config.every_m, config.every_n) if v is not None)
        )
        self._next_slot: float | None = None
        self._last_kept: tuple[float, float, float] | None = None  # east, north, yaw

    def _slot_key(self, index: int, time_s: float) -> float:
        """Where the frame lies in the quantity slots are spaced in (s, m or frames)."""
        if self.config.every_s is not None:
            return time_s
        if self.config.every_m is not None:
            return float(np.interp(time_s, self.telemetry.time_s, self._travelled))
        return float(index)

    def _next_slot_after(self, slot: float, key: float) -> float:
        return slot + self._step * max(1, math.floor((key - slot) / self._step) + 1)

    def _yaw_source(self, time_s: float) -> str:
        if self._heading_defined is None:
            return self.report.yaw_source
        defined = np.interp(time_s, self.telemetry.time_s, self._heading_defined.astype(float))
        return "track" if bool(defined > 0.5) else "track-held"

    def _is_hover_duplicate(self, east: float, north: float, yaw: float) -> bool:
        if self._last_kept is None or self.config.every_m is not None:
            return False
        moved = math.hypot(east - self._last_kept[0], north - self._last_kept[1])
        turned = abs(float(angle_difference_deg(yaw, self._last_kept[2])))
        turned = turned if math.isfinite(turned) else 0.0  # unknown heading: no turn seen
        return moved < self.config.hover_move_m and turned < self.config.hover_yaw_deg

    def offer(
        self, index: int, time_s: float, sharpness_of: Callable[[], float]
    ) -> SelectedFrame | None:
        """The frame ``index`` decoded at ``time_s`` if it is kept, else None.
        ``sharpness_of`` is called only when the blur check needs the frame's sharpness."""
        config, report = self.config, self.report
        if not (self._span[0] <= time_s <= self._span[1]):
            report.outside_telemetry += 1
            return None
        key, step = self._slot_key(index, time_s), self._step
        slot = self._next_slot
        if slot is None:
            slot = math.ceil((key - 1e-9) / step) * step if config.every_n is None else 0.0
            self._next_slot = slot
        if key + 1e-9 < slot:
            return None
        sample = interpolate(self.telemetry, [time_s])
        e, n = local_offsets_m(
            lon=sample.lon, lat=sample.lat, lon0=self._origin[0], lat0=self._origin[1]
        )
        east, north, yaw = float(e[0]), float(n[0]), float(sample.yaw_deg[0])
        if self._is_hover_duplicate(east, north, yaw):
            report.skipped_hover += 1
            self._next_slot = self._next_slot_after(slot, key)
            return None
        blur = sharpness_of() if config.blur_threshold > 0 else float("nan")
        if config.blur_threshold > 0 and blur < config.blur_threshold:
            report.rejected_blur.append(
                {"video_frame": index, "time_s": round(time_s, 4), "laplacian_var": round(blur, 2)}
            )
            return None  # try the next frame for this slot
        self._next_slot = self._next_slot_after(slot, key)
        self._last_kept = (east, north, yaw)
        report.kept += 1
        return SelectedFrame(
            video_frame=index,
            time_s=time_s,
            lat=float(sample.lat[0]),
            lon=float(sample.lon[0]),
            alt_m=float(sample.alt_m[0]),
            yaw_deg=yaw,
            gimbal_yaw_deg=float(sample.gimbal_yaw_deg[0]),
            laplacian_var=blur,
            yaw_source=self._yaw_source(time_s),
        )


class ResumableFrameWriter:
    """Writes frames into a staging folder in a worker thread, resumably.

    Use it as a context manager: the thread pool lives inside the ``with``, and leaving it
    (normally or by an exception) waits for the frames in flight and saves the state file
    of their hashes. A later writer with the same ``settings`` reuses every frame whose
    hash checks out; different settings start the staging folder afresh.
    """

    MAX_IN_FLIGHT = 3
    """Frames queued for encoding at most, so memory stays bounded."""

    def __init__(self, staging: Path, settings: dict[str, Any], encoding: FrameEncoding) -> None:
        self.staging = staging
        self.settings = settings
        self.encoding = encoding
        self.state_path = staging / STATE_FILE
        self.written: dict[str, str] = self._resume()
        self._pool: ThreadPoolExecutor | None = None
        self._pending: list[tuple[str, Future[str]]] = []

    def _resume(self) -> dict[str, str]:
        self.staging.mkdir(parents=True, exist_ok=True)
        if not self.state_path.is_file():
            return {}
        state = json.loads(self.state_path.read_text(encoding="utf-8"))
        if state.get("settings") == self.settings:
            return dict(state.get("frames", {}))
        shutil.rmtree(self.staging)
        self.staging.mkdir(parents=True)
        return {}

    def __enter__(self) -> ResumableFrameWriter:
        self._pool = ThreadPoolExecutor(max_workers=1)
        return self

    def __exit__(self, *exc_info: object) -> None:
        try:
            while self._pending:
                self._finish(self._pending.pop(0))
        finally:
            if self._pool is not None:
                self._pool.shutdown()
                self._pool = None
            self.save_state()

    def save_state(self) -> None:
        atomic_write_json(self.state_path, {"settings": self.settings, "frames": self.written})

    def _finish(self, job: tuple[str, Future[str]]) -> None:
        self.written[job[0]] = job[1].result()
        if len(self.written) % 10 == 0:
            self.save_state()

    def is_written(self, name: str) -> bool:
        """True when ``name`` was written by an earlier run and its hash checks out."""
        path = self.staging / name
        return (
            name in self.written
            and path.is_file()
            and hashlib.sha256(path.read_bytes()).hexdigest() == self.written[name]
        )

    def write(
        self, name: str, rgb: NDArray[np.uint8], lat: float, lon: float, alt_m: float
    ) -> None:
        """Queue ``rgb`` (H, W, 3) uint8 for encoding and writing as the frame ``name``,
        taken at ``lat``/``lon`` (degrees) and ``alt_m`` (the GPS EXIF of a JPEG)."""
        if self._pool is None:
            raise RuntimeError("ResumableFrameWriter.write outside its with statement")
        while len(self._pending) >= self.MAX_IN_FLIGHT:
            self._finish(self._pending.pop(0))
        args = (self.staging / name, rgb, self.encoding, lat, lon, alt_m)
        self._pending.append((name, self._pool.submit(_write_frame, *args)))

    def remove_unlisted(self, keep: Iterable[str]) -> None:
        """Delete frames of earlier runs that this run did not keep."""
        for name in set(self.written) - set(keep):
            (self.staging / name).unlink(missing_ok=True)

    def close(self) -> None:
        """The staging folder is about to be published: drop the state file."""
        self.state_path.unlink(missing_ok=True)


def compass_readings(
    yaw_deg: Sequence[float] | NDArray[np.float64], sources: Sequence[str]
) -> NDArray[np.float64]:
    """(N,) the heading the aircraft reported at each frame (the ``compass_yaw_deg``
    column: ``mafs localize``'s yaw prior), degrees: the yaw where it came from the
    aircraft's own reading (a ``yaw_source`` of
    :data:`~mafs_tools.dataset.frames.SENSOR_YAW_SOURCES`), NaN where it is a course over
    the ground or unknown (a course is no compass)."""
    yaw = np.asarray(yaw_deg, dtype=np.float64)
    sensor = np.array([source in SENSOR_YAW_SOURCES for source in sources], dtype=bool)
    return np.where(sensor, yaw, np.nan)


def selected_frame_table(selected: Sequence[SelectedFrame], image_format: str) -> FrameTable:
    """The ``telemetry.csv`` table of the kept frames, with the reported heading as
    ``compass_yaw_deg`` (:func:`compass_readings`)."""
    yaw = [s.yaw_deg for s in selected]
    sources = [s.yaw_source for s in selected]
    return FrameTable.build(
        frame=[s.name(image_format) for s in selected],
        time_s=[s.time_s for s in selected],
        lat=[s.lat for s in selected],
        lon=[s.lon for s in selected],
        alt_m=[s.alt_m for s in selected],
        yaw_deg=yaw,
        extra={
            "gimbal_yaw_deg": [s.gimbal_yaw_deg for s in selected],
            "video_frame": [float(s.video_frame) for s in selected],
            "laplacian_var": [s.laplacian_var for s in selected],
            "yaw_source": sources,
            COMPASS_COLUMN: compass_readings(yaw, sources),
        },
    )


def prepare_output(out: Path, force: bool) -> RouteLayout:
    """The staging layout in ``out``, after removing a finished ``route/`` (with ``force``)."""
    final = RouteLayout.at(out)
    staging = RouteLayout.at(out, staging=True)
    for folder in (final.route_dir, staging.route_dir):
        if folder.is_symlink():  # never write or delete through a link someone else made
            raise InputError(f"{folder}: is a symbolic link; extract writes real folders only")
    if final.route_dir.exists():
        if not force:
            raise InputError(f"{final.route_dir}: exists; pass --force to replace it")
        remove_previous_run(out, scratch=(staging.route_dir.name,))
    staging.route_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_temp_files(out)
    return staging


@dataclass(frozen=True)
class VideoInputs:
    """What :func:`extract_video` reads: a video and its telemetry, and the camera.

    ``telemetry``: a DJI ``.SRT`` or a flight-log ``.csv`` (None: the SRT beside the
    video); ``yaw_from``: a flight log whose yaw fills an SRT without one; ``columns``: the
    column mapping of a generic flight-log CSV; ``time_offset_s``: the telemetry clock at
    the video's first frame (seconds); ``camera``: a preset name whose field of view
    (``hfov_deg``, degrees, overrides it) goes with the video's own frame size."""

    video: Path
    telemetry: Path | None = None
    yaw_from: Path | None = None
    columns: Mapping[str, str] | None = None
    time_offset_s: float | None = None
    allow_truncated: bool = False
    camera: str = "mavic3e-wide"
    hfov_deg: float | None = None

    @property
    def telemetry_path(self) -> Path:
        """``telemetry``, else the SRT beside the video (an :class:`InputError` if none)."""
        from mafs_tools.telemetry.srt import find_srt

        source = self.telemetry or find_srt(self.video)
        if source is None:
            raise InputError(
                f"{self.video}: no telemetry: no .SRT with the same name beside it; "
                "pass --telemetry FILE"
            )
        return source


def read_video_telemetry(inputs: VideoInputs) -> Telemetry:
    """The telemetry of ``inputs`` (a truncated SRT refused unless ``allow_truncated``),
    with the yaw of ``yaw_from`` merged in."""
    from mafs_tools.telemetry.read import read_telemetry
    from mafs_tools.telemetry.series import merge_yaw

    source = inputs.telemetry_path
    series = read_telemetry(source, inputs.columns, inputs.time_offset_s)
    if series.truncated and not inputs.allow_truncated:
        raise InputError(
            f"{source}: truncated (the last record is incomplete); pass --allow-truncated "
            "to use the complete records"
        )
    if inputs.yaw_from is not None:
        yaw = read_telemetry(inputs.yaw_from, inputs.columns, inputs.time_offset_s)
        series = merge_yaw(series, yaw)
    return series


def extract_video(
    inputs: VideoInputs,
    out: Path,
    config: ExtractConfig,
    map_dir: Path | None = None,
    force: bool = False,
    progress: bool = True,
) -> tuple[Path, ExtractReport]:
    """Extract the video of ``inputs`` into the route directory ``out`` (``map_dir``:
    a map linked beside it; ``force``: replace an earlier extraction): the telemetry is
    read and checked against the video (probed once), the camera gets the video's frame
    size, then the frames are selected, written and published. Returns the route
    directory and what happened."""
    from mafs_tools.camera import camera_preset

    telemetry = read_video_telemetry(inputs)
    name = str(inputs.telemetry_path)
    info = probe(inputs.video)
    check_overlap(telemetry, info.duration_s, name)
    check_heights(telemetry, name)
    check_plausible(telemetry, name)
    preset = camera_preset(inputs.camera)
    camera = replace(
        preset, width=info.width, height=info.height, hfov_deg=inputs.hfov_deg or preset.hfov_deg
    )
    source_map = MapDir.open(map_dir) if map_dir is not None else None
    layout = prepare_output(out, force)
    settings = {
        "video": str(inputs.video.resolve()),
        "telemetry": name,
        "config": asdict(config),
        "camera": asdict(camera),
    }
    report = ExtractReport()
    writer, selected = _write_selected(
        inputs.video, info.frames, layout, settings, config, telemetry, report, progress
    )
    if report.outside_telemetry:
        warnings.warn(
            f"{name}: {report.outside_telemetry} of {report.decoded} video frames lie outside "
            "the telemetry's time span and were dropped (never extrapolated)",
            stacklevel=2,
        )
    if not selected:
        raise InputError(
            f"{inputs.video}: no frame selected (all outside the telemetry, or blurred)"
        )
    table = selected_frame_table(selected, config.image_format)
    record = {**settings, "report": asdict(report), "telemetry_source": telemetry.source}
    publish_route(layout, writer, table, camera, record, source_map, name)
    return out, report


def _write_selected(
    video: Path,
    frames: int | None,
    layout: RouteLayout,
    settings: dict[str, Any],
    config: ExtractConfig,
    telemetry: Telemetry,
    report: ExtractReport,
    progress: bool,
) -> tuple[ResumableFrameWriter, list[SelectedFrame]]:
    """Decode ``video`` (``frames`` of them, for the bar), keep what the selector picks
    and write each kept frame once (a resumed run reuses what is there)."""
    from tqdm import tqdm

    selector = FrameSelector(telemetry, config, report)
    selected: list[SelectedFrame] = []
    bar = tqdm(total=frames or None, desc="extract", unit="frame", disable=not progress)
    with ResumableFrameWriter(layout.route_dir, settings, config.encoding) as writer:
        for frame in decode(video):
            bar.update()
            report.decoded += 1
            kept = selector.offer(frame.index, frame.time_s, partial(frame_sharpness, frame))
            if kept is None:
                continue
            selected.append(kept)
            name = kept.name(config.image_format)
            if writer.is_written(name):
                report.reused += 1
            else:
                writer.write(name, frame.rgb(config.long_side), kept.lat, kept.lon, kept.alt_m)
            if config.max_frames is not None and report.kept >= config.max_frames:
                break
        bar.close()
    return writer, selected


def publish_route(
    layout: RouteLayout,
    writer: ResumableFrameWriter,
    table: FrameTable,
    camera: Camera,
    record: dict[str, Any],
    source_map: MapDir | None,
    source_name: str,
) -> None:
    """Finish a staged extraction: refuse a table ``mafs check`` would reject (naming
    ``source_name``), drop frames of earlier runs not in ``table``, write the tables and
    ``extract.json`` (``record``), link the map, rename ``route.partial/`` to ``route/``
    and write the manifest (last)."""
    issues = table.validation_issues()
    if issues:
        raise InputError(
            f"{source_name}: the route would not pass mafs check (telemetry.csv line "
            f"{issues[0].line}: {issues[0].message}); nothing was finished"
        )
    writer.remove_unlisted(table.frame)
    layout.write_tables(table, camera)
    atomic_write_json(layout.route_dir / EXTRACT_FILE, record)
    writer.close()
    if source_map is not None:
        layout.link_map_files(source_map.path)
    layout.publish(write_route_detail if source_map is not None else None)


# ----------------------------------------------------------------------------- photo surveys


@dataclass(frozen=True)
class PhotoConfig:
    """Settings of a photo-survey extraction (metres, degrees).

    Height above ground of each photo: ``altitude_m`` when given (every photo), else the
    DJI XMP ``RelativeAltitude``, else the EXIF GPS altitude minus ``ground_alt_m``.
    ``hfov_deg``/``camera_model``: the camera, instead of what the EXIF says.
    """

    ground_alt_m: float | None = None
    altitude_m: float | None = None
    max_tilt_deg: float = 10.0
    """Photos whose gimbal points further than this off nadir are skipped."""
    hfov_deg: float | None = None
    camera_model: str | None = None
    long_side: int | None = None
    encoding: FrameEncoding = field(default_factory=FrameEncoding)

    def __post_init__(self) -> None:
        if self.ground_alt_m is not None and self.altitude_m is not None:
            raise ConfigError("give --ground-alt or --altitude, not both")
        if self.altitude_m is not None and not self.altitude_m > 0:
            raise ConfigError(f"the altitude must be above the ground, got {self.altitude_m}")
        if not self.max_tilt_deg >= 0:
            raise ConfigError(f"the maximum tilt must be 0 or more, got {self.max_tilt_deg}")


@dataclass
class PhotoReport:
    """What a photo extraction did: counts, and the photos left out with why."""

    photos: int = 0
    kept: int = 0
    reused: int = 0
    no_gps: list[str] = field(default_factory=list)
    tilted: list[dict[str, float | str]] = field(default_factory=list)
    yaw_sources: dict[str, int] = field(default_factory=dict)
    height_sources: dict[str, int] = field(default_factory=dict)
    order: str = "capture time"
    """``capture time`` (EXIF DateTimeOriginal) or ``file name`` (a photo without one)."""
    tied_times: int = 0
    """Photos sharing a capture time with the previous one, placed 1 ms after it."""


def _ordered_photos(metas: list[PhotoMeta], report: PhotoReport) -> list[PhotoMeta]:
    """By capture time (then name) when every photo has one, else by file name."""
    if all(m.taken is not None for m in metas):
        return sorted(metas, key=lambda m: (m.taken, m.path.name))
    report.order = "file name"
    return sorted(metas, key=lambda m: m.path.name)


def _capture_seconds(metas: list[PhotoMeta], report: PhotoReport) -> NDArray[np.float64]:
    """(N,) seconds since the first photo, strictly increasing: ties 1 ms apart; photos
    counted one second apart when ordered by name."""
    epoch = datetime(1970, 1, 1)
    stamps = [(m.taken - epoch).total_seconds() for m in metas if m.taken is not None]
    if report.order == "file name" or len(stamps) != len(metas):
        return np.arange(len(metas), dtype=np.float64)
    seconds = np.asarray(stamps, dtype=np.float64) - stamps[0]
    for i in range(1, len(seconds)):
        if seconds[i] <= seconds[i - 1]:
            seconds[i] = seconds[i - 1] + 0.001
            report.tied_times += 1
    return seconds


def _photo_height(meta: PhotoMeta, config: PhotoConfig) -> tuple[float, str]:
    """Height above ground (m) of one photo and its source; an :class:`InputError` saying
    which option to give when the photo does not say."""
    if config.altitude_m is not None:
        return config.altitude_m, "--altitude"
    if math.isfinite(meta.relative_alt_m):
        return meta.relative_alt_m, "xmp RelativeAltitude"
    if config.ground_alt_m is not None and math.isfinite(meta.gps_alt_m):
        return meta.gps_alt_m - config.ground_alt_m, "gps altitude - --ground-alt"
    if math.isfinite(meta.gps_alt_m):
        raise InputError(
            f"{meta.path}: no height above ground (no DJI XMP RelativeAltitude); pass "
            f"--ground-alt M (the ground's altitude above sea level: the EXIF GPS altitude is "
            f"{meta.gps_alt_m:.1f} m) or --altitude M (the flight height)"
        )
    raise InputError(
        f"{meta.path}: no height above ground (no DJI XMP RelativeAltitude, no EXIF GPS "
        "altitude); pass --altitude M (the flight height above the ground)"
    )


def course_between(
    lat: NDArray[np.float64], lon: NDArray[np.float64], min_step_m: float = 1.0
) -> NDArray[np.float64]:
    """(N,) course (deg clockwise from north) through each of N positions, from the
    previous one to the next (the first and last: to and from their neighbour); NaN
    where they are less than ``min_step_m`` apart."""
    if len(lat) < 2:
        return np.full(len(lat), np.nan)
    east, north = local_offsets_m(lon=lon, lat=lat, lon0=float(lon[0]), lat0=float(lat[0]))
    after = np.concatenate([east[1:], east[-1:]]), np.concatenate([north[1:], north[-1:]])
    before = np.concatenate([east[:1], east[:-1]]), np.concatenate([north[:1], north[:-1]])
    de, dn = after[0] - before[0], after[1] - before[1]
    course = np.degrees(np.arctan2(de, dn)) % 360.0
    return np.where(np.hypot(de, dn) >= min_step_m, course, np.nan)


def _photo_camera(metas: list[PhotoMeta], config: PhotoConfig) -> Camera:
    """One camera for every photo: the override, else the EXIF field of view, which must
    agree across the photos; frames share the first photo's upright size (resized)."""
    first = metas[0]
    width, height = first.width, first.height
    for meta in metas:
        if abs(meta.height / meta.width - height / width) > 0.01:
            raise InputError(
                f"{meta.path}: {meta.width}x{meta.height} px, the first photo "
                f"{first.path.name} {width}x{height}: one route needs one image shape"
            )
    if config.long_side is not None:
        scale = config.long_side / max(width, height)
        width, height = max(1, round(width * scale)), max(1, round(height * scale))
    if config.hfov_deg is not None:
        return Camera(config.camera_model or first.model or "photo", width, height, config.hfov_deg)
    for meta in metas:
        if meta.hfov_deg is None:
            raise InputError(
                f"{meta.path}: no field of view in its EXIF (no 35-mm equivalent focal "
                f"length, no sensor size, camera {meta.model or 'unnamed'} not in the table): "
                "pass --hfov DEG or --camera NAME"
            )
        if first.hfov_deg is not None and abs(meta.hfov_deg - first.hfov_deg) > 0.5:
            raise InputError(
                f"{meta.path}: field of view {meta.hfov_deg:.1f} deg, {first.path.name} "
                f"{first.hfov_deg:.1f} deg (a zoom?): pass --hfov DEG for the whole route"
            )
    hfov = float(np.median([m.hfov_deg for m in metas if m.hfov_deg is not None]))
    return Camera(first.model or "photo", width, height, round(hfov, 3))


def _photo_rgb(path: Path, size: tuple[int, int]) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 pixels of a photo, EXIF orientation applied, resized to ``size``
    (width, height) when it differs."""
    from PIL import Image, ImageOps, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            upright = ImageOps.exif_transpose(image).convert("RGB")
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise FormatError(f"{path}: cannot decode the photo ({exc})") from None
    if upright.size != size:
        upright = upright.resize(size, Image.Resampling.LANCZOS)
    return np.asarray(upright, dtype=np.uint8)


def select_photos(
    metas: list[PhotoMeta], config: PhotoConfig, report: PhotoReport
) -> list[PhotoMeta]:
    """The photos a route keeps, in capture order: those with a GPS position and a
    gimbal within ``max_tilt_deg`` of nadir (or no gimbal angles); the others are listed
    in ``report``."""
    kept: list[PhotoMeta] = []
    for meta in _ordered_photos(metas, report):
        if not meta.has_position:
            report.no_gps.append(meta.path.name)
        elif math.isfinite(meta.tilt_deg) and meta.tilt_deg > config.max_tilt_deg:
            report.tilted.append({"photo": meta.path.name, "tilt_deg": round(meta.tilt_deg, 2)})
        else:
            kept.append(meta)
    return kept


def photo_frame_table(
    kept: list[PhotoMeta], config: PhotoConfig, report: PhotoReport
) -> FrameTable:
    """The ``telemetry.csv`` table of the kept photos (frame = the photo's stem with the
    output format's suffix); a photo without a heading gets the course between its
    neighbours (``yaw_source`` ``track``), else none (``unknown``); the headings the
    images carry are its ``compass_yaw_deg`` (:func:`compass_readings`)."""
    heights = [_photo_height(meta, config) for meta in kept]
    lat = np.array([m.lat for m in kept])
    lon = np.array([m.lon for m in kept])
    yaw = np.array([m.yaw_deg for m in kept])
    sources = np.array([m.yaw_source for m in kept], dtype=object)
    course = course_between(lat, lon)
    use_course = (sources == YAW_UNKNOWN) & np.isfinite(course)
    yaw[use_course] = course[use_course]
    sources[use_course] = "track"
    report.yaw_sources = dict(Counter(str(source) for source in sources))
    report.height_sources = dict(Counter(source for _, source in heights))
    return FrameTable.build(
        frame=[f"{m.path.stem}.{config.encoding.image_format}" for m in kept],
        time_s=_capture_seconds(kept, report),
        lat=lat,
        lon=lon,
        alt_m=[h[0] for h in heights],
        yaw_deg=yaw,
        extra={
            "gps_alt_m": [m.gps_alt_m for m in kept],
            "gimbal_pitch_deg": [m.pitch_deg for m in kept],
            "yaw_source": sources,
            COMPASS_COLUMN: compass_readings(yaw, list(sources)),
        },
    )


def _unique_frames(table: FrameTable, kept: list[PhotoMeta]) -> None:
    seen: dict[str, Path] = {}
    for name, meta in zip(table.frame, kept, strict=True):
        if name.lower() in seen:
            raise InputError(
                f"{meta.path}: same name as {seen[name.lower()].name} once written as "
                f"{name}: rename one of them"
            )
        seen[name.lower()] = meta.path


def extract_photos(
    folder: Path,
    out: Path,
    config: PhotoConfig,
    map_dir: Path | None = None,
    force: bool = False,
    progress: bool = True,
) -> tuple[Path, PhotoReport]:
    """A route in ``out`` from the geotagged photos directly in ``folder``: frames (the
    photos upright, resized to one size), ``telemetry.csv`` from their EXIF/XMP, the
    camera. Staged, resumable and published last, like :func:`extract`; returns the
    route directory and what happened."""
    from tqdm import tqdm

    photos = list_photos(folder)
    if not photos:
        raise InputError(f"{folder}: no photos (.jpg, .jpeg, .tif, .tiff) in the folder")
    metas = [read_photo_meta(p) for p in tqdm(photos, desc="read EXIF", disable=not progress)]
    report = PhotoReport(photos=len(metas))
    kept = select_photos(metas, config, report)
    if not kept:
        raise InputError(
            f"{folder}: no usable photo ({len(report.no_gps)} without GPS, "
            f"{len(report.tilted)} more than {config.max_tilt_deg} deg off nadir)"
        )
    table = photo_frame_table(kept, config, report)
    _unique_frames(table, kept)
    camera = _photo_camera(kept, config)
    source_map = MapDir.open(map_dir) if map_dir is not None else None
    layout = prepare_output(out, force)
    settings = {
        "photos": str(folder.resolve()),
        "files": [[p.name, p.stat().st_size] for p in photos],
        "config": asdict(config),
        "camera": asdict(camera),
    }
    with ResumableFrameWriter(layout.route_dir, settings, config.encoding) as writer:
        for i, meta in enumerate(tqdm(kept, desc="extract", unit="photo", disable=not progress)):
            name = table.frame[i]
            report.kept += 1
            if writer.is_written(name):
                report.reused += 1
                continue
            rgb = _photo_rgb(meta.path, (camera.width, camera.height))
            writer.write(name, rgb, meta.lat, meta.lon, meta.gps_alt_m)
    record = {**settings, "report": asdict(report)}
    publish_route(layout, writer, table, camera, record, source_map, str(folder))
    return out, report
