"""What extract writes passes check: heights it cannot use are refused before decoding,
a hovering flight without yaw goes through with the heading unknown, and a semantic-only
map is a valid map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mafs_tools.cli.main import main
from mafs_tools.dataset import read_telemetry_csv
from mafs_tools.telemetry.srt import write_srt
from mafs_tools.video import write_video

LAT, LON = 61.3823, 23.5622


def _clip(folder: Path, seconds: float = 3.0, fps: float = 10.0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (36, 64, 3), dtype=np.uint8)
    frames = (np.roll(base, i, axis=1) for i in range(int(seconds * fps)))
    video = folder / "DJI_0001.MP4"
    write_video(video, frames, fps, crf=10)
    return video


def _hover_srt(
    video: Path,
    heights: np.ndarray | None = None,
    seconds: float = 3.0,
    where: tuple[float, float] = (LAT, LON),
) -> Path:
    t = np.arange(0, seconds + 1e-9, 0.1)
    heights = np.full(len(t), 80.0) if heights is None else heights
    drift = 0.8 / 111_320 * t  # 0.8 m/s north: too slow for a ground-track heading
    lat, lon = where
    return write_srt(video.with_suffix(".SRT"), t, lat + drift, np.full(len(t), lon), heights)


def test_a_negative_rel_alt_is_refused_before_decoding(tmp_path: Path, refused) -> None:
    video = _clip(tmp_path / "clip")
    heights = np.full(31, 80.0)
    heights[12:] = -20.0
    srt = _hover_srt(video, heights)
    out = tmp_path / "out"
    refused(["extract", str(video), "--out", str(out), "--quiet"], [video, srt], str(srt), "-20.0")
    assert not out.exists()


def test_a_flight_log_without_height_is_refused(tmp_path: Path, refused) -> None:
    video = _clip(tmp_path / "clip")
    log = tmp_path / "flight.csv"
    rows = ["time(millisecond),latitude,longitude, compass_heading(degrees),isVideo"]
    rows += [f"{ms},{LAT:.7f},{LON + ms * 1e-8:.7f},90.0,1" for ms in range(0, 3100, 100)]
    log.write_text("\n".join(rows) + "\n")
    args = ["extract", str(video), "--telemetry", str(log), "--out", str(tmp_path / "out")]
    refused([*args, "--quiet"], [video, log], str(log), "no height column")


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_a_hovering_flight_without_yaw_extracts_with_the_heading_unknown(
    tmp_path: Path, make_route, capsys
) -> None:
    from mafs_tools.dataset import MapDir

    site = make_route("site")
    lon, lat = MapDir.open(site / "map").georef.pixel_to_lonlat(256.0, 256.0)
    video = _clip(tmp_path / "clip")
    _hover_srt(video, where=(float(lat), float(lon)))
    out = tmp_path / "hover"
    # No --quiet: it silences warnings, and the warning is what this test reads.
    args = ["extract", str(video), "--out", str(out), "--map", str(site / "map")]
    assert main([*args, "--every-s", "1", "--blur-threshold", "0", "--hfov", "60"]) == 0
    err = capsys.readouterr().err
    assert "heading is unknown" in err and "yaw_source=unknown" in err
    table = read_telemetry_csv(out / "route" / "telemetry.csv")
    assert len(table) >= 2 and table.yaw_unknown.all()
    assert set(table.extra["yaw_source"]) == {"unknown"}
    text = (out / "route" / "telemetry.csv").read_text().splitlines()
    assert text[1].split(",")[5] == ""  # yaw_deg left empty
    assert main(["check", str(out)]) == 0
    report = capsys.readouterr().out
    assert "have no yaw (yaw_source=unknown)" in report
    loc = ["localize", str(out), "--method", "ncc", "--particles", "200", "--quiet", "--no-plots"]
    assert main([*loc, "--out", str(tmp_path / "loc")]) == 0
    trajectory = (tmp_path / "loc" / "trajectory.csv").read_text().splitlines()
    assert len(trajectory) == len(table) + 1


def test_a_semantic_only_map_passes_check_with_a_warning(
    tmp_path: Path, make_route, capsys
) -> None:
    site = make_route("site")
    (site / "map" / "img.png").unlink()
    out = tmp_path / "sim"
    args = ["simulate", str(site / "map"), "--out", str(out), "--length", "60", "--margin", "5"]
    assert main([*args, "--frame-width", "64", "--no-map-image", "--quiet"]) == 0
    assert not (out / "map" / "img.png").exists()
    capsys.readouterr()
    assert main(["check", str(out)]) == 0
    report = capsys.readouterr().out
    assert "semantic-only map" in report and "RGB baselines" in report
    assert "error" not in report


def _glitch(kind: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """lat, lon, height of a hovering SRT with one kind of impossible record."""
    lat, lon, alt = np.full(len(t), LAT), np.full(len(t), LON), np.full(len(t), 80.0)
    if kind == "altitude 1e12 m":
        alt[:] = 1e12
    elif kind == "one record 16,000 km away":
        lat[10], lon[10] = -60.0, 170.0
    elif kind == "a 50 m hop in 0.1 s":
        lat[10:] += 50 / 111_195
    return lat, lon, alt


@pytest.mark.parametrize(
    ("kind", "message"),
    [
        ("altitude 1e12 m", "height at t=0.00 s 1e+12 m is above 10000 m"),
        ("one record 16,000 km away", "the record at t=1.00 s moves 18,"),
        ("a 50 m hop in 0.1 s", "the record at t=1.00 s moves 50.1 m in 0.1 s (501 m/s"),
    ],
)
def test_telemetry_no_uav_can_record_is_refused_before_decoding(
    tmp_path: Path, refused, kind: str, message: str
) -> None:
    video = _clip(tmp_path / "clip")
    t = np.arange(0, 3.0 + 1e-9, 0.1)
    srt = write_srt(video.with_suffix(".SRT"), t, *_glitch(kind, t))
    out = tmp_path / "out"
    refused(["extract", video, "--out", out, "--quiet"], [video, srt], str(srt), message)
    assert not out.exists()


@pytest.mark.parametrize("name", ["route.partial", "route"])
def test_a_planted_route_folder_link_is_never_written_through(
    tmp_path: Path, refused, name: str
) -> None:
    video = _clip(tmp_path / "clip")
    srt = _hover_srt(video)
    elsewhere = tmp_path / "victim"
    elsewhere.mkdir()
    (elsewhere / "keep.jpg").write_bytes(b"victim")
    out = tmp_path / "out"
    out.mkdir()
    (out / name).symlink_to(elsewhere, target_is_directory=True)
    args = ["extract", video, "--out", out, "--quiet", "--force"]
    refused(args, [video, srt, elsewhere], f"{out / name}: is a symbolic link")
    assert [p.name for p in elsewhere.iterdir()] == ["keep.jpg"]
