"""GIS files of a run, each read back with its own reader and compared to trajectory.csv."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import gpxpy
import numpy as np
import pytest

from localization.gis import KML_NAMESPACE, write_gis
from localization.trajectory import FrameEstimate
from mafs_tools.cli.main import main

TOLERANCE_DEG = 1e-7


def _trajectory(out: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    lat = np.array([float(r["lat"]) for r in rows])
    lon = np.array([float(r["lon"]) for r in rows])
    return [r["frame"] for r in rows], lat, lon


def _check_gis(out: Path) -> None:
    frames, lat, lon = _trajectory(out)
    assert len(frames) > 0
    # GeoJSON, with the json module: a LineString, then one Point per frame.
    collection = json.loads((out / "trajectory.geojson").read_text())
    assert collection["type"] == "FeatureCollection"
    line = collection["features"][0]
    assert line["geometry"]["type"] == "LineString"
    coords = np.array(line["geometry"]["coordinates"])
    assert np.abs(coords[:, 0] - lon).max() < TOLERANCE_DEG
    assert np.abs(coords[:, 1] - lat).max() < TOLERANCE_DEG
    points = collection["features"][1:]
    assert [p["properties"]["frame"] for p in points] == frames
    assert all(p["geometry"]["type"] == "Point" for p in points)
    point_coords = np.array([p["geometry"]["coordinates"] for p in points])
    assert np.abs(point_coords[:, 1] - lat).max() < TOLERANCE_DEG
    assert {"time_s", "alt_m", "yaw_deg", "converged", "spread_m"} <= set(points[0]["properties"])
    # GPX, with gpxpy.
    gpx = gpxpy.parse((out / "trajectory.gpx").read_text())
    track = gpx.tracks[0].segments[0].points
    assert [p.name for p in track] == frames
    assert np.abs(np.array([p.latitude for p in track]) - lat).max() < TOLERANCE_DEG
    assert np.abs(np.array([p.longitude for p in track]) - lon).max() < TOLERANCE_DEG
    # KML, with an XML parser.
    ns = {"k": KML_NAMESPACE}
    root = ET.parse(out / "trajectory.kml").getroot()
    text = root.find(".//k:LineString/k:coordinates", ns)
    assert text is not None and text.text is not None
    triples = np.array([[float(v) for v in t.split(",")] for t in text.text.split()])
    assert np.abs(triples[:, 0] - lon).max() < TOLERANCE_DEG
    assert np.abs(triples[:, 1] - lat).max() < TOLERANCE_DEG
    marks = root.findall(".//k:Folder/k:Placemark", ns)
    assert [m.findtext("k:name", namespaces=ns) for m in marks] == frames
    first = marks[0].findtext("k:Point/k:coordinates", namespaces=ns)
    assert first is not None
    assert float(first.split(",")[1]) == pytest.approx(lat[0], abs=TOLERANCE_DEG)


def test_localize_writes_gis_files_matching_the_trajectory(
    paper_route: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    args = ["localize", str(paper_route), "--masks", "--out", str(out), "--particles", "1500"]
    assert main([*args, "--quiet", "--max-frames", "8", "--no-plots"]) == 0
    _check_gis(out)
    # trajectory.csv never holds truth; scored.csv does.
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert "true" not in header and "error" not in header
    assert "true_lat" in (out / "scored.csv").read_text().splitlines()[0]


def test_gis_writers_keep_full_precision(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    lat = 60.1 + rng.random(6) * 1e-3
    lon = 24.9 + rng.random(6) * 1e-3
    estimates = [
        FrameEstimate(
            frame=f"{i:06d}.jpg",
            time_s=i * 2.0,
            lat=lat[i],
            lon=lon[i],
            alt_m=200.0,
            yaw_deg=10.0 * i,
            converged=i > 2,
            spread_m=5.0,
            particle_count=100,
            processing_s=0.1,
        )
        for i in range(6)
    ]
    write_gis(tmp_path, estimates, "t")
    gpx = gpxpy.parse((tmp_path / "trajectory.gpx").read_text())
    got = np.array([p.latitude for p in gpx.tracks[0].segments[0].points])
    assert np.abs(got - lat).max() < 1e-9
    assert gpx.tracks[0].segments[0].points[0].elevation == pytest.approx(200.0)
    points = json.loads((tmp_path / "trajectory.geojson").read_text())["features"][1:]
    assert [p["properties"]["converged"] for p in points] == [i > 2 for i in range(6)]
    assert np.abs(np.array([p["geometry"]["coordinates"][0] for p in points]) - lon).max() < 1e-12


def _estimate(i: int, **changes: object) -> FrameEstimate:
    values: dict[str, object] = {
        "frame": f"{i:06d}.jpg",
        "time_s": i * 2.0,
        "lat": 60.1 + i * 1e-4,
        "lon": 24.9 + i * 1e-4,
        "alt_m": 200.0,
        "yaw_deg": 10.0,
        "converged": False,
        "spread_m": 5.0,
        "particle_count": 100,
        "processing_s": 0.1,
    }
    return FrameEstimate(**{**values, **changes})  # type: ignore[arg-type]


NAN, INF = float("nan"), float("inf")
HOSTILE_TRACKS = {
    # name: (the run's name, the estimates, frames that keep a position)
    "NaN position (a NaN noise setting)": ("r", [_estimate(0), _estimate(1, lat=NAN, lon=NAN)], 1),
    "infinite latitude": ("r", [_estimate(0, lat=INF), _estimate(1)], 1),
    "NaN altitude, yaw and spread": (
        "r",
        [_estimate(0, alt_m=NAN, yaw_deg=NAN, spread_m=INF), _estimate(1)],
        2,
    ),
    "every frame NaN": ("r", [_estimate(i, lat=NAN, lon=NAN) for i in range(3)], 0),
    "BEL in the route name": ("bell\x07name: SWA-PF", [_estimate(0), _estimate(1)], 2),
    "every C0 control in a frame name": (
        "r",
        [_estimate(0, frame="".join(map(chr, range(32))) + ".jpg"), _estimate(1)],
        2,
    ),
    "non-UTF-8 file name (surrogate escape)": ("caf\udce9", [_estimate(0), _estimate(1)], 2),
}


@pytest.mark.parametrize(("name", "points", "kept"), HOSTILE_TRACKS.values(), ids=HOSTILE_TRACKS)
def test_gis_files_stay_valid_whatever_the_run_produced(
    tmp_path: Path, name: str, points: list[FrameEstimate], kept: int
) -> None:
    import xml.dom.minidom

    write_gis(tmp_path, points, name)
    for suffix in ("geojson", "gpx", "kml"):
        raw = (tmp_path / f"trajectory.{suffix}").read_bytes()
        text = raw.decode("utf-8")  # valid UTF-8
        assert "nan" not in text.lower().replace("name", "") and "inf" not in text.lower()
    collection = json.loads(
        (tmp_path / "trajectory.geojson").read_text(),
        parse_constant=lambda c: pytest.fail(f"bare {c} in GeoJSON"),
    )
    assert len(collection["features"][0]["geometry"]["coordinates"]) == kept
    assert len(collection["features"]) == 1 + len(points)  # every frame keeps its feature
    located = [f for f in collection["features"][1:] if f["geometry"] is not None]
    assert len(located) == kept
    for suffix in ("gpx", "kml"):  # well-formed XML (expat), whatever the names held
        xml.dom.minidom.parse(str(tmp_path / f"trajectory.{suffix}"))
    gpx = gpxpy.parse((tmp_path / "trajectory.gpx").read_text())
    assert len(gpx.tracks[0].segments[0].points) == kept
    assert gpx.tracks[0].name is not None and "\x07" not in gpx.tracks[0].name
