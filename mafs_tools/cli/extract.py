"""``mafs extract``: drone video + synchronised telemetry, or a folder of geotagged
photos -> georeferenced frames."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from mafs_tools.cli.options import (
    echo_json,
    json_option,
    options_object,
    out_option,
    verbosity_options,
)
from mafs_tools.cli.settings import given_options, setting_option, settings_options, show

F = TypeVar("F", bound=Callable[..., Any])

if TYPE_CHECKING:
    from mafs_tools.config import Configured
    from mafs_tools.extract import ExtractConfig, ExtractReport, PhotoConfig, PhotoReport

VIDEO_ONLY = (
    "telemetry", "yaw_from", "columns", "time_offset", "every_s", "every_m", "every_n",
    "blur_threshold", "max_frames", "allow_truncated", "overrides", "show_config",
)  # fmt: skip
"""Options that select and time video frames: refused with a photo folder."""
PHOTOS_ONLY = ("ground_alt", "altitude", "max_tilt")
"""Options of the photo path: refused with a video."""
EXTRACT_CONFIG = "mafs_tools.extract:ExtractConfig"


def extract_setting(*decls: str, key: str, **kwargs: Any) -> Callable[[F], F]:
    """An option for one key of :data:`EXTRACT_CONFIG` (no default of its own)."""
    return setting_option(*decls, key=key, root=EXTRACT_CONFIG, **kwargs)


@click.command()
@click.argument("video", type=click.Path(exists=True, path_type=Path))
@out_option("Route directory to write (route/ inside).")
@click.option(
    "--telemetry",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="DJI .SRT or flight-log .csv (default: the SRT beside VIDEO).",
)
@click.option(
    "--yaw-from",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Flight log supplying yaw for an SRT that has none.",
)
@click.option(
    "--columns",
    help="Column mapping of a generic flight-log CSV, e.g. time_s=t,lat=Lat,lon=Lon,alt_m=h,yaw_deg=hdg.",
)
@click.option(
    "--time-offset",
    type=float,
    help="Seconds of the telemetry clock at the video's first frame (flight logs: default the isVideo rising edge).",
)
@click.option(
    "--camera",
    "camera_name",
    help="Camera preset (field of view); default: mavic3e-wide for a video, the EXIF for photos.",
)
@click.option(
    "--hfov",
    type=click.FloatRange(1, 179),
    help="Horizontal field of view in degrees (overrides the preset's).",
)
@extract_setting(
    "--every-s",
    key="every_s",
    type=click.FloatRange(min=0, min_open=True),
    help="Keep a frame every N seconds.",
)
@extract_setting(
    "--every-m",
    key="every_m",
    type=click.FloatRange(min=0, min_open=True),
    help="Keep a frame every N metres travelled (instead of every N seconds).",
)
@extract_setting(
    "--every-n",
    key="every_n",
    type=click.IntRange(1),
    help="Keep every Nth frame (instead of every N seconds).",
)
@extract_setting(
    "--blur-threshold",
    key="blur_threshold",
    type=click.FloatRange(min=0),
    help="Reject frames whose Laplacian variance is below this (0: keep all).",
)
@extract_setting(
    "--max-frames",
    key="max_frames",
    type=click.IntRange(1),
    help="Stop after keeping this many frames.",
)
@extract_setting(
    "--resize",
    "long_side",
    key="long_side",
    type=click.IntRange(16),
    help="Scale frames so the long side is this many pixels.",
)
@extract_setting(
    "--format",
    "image_format",
    key="image_format",
    type=click.Choice(["jpg", "png"]),
    help="Image format of the frames.",
)
@click.option("--no-exif", is_flag=True, help="Do not write GPS EXIF tags into JPEGs.")
@click.option(
    "--ground-alt",
    type=float,
    help="Photos: the ground's altitude above sea level (m); height = EXIF GPS altitude - this "
    "for photos without DJI XMP RelativeAltitude.",
)
@click.option(
    "--altitude",
    type=click.FloatRange(min=0, min_open=True),
    help="Photos: the flight height above the ground (m) of every photo.",
)
@click.option(
    "--max-tilt",
    type=click.FloatRange(min=0),
    help="Photos: skip those whose gimbal points more than this off nadir (deg, XMP; default 10).",
)
@click.option(
    "--map",
    "map_dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Map directory to place beside the route (linked).",
)
@click.option(
    "--allow-truncated",
    is_flag=True,
    help="Accept a truncated SRT (its incomplete last record is dropped).",
)
@click.option(
    "--force",
    is_flag=True,
    help="Replace an earlier extraction in OUT (only the files its manifest lists are deleted).",
)
@settings_options("video extraction setting, e.g. --set hover_move_m=1 --set quality=95")
@json_option
@verbosity_options
def extract(**params: Any) -> None:
    """Slice VIDEO (or a folder of geotagged photos) into georeferenced frames: a route
    directory in the MAFS layout.

    Writes OUT/route/ (frames, telemetry.csv, gps.txt, camera.json, extract.json) and
    OUT/manifest.json; an interrupted run resumes where it stopped.

    A folder: its JPEG/TIFF photos in capture order, positioned by EXIF GPS; height from
    DJI XMP RelativeAltitude (else GPS altitude - --ground-alt, or --altitude); heading
    from the XMP gimbal or flight yaw, else EXIF GPSImgDirection or GPSTrack, else the
    course between photos; field of view from the EXIF (or --hfov / --camera). Photos
    without GPS or tilted over --max-tilt are skipped and listed in extract.json.

    \b
    Example:
      mafs extract DJI_0042.MP4 --every-s 1 --camera mavic3e-wide --out site/200m
      mafs extract DJI_0042.MP4 --telemetry flight.csv --every-m 10 --out site/200m
      mafs extract survey/photos --ground-alt 220.6 --resize 1200 --out site/survey
    """
    context = click.get_current_context()
    given = frozenset(
        name
        for name in params
        if context.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT
    )
    args = options_object(ExtractArgs, {**params, "given": given})
    if args.video.is_dir():
        run_extract_photos(args)
    else:
        run_extract(args)


@dataclass(frozen=True)
class ExtractArgs:
    """Every option of ``mafs extract``, as click parsed them."""

    video: Path
    out: Path
    telemetry: Path | None
    yaw_from: Path | None
    columns: str | None
    time_offset: float | None
    camera_name: str | None
    hfov: float | None
    every_s: float | None
    every_m: float | None
    every_n: int | None
    blur_threshold: float | None
    max_frames: int | None
    long_side: int | None
    image_format: str | None
    no_exif: bool
    map_dir: Path | None
    allow_truncated: bool
    force: bool
    as_json: bool
    quiet: bool
    ground_alt: float | None = None
    altitude: float | None = None
    max_tilt: float | None = None
    overrides: tuple[str, ...] = ()
    show_config: bool = False
    given: frozenset[str] = frozenset()
    """The options given on the command line (not left at their defaults)."""

    def refuse(self, names: tuple[str, ...], what: str) -> None:
        """A usage error naming the first option of ``names`` that was given."""
        for name in names:
            if name in self.given:
                option = "--" + name.replace("_", "-")
                raise click.UsageError(f"{option} is not for {what} ({self.video})")


def run_extract(args: ExtractArgs) -> None:
    """Extract the video (:func:`mafs_tools.extract.extract_video`) and print the summary."""
    import logging
    import warnings

    from mafs_tools.dataset.guard import check_output_apart, output_lock
    from mafs_tools.extract import VideoInputs, extract_video
    from mafs_tools.telemetry.flightlog import parse_column_mapping

    args.refuse(PHOTOS_ONLY, "a video")
    configured = _extract_config(args, click.get_current_context())
    if args.show_config:
        show(configured)
        return
    config = configured.value
    inputs = VideoInputs(
        args.video, args.telemetry, args.yaw_from,
        parse_column_mapping(args.columns) if args.columns else None,
        args.time_offset, args.allow_truncated, args.camera_name or "mavic3e-wide", args.hfov,
    )  # fmt: skip
    check_output_apart(args.out, [args.video, inputs.telemetry_path, args.yaw_from, args.map_dir])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with output_lock(args.out):
            route, report = extract_video(
                inputs, args.out, config, args.map_dir, args.force, progress=not args.quiet
            )
    for warning in caught:
        logging.getLogger("mafs_tools.cli").warning("%s", warning.message)
    _report(args, route, report)


def _extract_config(args: ExtractArgs, ctx: click.Context) -> Configured[ExtractConfig]:
    """The frame selection and writing settings (:func:`mafs_tools.config.build`: the
    dataclass defaults, one frame a second, < the options < ``--set``). ``--every-m`` or
    ``--every-n`` replaces the default every second."""
    from mafs_tools.config import Setting, build
    from mafs_tools.extract import ExtractConfig

    every = (args.every_s, args.every_m, args.every_n)
    if sum(v is not None for v in every) > 1:
        raise click.UsageError("use one of --every-s, --every-m, --every-n")
    options = given_options(ctx)
    if args.every_m is not None or args.every_n is not None:
        flag = "--every-m" if args.every_m is not None else "--every-n"
        options.insert(0, Setting("every_s", None, flag))
    if args.no_exif:
        options.append(Setting("exif", False, "--no-exif"))
    return build(ExtractConfig, (), options, args.overrides)


def _report(args: ExtractArgs, route: Path, report: ExtractReport) -> None:
    """One summary line, or one JSON object with ``--json``."""
    if args.as_json:
        summary = {
            "out": str(route),
            "kept": report.kept,
            "reused": report.reused,
            "decoded": report.decoded,
            "rejected_blur": len(report.rejected_blur),
            "skipped_hover": report.skipped_hover,
            "yaw_source": report.yaw_source,
        }
        echo_json(summary)
        return
    click.echo(
        f"wrote {route}: {report.kept} frames ({report.reused} reused) from {report.decoded} "
        f"decoded; {len(report.rejected_blur)} blurred rejected, {report.skipped_hover} hover "
        f"duplicates skipped; yaw from {report.yaw_source}"
    )


def run_extract_photos(args: ExtractArgs) -> None:
    """Extract the photo folder ``args.video`` (see :func:`mafs_tools.extract.extract_photos`)
    and print the summary."""
    import logging
    import warnings

    from mafs_tools.camera import camera_preset
    from mafs_tools.dataset.guard import check_output_apart, output_lock
    from mafs_tools.extract import FrameEncoding, PhotoConfig, extract_photos

    args.refuse(VIDEO_ONLY, "a photo folder")
    preset = camera_preset(args.camera_name) if args.camera_name else None
    hfov = args.hfov or (preset.hfov_deg if preset is not None else None)
    encoding = FrameEncoding(image_format=args.image_format or "jpg", exif=not args.no_exif)
    tilt = {"max_tilt_deg": args.max_tilt} if args.max_tilt is not None else {}
    config = PhotoConfig(
        ground_alt_m=args.ground_alt, altitude_m=args.altitude, hfov_deg=hfov,
        camera_model=preset.model if preset is not None else None,
        long_side=args.long_side, encoding=encoding, **tilt,
    )  # fmt: skip
    check_output_apart(args.out, [args.video, args.map_dir])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with output_lock(args.out):
            route, report = extract_photos(
                args.video, args.out, config, args.map_dir, args.force, progress=not args.quiet
            )
    for warning in caught:
        logging.getLogger("mafs_tools.cli").warning("%s", warning.message)
    _report_photos(args, config, route, report)


def _report_photos(
    args: ExtractArgs, config: PhotoConfig, route: Path, report: PhotoReport
) -> None:
    """One summary line (and the photos left out), or one JSON object with ``--json``."""
    if args.as_json:
        import json
        from dataclasses import asdict

        click.echo(json.dumps({"out": str(route), **asdict(report)}))
        return
    sources = ", ".join(f"{k} {v}" for k, v in sorted(report.yaw_sources.items()))
    click.echo(
        f"wrote {route}: {report.kept} of {report.photos} photos ({report.reused} reused), "
        f"in {report.order} order; yaw from {sources}"
    )
    if report.no_gps:
        click.echo(f"skipped, no GPS: {', '.join(report.no_gps)}")
    if report.tilted:
        listed = ", ".join(f"{t['photo']} ({t['tilt_deg']} deg)" for t in report.tilted)
        click.echo(f"skipped, more than {config.max_tilt_deg} deg off nadir: {listed}")
