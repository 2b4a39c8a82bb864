from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mafs_tools.check import check_path
from mafs_tools.classes import SemanticClass, uav_to_sat_lut
from mafs_tools.cli.main import main
from mafs_tools.dataset import MapDir, RouteDir
from mafs_tools.errors import ConfigError
from mafs_tools.geo import angle_difference_deg, local_offsets_m, offsets_to_lonlat
from mafs_tools.simulate.route import SimulationConfig

SHORT = ["--length", "300", "--speed", "10", "--rate", "0.5", "--frame-width", "160", "--quiet"]


def _simulate(map_dir: Path, out: Path, *args: str) -> RouteDir:
    assert main(["simulate", str(map_dir), "--out", str(out), *SHORT, *args]) == 0
    return RouteDir.open(out)


def _independent_map_crop(route: RouteDir, index: int, labels: np.ndarray) -> np.ndarray:
    """The map under frame ``index``, computed per pixel through lon/lat (not via affines)."""
    camera = route.camera
    height, width = route.read_frame_labels(index).shape
    pose = route.frames.pose(index)
    footprint_w = float(camera.footprint_m(pose.alt_m)[0])
    gsd = footprint_w / width
    u, v = np.meshgrid(np.arange(width) + 0.5 - width / 2, np.arange(height) + 0.5 - height / 2)
    right_m, up_m = u * gsd, -v * gsd
    yaw = np.radians(pose.yaw_deg)
    east = right_m * np.cos(yaw) + up_m * np.sin(yaw)
    north = -right_m * np.sin(yaw) + up_m * np.cos(yaw)
    # Ground metres -> Web Mercator metres at this latitude (the map is uniform in those).
    scale = 1 / np.cos(np.radians(pose.lat))
    col0, row0 = route.map.georef.lonlat_to_pixel(lon=pose.lon, lat=pose.lat)
    mpp_mercator = route.map.georef.meters_per_pixel_at(0.0)
    col = col0 + east * scale / mpp_mercator
    row = row0 - north * scale / mpp_mercator
    ci, ri = np.floor(col).astype(int), np.floor(row).astype(int)
    inside = (ci >= 0) & (ci < labels.shape[1]) & (ri >= 0) & (ri < labels.shape[0])
    crop = np.full((height, width), 255, dtype=np.uint8)
    crop[inside] = labels[ri[inside], ci[inside]]
    return crop


def test_clean_view_equals_the_map_crop(helsinki_map: Path, tmp_path: Path) -> None:
    route = _simulate(helsinki_map, tmp_path / "clean", "--preset", "clean", "--seed", "3")
    labels = MapDir.open(helsinki_map).read_labels()
    to_sat = uav_to_sat_lut()
    for index in range(len(route.frames)):
        view = to_sat[route.read_frame_labels(index)]
        crop = _independent_map_crop(route, index, labels)
        valid = (crop != 255) & (view != 255)
        assert valid.mean() > 0.95
        for cls in (SemanticClass.BUILDING, SemanticClass.ROAD, SemanticClass.VEGETATION):
            a, b = view[valid] == cls, crop[valid] == cls
            if a.sum() + b.sum() > 200:
                assert (a & b).sum() / (a | b).sum() > 0.99, (index, cls)
        assert (view[valid] == crop[valid]).mean() > 0.99
    truth = route.route_path / "labels_true"
    assert sorted(p.name for p in truth.iterdir()) == sorted(
        p.name for p in (route.route_path / "labels").iterdir()
    )


def test_clean_odometry_is_exact(helsinki_map: Path, tmp_path: Path) -> None:
    route = _simulate(
        helsinki_map, tmp_path / "clean", "--preset", "clean", "--altitude", "150-300"
    )
    f = route.frames
    east, north = local_offsets_m(lon=f.lon, lat=f.lat, lon0=float(f.lon[0]), lat0=float(f.lat[0]))
    psi = np.radians(f.yaw_deg[:-1])
    forward = np.diff(east) * np.sin(psi) + np.diff(north) * np.cos(psi)
    right = np.diff(east) * np.cos(psi) - np.diff(north) * np.sin(psi)
    np.testing.assert_allclose(f.extra["odom_forward_m"][1:], forward, atol=1e-3)
    np.testing.assert_allclose(f.extra["odom_right_m"][1:], right, atol=1e-3)
    np.testing.assert_allclose(f.extra["odom_dalt_m"][1:], np.diff(f.alt_m), atol=1e-3)
    np.testing.assert_allclose(
        angle_difference_deg(f.extra["odom_dyaw_deg"][1:], np.diff(f.yaw_deg)), 0, atol=1e-3
    )
    assert f.alt_m.min() >= 150 - 1e-6 and f.alt_m.max() <= 300 + 1e-6
    assert f.alt_m.max() - f.alt_m.min() > 50
    assert np.all(np.diff(f.time_s) == pytest.approx(2.0))
    assert check_path(route.root).ok


def test_paper_preset_masks_score_about_79_miou(helsinki_map: Path, tmp_path: Path) -> None:
    out = tmp_path / "paper"
    assert (
        main(
            [
                "simulate",
                str(helsinki_map),
                "--out",
                str(out),
                "--length",
                "1200",
                "--rate",
                "0.25",
                "--quiet",
            ]
        )
        == 0
    )
    report = json.loads((out / "simulation.json").read_text())
    assert report["status"] == "complete"
    assert 0.76 <= report["mask_miou"] <= 0.82, report["mask_miou"]
    # The world differs from the map too (perspective, vehicles, changes), but not wildly.
    assert 0.6 < report["map_view_miou"] < 0.97
    route = RouteDir.open(out)
    true0 = np.asarray(route.read_frame_labels(0))
    assert (true0 == SemanticClass.ROOF).any() and (true0 == SemanticClass.BUILDING).any()
    assert check_path(out).ok


def _manifest(root: Path) -> dict:
    return json.loads((root / "manifest.json").read_text())["files"]


def test_same_seed_same_files_other_seed_other_noise(helsinki_map: Path, tmp_path: Path) -> None:
    a = _simulate(helsinki_map, tmp_path / "a", "--seed", "7")
    b = _simulate(helsinki_map, tmp_path / "b", "--seed", "7")
    c = _simulate(helsinki_map, tmp_path / "c", "--seed", "8")
    assert _manifest(a.root) == _manifest(b.root)
    differing = {k for k, v in _manifest(a.root).items() if _manifest(c.root).get(k) != v}
    assert "route/telemetry.csv" in differing
    assert any(k.startswith("route/labels/") for k in differing)


def test_interrupted_run_resumes_to_identical_files(helsinki_map: Path, tmp_path: Path) -> None:
    out = tmp_path / "r"
    route = _simulate(helsinki_map, out, "--seed", "5")
    expected = _manifest(out)
    (out / "manifest.json").unlink()
    (out / "route" / "telemetry.csv").unlink()
    for name in ("000002.jpg", "labels/000004.png"):
        (out / "route" / name).unlink()
    assert not check_path(out).ok  # an interrupted route never looks complete
    _simulate(helsinki_map, out, "--seed", "5")
    assert _manifest(out) == expected
    assert len(route.frames) == 16
    # A different simulation into the same folder is refused.
    assert main(["simulate", str(helsinki_map), "--out", str(out), *SHORT, "--seed", "6"]) == 2


def test_lawnmower_and_independent_yaw(helsinki_map: Path, tmp_path: Path) -> None:
    route = _simulate(
        helsinki_map,
        tmp_path / "l",
        "--path",
        "lawnmower",
        "--yaw",
        "independent",
        "--length",
        "800",
    )
    f = route.frames
    east, north = local_offsets_m(lon=f.lon, lat=f.lat, lon0=float(f.lon[0]), lat0=float(f.lat[0]))
    heading = np.degrees(np.arctan2(np.diff(east), np.diff(north))) % 360
    # Lanes run north-south.
    assert (
        np.mean(
            np.minimum(
                np.abs(angle_difference_deg(heading, 0)), np.abs(angle_difference_deg(heading, 180))
            )
            < 1
        )
        > 0.8
    )
    assert np.std(angle_difference_deg(f.yaw_deg[1:], heading)) > 5


def test_given_track_is_moved_onto_the_map(helsinki_map: Path, tmp_path: Path) -> None:
    from mafs_tools.dataset import FrameTable, write_telemetry_csv

    t = np.arange(40.0)
    east, north = 200 * np.cos(t / 40 * np.pi), 150 * np.sin(t / 40 * np.pi)
    lon, lat = offsets_to_lonlat(east, north, lon0=120.33, lat0=30.30)  # a flight in Hangzhou
    track = tmp_path / "flight.csv"
    write_telemetry_csv(
        track,
        FrameTable.build(
            frame=[f"{i}.jpg" for i in range(40)],
            time_s=t,
            lat=lat,
            lon=lon,
            alt_m=np.full(40, 200.0),
            yaw_deg=np.zeros(40),
        ),
    )
    route = _simulate(helsinki_map, tmp_path / "t", "--path", "track", "--track", str(track))
    f = route.frames
    e2, n2 = local_offsets_m(lon=f.lon, lat=f.lat, lon0=float(f.lon[0]), lat0=float(f.lat[0]))
    assert np.ptp(e2) == pytest.approx(np.ptp(east), rel=0.05)
    assert np.ptp(n2) == pytest.approx(np.ptp(north), rel=0.05)
    assert route.map.georef.bounds.contains(f.lon, f.lat).all()


def test_bad_simulate_input(helsinki_map: Path, tmp_path: Path, capsys) -> None:
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "map.json").write_text((helsinki_map / "map.json").read_text())
    assert main(["simulate", str(bare), "--out", str(tmp_path / "o"), *SHORT]) == 2
    assert "label.png" in capsys.readouterr().err
    assert (
        main(["simulate", str(helsinki_map), "--out", str(tmp_path / "o"), "--altitude", "500-100"])
        == 2
    )
    assert (
        main(
            [
                "simulate",
                str(helsinki_map),
                "--out",
                str(tmp_path / "o"),
                "--set",
                "confusion_share=2",
            ]
        )
        == 2
    )
    assert "confusion_share" in capsys.readouterr().err


@pytest.mark.parametrize("seed", ["-1", "-99999999999999999999"])
def test_a_negative_seed_is_refused_by_name(
    helsinki_map: Path, tmp_path: Path, refused, seed: str
) -> None:
    """numpy's generators take no negative seed: refused in one line (was an unexpected
    ValueError, exit 1)."""
    args = ["simulate", helsinki_map, "--out", tmp_path / "o", *SHORT, "--seed", seed]
    refused(args, [helsinki_map], "--seed", "x>=0")
    assert not (tmp_path / "o").exists()
    with pytest.raises(ConfigError, match=r"^SimulationConfig.seed must be >= 0, got -1$"):
        SimulationConfig(seed=-1)


def test_video_and_srt_of_the_flight_extract_back(helsinki_map: Path, tmp_path: Path) -> None:
    """simulate --video, then mafs extract on it: the frames come back where they were flown."""
    out = tmp_path / "v"
    assert (
        main(
            [
                "simulate",
                str(helsinki_map),
                "--out",
                str(out),
                *SHORT,
                "--preset",
                "clean",
                "--video",
                "5",
            ]
        )
        == 0
    )
    video = out / "video" / "flight.mp4"
    assert video.is_file() and (out / "video" / "flight.srt").is_file()
    extracted = tmp_path / "x"
    args = [
        "extract",
        str(video),
        "--out",
        str(extracted),
        "--every-s",
        "2",
        "--hfov",
        "73.74",
        "--quiet",
    ]
    assert main([*args, "--map", str(out / "map")]) == 0
    route = RouteDir.open(extracted)
    truth = RouteDir.open(out).frames
    compared = 0
    for i, t in enumerate(route.frames.time_s):
        j = int(np.argmin(np.abs(truth.time_s - t)))
        if abs(truth.time_s[j] - t) > 1e-3:
            continue
        compared += 1
        e, n = local_offsets_m(
            lon=route.frames.lon[i], lat=route.frames.lat[i], lon0=truth.lon[j], lat0=truth.lat[j]
        )
        assert float(np.hypot(e, n)) < 0.5
        assert abs(float(angle_difference_deg(route.frames.yaw_deg[i], truth.yaw_deg[j]))) < 0.5
    assert compared >= 5
    assert check_path(extracted).ok


def test_a_real_srt_track_is_flown_over_the_map(helsinki_map: Path, tmp_path: Path) -> None:
    import gzip

    srt = tmp_path / "p4_rtk.SRT"
    data = Path(__file__).resolve().parents[2] / "data" / "srt" / "p4_rtk.SRT.gz"
    srt.write_bytes(gzip.decompress(data.read_bytes()))
    route = _simulate(
        helsinki_map, tmp_path / "srt", "--path", "track", "--track", str(srt), "--rate", "1"
    )
    f = route.frames
    e, n = local_offsets_m(lon=f.lon, lat=f.lat, lon0=float(f.lon[0]), lat0=float(f.lat[0]))
    assert (
        500 < float(np.hypot(np.diff(e), np.diff(n)).sum()) < 800
    )  # the RTK flight is ~650 m long
    assert route.map.georef.bounds.contains(f.lon, f.lat).all()
