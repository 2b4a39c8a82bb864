"""``mafs extract``: drone video + synchronised telemetry -> georeferenced frames."""

from __future__ import annotations

from pathlib import Path

import click

from mafs_tools.cli.options import json_option, verbosity_options


@click.command()
@click.argument("video", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--out",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Route directory to write (route/ inside).",
)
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
    default="mavic3e-wide",
    show_default=True,
    help="Camera preset (field of view).",
)
@click.option(
    "--hfov",
    type=click.FloatRange(1, 179),
    help="Horizontal field of view in degrees (overrides the preset's).",
)
@click.option(
    "--every-s",
    type=click.FloatRange(min=0, min_open=True),
    help="Keep a frame every N seconds (default 1).",
)
@click.option(
    "--every-m",
    type=click.FloatRange(min=0, min_open=True),
    help="Keep a frame every N metres travelled.",
)
@click.option("--every-n", type=click.IntRange(1), help="Keep every Nth frame.")
@click.option(
    "--blur-threshold",
    type=click.FloatRange(min=0),
    default=10.0,
    show_default=True,
    help="Reject frames whose Laplacian variance is below this (0: keep all).",
)
@click.option("--max-frames", type=click.IntRange(1), help="Stop after keeping this many frames.")
@click.option(
    "--resize",
    "long_side",
    type=click.IntRange(16),
    help="Scale frames so the long side is this many pixels.",
)
@click.option(
    "--format",
    "image_format",
    type=click.Choice(["jpg", "png"]),
    default="jpg",
    show_default=True,
    help="Image format of the frames.",
)
@click.option("--no-exif", is_flag=True, help="Do not write GPS EXIF tags into JPEGs.")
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
@json_option
@verbosity_options
def extract(
    video: Path,
    out: Path,
    telemetry: Path | None,
    yaw_from: Path | None,
    columns: str | None,
    time_offset: float | None,
    camera_name: str,
    hfov: float | None,
    every_s: float | None,
    every_m: float | None,
    every_n: int | None,
    blur_threshold: float,
    max_frames: int | None,
    long_side: int | None,
    image_format: str,
    no_exif: bool,
    map_dir: Path | None,
    allow_truncated: bool,
    force: bool,
    as_json: bool,
    verbose: int,
    quiet: bool,
) -> None:
    """Slice VIDEO into georeferenced frames: a route directory in the MAFS layout.

    Writes OUT/route/ (frames, telemetry.csv, gps.txt, camera.json, extract.json) and
    OUT/manifest.json; an interrupted run resumes where it stopped.

    \b
    Example:
      mafs extract DJI_0042.MP4 --every-s 1 --camera mavic3e-wide --out site/200m
      mafs extract DJI_0042.MP4 --telemetry flight.csv --every-m 10 --out site/200m
    """
    import logging
    import warnings
    from dataclasses import replace

    from mafs_tools.camera import camera_preset
    from mafs_tools.dataset.guard import check_output_apart, output_lock
    from mafs_tools.errors import InputError
    from mafs_tools.extract import ExtractConfig
    from mafs_tools.extract import extract as run_extract
    from mafs_tools.telemetry.flightlog import parse_column_mapping
    from mafs_tools.telemetry.read import read_telemetry
    from mafs_tools.telemetry.series import merge_yaw
    from mafs_tools.telemetry.srt import find_srt
    from mafs_tools.video import probe

    if sum(v is not None for v in (every_s, every_m, every_n)) > 1:
        raise click.UsageError("use one of --every-s, --every-m, --every-n")
    if every_m is None and every_n is None and every_s is None:
        every_s = 1.0
    source = telemetry or find_srt(video)
    if source is None:
        raise InputError(
            f"{video}: no telemetry: no .SRT with the same name beside it; pass --telemetry FILE"
        )
    check_output_apart(out, [video, source, yaw_from, map_dir])
    mapping = parse_column_mapping(columns) if columns else None
    series = read_telemetry(source, mapping, time_offset)
    if series.truncated and not allow_truncated:
        raise InputError(
            f"{source}: truncated (the last record is incomplete); pass --allow-truncated to use the complete records"
        )
    if yaw_from is not None:
        series = merge_yaw(series, read_telemetry(yaw_from, mapping, time_offset))
    info = probe(video)
    camera = camera_preset(camera_name)
    camera = replace(camera, width=info.width, height=info.height, hfov_deg=hfov or camera.hfov_deg)
    config = ExtractConfig(
        every_s=every_s, every_m=every_m, every_n=every_n, blur_threshold=blur_threshold,
        max_frames=max_frames, long_side=long_side, image_format=image_format, exif=not no_exif,
    )  # fmt: skip
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with output_lock(out):
            route, report = run_extract(
                video, series, str(source), out, camera, config, map_dir, force, progress=not quiet
            )
    for warning in caught:
        logging.getLogger("mafs_tools.cli").warning("%s", warning.message)
    if as_json:
        import json

        click.echo(
            json.dumps(
                {
                    "out": str(route),
                    "kept": report.kept,
                    "reused": report.reused,
                    "decoded": report.decoded,
                    "rejected_blur": len(report.rejected_blur),
                    "skipped_hover": report.skipped_hover,
                    "yaw_source": report.yaw_source,
                }
            )
        )
        return
    click.echo(
        f"wrote {route}: {report.kept} frames ({report.reused} reused) from {report.decoded} decoded; "
        f"{len(report.rejected_blur)} blurred rejected, {report.skipped_hover} hover duplicates skipped; "
        f"yaw from {report.yaw_source}"
    )
