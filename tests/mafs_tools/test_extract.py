"""End to end: a generated video (a moving, turning crop of an image) with its SRT."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from mafs_tools.camera import Camera, frame_to_map_affine
from mafs_tools.check import check_path
from mafs_tools.cli.main import main
from mafs_tools.dataset import MapInfo, RouteDir, read_detail_txt, write_map_dir
from mafs_tools.extract import ExtractConfig, ExtractReport, FrameSelector
from mafs_tools.geo import MapGeoref, Tile, angle_difference_deg, local_offsets_m
from mafs_tools.telemetry.series import Telemetry, build_telemetry
from mafs_tools.telemetry.srt import write_srt
from mafs_tools.video import write_video

FPS = 30.0
SECONDS = 4.0
FRAME = (320, 180)
CAMERA = Camera("test", 320, 180, 60.0)


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """An image with a georeference, and a flight over it: video + SRT + truth."""
    root = tmp_path_factory.mktemp("extract")
    rng = np.random.default_rng(0)
    georef = MapGeoref.from_tiles(Tile(296_440, 148_150, 19), Tile(296_443, 148_153, 19))  # 1024 px
    noise = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    image = cv2.resize(noise, (georef.width, georef.height), interpolation=cv2.INTER_CUBIC)
    image = cv2.addWeighted(image, 0.9, rng.integers(0, 255, image.shape, dtype=np.uint8), 0.1, 0)
    map_dir = root / "map"
    write_map_dir(map_dir, MapInfo(georef), image=image, labels=np.zeros(image.shape[:2], np.uint8))
    mpp = georef.meters_per_pixel

    def pose(t: np.ndarray) -> tuple[np.ndarray, ...]:
        col = 350 + 70 * t  # ~10 m/s at 0.149 m/px
        row = 420 + 25 * t
        yaw = 10 + 8 * t
        alt = np.full_like(t, 40.0)
        return col, row, alt, yaw

    def render(col: float, row: float, alt: float, yaw: float) -> np.ndarray:
        affine = frame_to_map_affine(CAMERA, *FRAME, col, row, alt, yaw, mpp)
        return cv2.warpAffine(image, affine, FRAME, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)

    times = np.arange(int(SECONDS * FPS)) / FPS
    video = root / "DJI_0001.MP4"
    write_video(
        video, (render(*map(float, p)) for p in zip(*pose(times), strict=True)), FPS, crf=12
    )
    srt_t = np.arange(0, SECONDS + 1e-9, 0.1)  # telemetry at 10 Hz, not at frame times
    col, row, alt, yaw = pose(srt_t)
    lon, lat = georef.pixel_to_lonlat(col, row)
    write_srt(root / "DJI_0001.srt", srt_t, lat, lon, alt, gimbal_yaw_deg=yaw)
    return {
        "root": root,
        "video": video,
        "map": map_dir,
        "pose": pose,
        "render": render,
        "georef": georef,
    }


def test_extracted_frames_match_the_trajectory_and_the_crops(scene: dict, tmp_path: Path) -> None:
    out = tmp_path / "route"
    args = ["extract", str(scene["video"]), "--out", str(out), "--every-s", "0.5", "--hfov", "60"]
    assert main([*args, "--map", str(scene["map"]), "--format", "png", "--quiet"]) == 0
    route = RouteDir.open(out)
    f = route.frames
    assert 7 <= len(f) <= 8
    col, row, alt, yaw = scene["pose"](f.time_s)
    lon, lat = scene["georef"].pixel_to_lonlat(col, row)
    east, north = local_offsets_m(lon=f.lon, lat=f.lat, lon0=float(lon[0]), lat0=float(lat[0]))
    te, tn = local_offsets_m(lon=lon, lat=lat, lon0=float(lon[0]), lat0=float(lat[0]))
    assert np.hypot(east - te, north - tn).max() < 0.5
    assert np.abs(angle_difference_deg(f.yaw_deg, yaw)).max() < 0.5
    np.testing.assert_allclose(f.alt_m, 40.0, atol=0.01)
    assert set(f.extra["yaw_source"]) == {"gimbal"}
    # The SRT's gimbal heading is the aircraft's own reading: localize's compass prior.
    np.testing.assert_allclose(f.extra["compass_yaw_deg"], f.yaw_deg, atol=1e-9)
    # Frame times are presentation times: multiples of 1/30 s, 0.5 s apart.
    np.testing.assert_allclose(np.diff(f.time_s), 0.5, atol=1 / FPS + 1e-6)
    later = scene["pose"](f.time_s + 0.1)
    for i in range(len(f)):
        frame = route.read_frame(i).astype(float)[10:-10, 10:-10]
        expected = scene["render"](float(col[i]), float(row[i]), float(alt[i]), float(yaw[i]))
        off = scene["render"](*(float(v[i]) for v in later))
        error = np.abs(frame - expected.astype(float)[10:-10, 10:-10]).mean()
        assert error < 5, i  # H.264 at crf 12
        assert error < 0.5 * np.abs(frame - off.astype(float)[10:-10, 10:-10]).mean(), i
    assert route.camera.hfov_deg == 60.0 and (route.camera.width, route.camera.height) == FRAME
    # map/detail.txt carries the paper code's window scale for this camera and frame size.
    detail = read_detail_txt(out / "map" / "detail.txt")
    mpp = route.map.georef.meters_per_pixel
    expected = min(FRAME) / (2**0.5 * FRAME[0]) * np.tan(np.radians(30.0)) / mpp
    assert detail.height_to_pix == pytest.approx(expected, rel=1e-5)
    assert read_detail_txt(scene["map"] / "detail.txt").height_to_pix != detail.height_to_pix
    assert check_path(out).ok
    assert (out / "manifest.json").is_file() and not (out / "route.partial").exists()


def test_every_n_metres_jpeg_exif_and_resize(scene: dict, tmp_path: Path) -> None:
    from PIL import ExifTags, Image

    out = tmp_path / "r"
    args = [
        "extract",
        str(scene["video"]),
        "--out",
        str(out),
        "--every-m",
        "5",
        "--resize",
        "160",
        "--quiet",
    ]
    assert main(args) == 0
    table = json.loads((out / "route" / "extract.json").read_text())
    assert table["report"]["kept"] >= 6
    frames = sorted((out / "route").glob("*.jpg"))
    first = Image.open(frames[1])
    assert first.size == (160, 90)
    gps = first.getexif().get_ifd(ExifTags.IFD.GPSInfo)
    assert gps[ExifTags.GPS.GPSLatitudeRef] == "N"
    from mafs_tools.dataset.frames import read_telemetry_csv

    t = read_telemetry_csv(out / "route" / "telemetry.csv")
    degrees, minutes, seconds = gps[ExifTags.GPS.GPSLatitude]
    assert degrees + minutes / 60 + seconds / 3600 == pytest.approx(t.lat[1], abs=1e-6)
    degrees, minutes, seconds = gps[ExifTags.GPS.GPSLongitude]
    assert degrees + minutes / 60 + seconds / 3600 == pytest.approx(t.lon[1], abs=1e-6)
    e, n = local_offsets_m(lon=t.lon, lat=t.lat, lon0=float(t.lon[0]), lat0=float(t.lat[0]))
    steps = np.hypot(np.diff(e), np.diff(n))
    assert np.all(np.abs(steps - 5.0) < 0.5)
    assert check_path(out).errors == 0  # no map yet: a warning, not an error


def test_blurred_frames_are_rejected_and_reported(scene: dict, tmp_path: Path) -> None:
    out = tmp_path / "b"
    args = [
        "extract",
        str(scene["video"]),
        "--out",
        str(out),
        "--every-s",
        "1",
        "--blur-threshold",
        "1e9",
    ]
    assert main([*args, "--quiet"]) == 2  # nothing sharp enough
    assert not (out / "route").exists()
    out2 = tmp_path / "b2"
    assert (
        main(["extract", str(scene["video"]), "--out", str(out2), "--every-s", "1", "--quiet"]) == 0
    )
    from mafs_tools.dataset.frames import read_telemetry_csv

    table = read_telemetry_csv(out2 / "route" / "telemetry.csv")
    assert np.all(table.extra["laplacian_var"] > 10)


def test_interrupted_extraction_resumes(scene: dict, tmp_path: Path, capsys) -> None:
    out = tmp_path / "resume"
    args = [
        "extract",
        str(scene["video"]),
        "--out",
        str(out),
        "--every-s",
        "0.5",
        "--quiet",
        "--format",
        "png",
    ]
    assert main(args) == 0
    expected = json.loads((out / "manifest.json").read_text())["files"]
    # Simulate an interruption: the route goes back to its partial state.
    (out / "manifest.json").unlink()
    (out / "route").rename(out / "route.partial")
    frames = {k.split("/")[-1]: v["sha256"] for k, v in expected.items() if k.endswith(".png")}
    written = json.loads((out / "route.partial" / "extract.json").read_text())
    settings = {key: written[key] for key in ("video", "telemetry", "config", "camera")}
    for name in ("telemetry.csv", "gps.txt", "camera.json", "extract.json"):
        (out / "route.partial" / name).unlink()
    # One frame was being written when the run stopped: it is missing.
    missing = sorted(frames)[3]
    (out / "route.partial" / missing).unlink()
    state = {"settings": settings, "frames": frames}
    (out / "route.partial" / ".extract-state.json").write_text(json.dumps(state))
    assert not check_path(out).ok  # partial: no route/ yet
    capsys.readouterr()
    assert main(args) == 0
    assert f"({len(frames) - 1} reused)" in capsys.readouterr().out
    after = json.loads((out / "manifest.json").read_text())["files"]
    assert {k: v["sha256"] for k, v in after.items() if k.endswith(".png")} == {
        k: v["sha256"] for k, v in expected.items() if k.endswith(".png")
    }


def _gz(name: str, target: Path) -> Path:
    import gzip

    data = Path(__file__).resolve().parents[1] / "data" / "srt" / f"{name}.gz"
    target.write_bytes(gzip.decompress(data.read_bytes()))
    return target


def test_bad_inputs_give_one_line_errors_and_no_route(scene: dict, tmp_path: Path, capsys) -> None:
    video = scene["video"]
    cases = {
        "truncated": (
            ["--telemetry", str(_gz("broken_incomplete.SRT", tmp_path / "b.SRT"))],
            "truncated",
        ),
        "no gps": (
            ["--telemetry", str(_gz("mavic_air.SRT", tmp_path / "a.SRT"))],
            "no GPS positions",
        ),
        "no overlap": (
            ["--telemetry", str(scene["root"] / "DJI_0001.srt"), "--time-offset", "500"],
            "do not overlap",
        ),
        "unknown format": (["--telemetry", str(tmp_path / "x.gpx")], "unknown telemetry format"),
        "empty srt": (["--telemetry", str(tmp_path / "e.srt")], "empty SRT"),
    }
    (tmp_path / "x.gpx").write_text("<gpx/>")
    (tmp_path / "e.srt").write_text("")
    for name, (extra, message) in cases.items():
        out = tmp_path / name.replace(" ", "_")
        assert main(["extract", str(video), "--out", str(out), "--quiet", *extra]) == 2, name
        err = capsys.readouterr().err.strip()
        assert message in err and err.count("\n") == 0, (name, err)
        assert not (out / "route").exists(), name
    corrupt = tmp_path / "corrupt.mp4"
    corrupt.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 40)
    (tmp_path / "corrupt.srt").write_bytes((scene["root"] / "DJI_0001.srt").read_bytes())
    assert main(["extract", str(corrupt), "--out", str(tmp_path / "c"), "--quiet"]) == 2
    assert "corrupt.mp4" in capsys.readouterr().err
    assert not (tmp_path / "c" / "route").exists()


def test_flight_log_supplies_yaw_for_an_srt_without_it(scene: dict, tmp_path: Path) -> None:
    from mafs_tools.dataset.frames import read_telemetry_csv
    from mafs_tools.telemetry.srt import parse_srt

    srt = parse_srt(scene["root"] / "DJI_0001.srt")
    bare = tmp_path / "bare.srt"
    write_srt(bare, srt.time_s, srt.lat, srt.lon, srt.alt_m)  # no gb_yaw
    log = tmp_path / "log.csv"
    rows = [
        "time(millisecond),latitude,longitude,height_above_takeoff(feet), compass_heading(degrees),isVideo"
    ]
    for i in range(-10, 50):
        t = i * 0.1
        rows.append(
            f"{round((t + 3) * 1000)},{srt.lat[0]},{srt.lon[0]},131.2,{(10 + 8 * t) % 360:.3f},{int(t >= 0)}"
        )
    log.write_text("\n".join(rows) + "\n")
    out = tmp_path / "yaw"
    args = [
        "extract",
        str(scene["video"]),
        "--telemetry",
        str(bare),
        "--yaw-from",
        str(log),
        "--out",
        str(out),
    ]
    assert main([*args, "--quiet", "--every-s", "1"]) == 0
    table = read_telemetry_csv(out / "route" / "telemetry.csv")
    np.testing.assert_allclose(table.yaw_deg, (10 + 8 * table.time_s) % 360, atol=0.5)
    assert set(table.extra["yaw_source"]) == {"drone"}
    # Without any yaw source the heading comes from the ground track.
    out2 = tmp_path / "track"
    assert (
        main(
            [
                "extract",
                str(scene["video"]),
                "--telemetry",
                str(bare),
                "--out",
                str(out2),
                "--quiet",
            ]
        )
        == 0
    )
    table2 = read_telemetry_csv(out2 / "route" / "telemetry.csv")
    expected = np.degrees(np.arctan2(70, -25 * 1.0)) % 360  # col +70 px/s, row +25 px/s
    assert set(table2.extra["yaw_source"]) <= {"track", "track-held"}
    assert np.isnan(table2.extra["compass_yaw_deg"]).all()  # a course over the ground is no compass
    assert abs(((table2.yaw_deg[1:-1] - expected + 180) % 360) - 180).max() < 3


def test_h265_video_decodes_with_timestamps(tmp_path: Path) -> None:
    from mafs_tools.video import decode, probe

    rng = np.random.default_rng(1)
    frames = [
        cv2.GaussianBlur(rng.integers(0, 255, (96, 160, 3), dtype=np.uint8), (0, 0), 2)
        for _ in range(12)
    ]
    video = write_video(tmp_path / "clip.mp4", iter(frames), 24.0, codec="libx265")
    info = probe(video)
    assert info.codec == "hevc" and (info.width, info.height) == (160, 96)
    times = [f.time_s for f in decode(video)]
    assert len(times) == 12
    np.testing.assert_allclose(np.diff(times), 1 / 24, atol=1e-3)


def _straight_flight(hover_until_s: float = 0.0) -> Telemetry:
    """10 Hz telemetry, 10 s: hovering until ``hover_until_s``, then north at 5.0144 m/s
    (1/22_200 degree of latitude per second)."""
    t = np.arange(0.0, 10.0 + 1e-9, 0.1)
    lat = 60.0 + np.clip(t - hover_until_s, 0.0, None) / 22_200.0
    return build_telemetry(
        t, lat, np.full_like(t, 24.0), np.full_like(t, 50.0), "test", yaw_deg=np.zeros_like(t)
    )


def test_frame_selector_keeps_one_frame_per_slot_and_skips_hover() -> None:
    report = ExtractReport()
    selector = FrameSelector(_straight_flight(hover_until_s=4.0), ExtractConfig(), report)
    fps = 10
    kept = [
        s.video_frame
        for i in range(11 * fps)
        if (s := selector.offer(i, i / fps, lambda: 100.0)) is not None
    ]
    # One slot per second; seconds 1..4 hover over the frame kept at 0 s; 10.0..10.9 s lie
    # past the telemetry's end.
    assert kept == [0, 50, 60, 70, 80, 90, 100]
    assert report.skipped_hover == 4
    assert report.outside_telemetry == 9
    assert report.kept == len(kept)


def test_frame_selector_takes_the_next_sharp_frame_of_a_slot() -> None:
    report = ExtractReport()
    selector = FrameSelector(_straight_flight(), ExtractConfig(every_s=None, every_m=10.0), report)
    sharpness_by_frame = {0: 1.0, 1: 3.0, 2: 50.0}  # frames 0 and 1 are blurred
    kept = [
        s
        for i in range(100)
        if (s := selector.offer(i, i / 10, lambda i=i: sharpness_by_frame.get(i, 80.0))) is not None
    ]
    assert [s.video_frame for s in kept] == [2, 20, 40, 60, 80]  # 10 m: just under 2 s
    assert [r["video_frame"] for r in report.rejected_blur] == [0, 1]
    assert kept[0].laplacian_var == 50.0
    np.testing.assert_allclose([s.lat for s in kept[1:]], 60.0 + np.arange(1, 5) * 2 / 22_200)
    assert {s.yaw_source for s in kept} == {"drone"}
