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
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mafs_tools.camera import Camera
from mafs_tools.dataset import FrameTable, write_gps_txt, write_telemetry_csv
from mafs_tools.dataset.atomic import (
    atomic_write_bytes,
    atomic_write_json,
    encode_image,
    link_or_copy,
)
from mafs_tools.dataset.camera_json import write_camera_json
from mafs_tools.dataset.frames import YAW_UNKNOWN
from mafs_tools.dataset.guard import remove_previous_run, remove_stale_temp_files
from mafs_tools.dataset.manifest import write_manifest
from mafs_tools.dataset.route import MapDir, write_route_detail
from mafs_tools.errors import ConfigError, InputError
from mafs_tools.geo import angle_difference_deg, local_offsets_m
from mafs_tools.telemetry.series import Telemetry, interpolate, track_heading
from mafs_tools.video import decode, probe

STATE_FILE = ".extract-state.json"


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
        if self.image_format not in ("jpg", "png"):
            raise ConfigError(f"image format must be jpg or png, got {self.image_format!r}")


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
    path: Path, rgb: NDArray[np.uint8], config: ExtractConfig, lat: float, lon: float, alt: float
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
    path: Path, rgb: NDArray[np.uint8], config: ExtractConfig, lat: float, lon: float, alt: float
) -> str:
    """Encode and atomically write one frame; returns its sha256."""
    data = _encode(path, rgb, config, lat, lon, alt)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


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


def check_overlap(telemetry: Telemetry, duration_s: float, name: str) -> None:
    t0, t1 = float(telemetry.time_s[0]), float(telemetry.time_s[-1])
    if duration_s > 0 and (t1 < 0 or t0 > duration_s):
        raise InputError(
            f"{name}: telemetry covers {t0:.1f}..{t1:.1f} s, the video 0..{duration_s:.1f} s: "
            "they do not overlap (wrong file, or pass --time-offset)"
        )


def extract(
    video: Path,
    telemetry: Telemetry,
    telemetry_name: str,
    out: Path,
    camera: Camera,
    config: ExtractConfig,
    map_dir: Path | None = None,
    force: bool = False,
    progress: bool = True,
) -> tuple[Path, ExtractReport]:
    """Extract a route into ``out``; returns the route directory and what happened."""
    from tqdm import tqdm

    info = probe(video)
    check_overlap(telemetry, info.duration_s, telemetry_name)
    check_heights(telemetry, telemetry_name)
    source_map = MapDir.open(map_dir) if map_dir is not None else None
    final = out / "route"
    if final.exists():
        if not force:
            raise InputError(f"{final}: exists; pass --force to replace it")
        remove_previous_run(out, scratch=("route.partial",))
    staging = out / "route.partial"
    staging.mkdir(parents=True, exist_ok=True)
    remove_stale_temp_files(out)
    settings = {
        "video": str(video.resolve()),
        "telemetry": telemetry_name,
        "config": asdict(config),
        "camera": asdict(camera),
    }
    state_path = staging / STATE_FILE
    written: dict[str, str] = {}
    if state_path.is_file():
        state = json.loads(state_path.read_text(encoding="utf-8"))
        if state.get("settings") == settings:
            written = state.get("frames", {})
        else:
            shutil.rmtree(staging)
            staging.mkdir(parents=True)

    oriented, yaw_source, defined = _camera_yaw(telemetry)
    report = ExtractReport(yaw_source=yaw_source)
    east, north = local_offsets_m(
        oriented.lon, oriented.lat, float(oriented.lon[0]), float(oriented.lat[0])
    )
    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(east), np.diff(north)))])
    t_first, t_last = float(oriented.time_s[0]), float(oriented.time_s[-1])
    rows: list[dict[str, object]] = []
    next_slot = None
    last_kept: tuple[float, float, float] | None = None  # east, north, yaw
    bar = tqdm(total=info.frames or None, desc="extract", unit="frame", disable=not progress)

    def save_state() -> None:
        atomic_write_json(state_path, {"settings": settings, "frames": written})

    pool = ThreadPoolExecutor(max_workers=1)
    pending: list[tuple[str, Future[str]]] = []

    def finish(job: tuple[str, Future[str]]) -> None:
        written[job[0]] = job[1].result()
        if len(written) % 10 == 0:
            save_state()

    for frame in decode(video):
        bar.update()
        report.decoded += 1
        t = frame.time_s
        if not (t_first <= t <= t_last):
            report.outside_telemetry += 1
            continue
        position = float(np.interp(t, oriented.time_s, travelled))
        if config.every_s is not None:
            key = t
            step = config.every_s
        elif config.every_m is not None:
            key, step = position, config.every_m
        else:
            key, step = float(frame.index), float(config.every_n)  # type: ignore[arg-type]
        if next_slot is None:
            next_slot = math.ceil((key - 1e-9) / step) * step if config.every_n is None else 0.0
        if key + 1e-9 < next_slot:
            continue
        sample = interpolate(oriented, [t])
        e, n = local_offsets_m(
            sample.lon, sample.lat, float(oriented.lon[0]), float(oriented.lat[0])
        )
        yaw = float(sample.yaw_deg[0])
        if last_kept is not None and config.every_m is None:
            moved = math.hypot(float(e[0]) - last_kept[0], float(n[0]) - last_kept[1])
            turned = abs(float(angle_difference_deg(yaw, last_kept[2])))
            turned = turned if math.isfinite(turned) else 0.0  # unknown heading: no turn seen
            if moved < config.hover_move_m and turned < config.hover_yaw_deg:
                report.skipped_hover += 1
                next_slot += step * max(1, math.floor((key - next_slot) / step) + 1)
                continue
        blur = sharpness(frame.gray_small()) if config.blur_threshold > 0 else float("nan")
        if config.blur_threshold > 0 and blur < config.blur_threshold:
            report.rejected_blur.append(
                {"video_frame": frame.index, "time_s": round(t, 4), "laplacian_var": round(blur, 2)}
            )
            continue  # try the next frame for this slot
        next_slot += step * max(1, math.floor((key - next_slot) / step) + 1)
        name = f"{frame.index:06d}.{config.image_format}"
        path = staging / name
        lat, lon, alt = float(sample.lat[0]), float(sample.lon[0]), float(sample.alt_m[0])
        if (
            name in written
            and path.is_file()
            and hashlib.sha256(path.read_bytes()).hexdigest() == written[name]
        ):
            report.reused += 1
        else:
            # Encode and write in a worker thread, overlapping the decoder; at most a few
            # frames are in flight, so memory stays bounded.
            while len(pending) >= 3:
                finish(pending.pop(0))
            rgb = frame.rgb(config.long_side)
            pending.append((name, pool.submit(_write_frame, path, rgb, config, lat, lon, alt)))
        source = yaw_source
        if defined is not None:
            source = (
                "track"
                if bool(np.interp(t, oriented.time_s, defined.astype(float)) > 0.5)
                else "track-held"
            )
        rows.append(
            {
                "frame": name, "time_s": t, "lat": lat, "lon": lon, "alt_m": alt, "yaw_deg": yaw,
                "gimbal_yaw_deg": float(sample.gimbal_yaw_deg[0]), "video_frame": float(frame.index),
                "laplacian_var": blur, "yaw_source": source,
            }
        )  # fmt: skip
        last_kept = (float(e[0]), float(n[0]), yaw)
        report.kept += 1
        if config.max_frames is not None and report.kept >= config.max_frames:
            break
    bar.close()
    for job in pending:
        finish(job)
    pool.shutdown()
    save_state()
    if report.outside_telemetry:
        warnings.warn(
            f"{telemetry_name}: {report.outside_telemetry} of {report.decoded} video frames lie outside "
            "the telemetry's time span and were dropped (never extrapolated)",
            stacklevel=2,
        )
    if not rows:
        raise InputError(f"{video}: no frame selected (all outside the telemetry, or blurred)")
    table = FrameTable.build(
        [str(r["frame"]) for r in rows],
        [r["time_s"] for r in rows],
        [r["lat"] for r in rows],
        [r["lon"] for r in rows],
        [r["alt_m"] for r in rows],
        [r["yaw_deg"] for r in rows],
        {
            key: [r[key] for r in rows]
            for key in ("gimbal_yaw_deg", "video_frame", "laplacian_var", "yaw_source")
        },
    )
    issues = table.validation_issues()
    if issues:
        raise InputError(
            f"{telemetry_name}: the route would not pass mafs check (telemetry.csv line "
            f"{issues[0].line}: {issues[0].message}); nothing was finished"
        )
    for name in set(written) - set(table.frame):
        (staging / name).unlink(missing_ok=True)
    write_camera_json(staging / "camera.json", camera)
    write_gps_txt(staging / "gps.txt", table)
    atomic_write_json(
        staging / "extract.json",
        {**settings, "report": asdict(report), "telemetry_source": telemetry.source},
    )
    write_telemetry_csv(staging / "telemetry.csv", table)
    state_path.unlink(missing_ok=True)
    if source_map is not None:
        target = out / "map"
        target.mkdir(parents=True, exist_ok=True)
        for item in source_map.path.iterdir():
            if item.is_file():
                link_or_copy(item, target / item.name)
    staging.rename(final)
    if source_map is not None:
        write_route_detail(out)
    write_manifest(out)
    return out, report
