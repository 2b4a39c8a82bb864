"""``mafs extract PHOTO_DIR``: real survey photos (Seneca) and JPEG/TIFF photos written here
with real EXIF GPS and real DJI XMP packets (the values of two DJI M300 photos)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import ExifTags, Image

import mafs_tools.extract as extract_module
from mafs_tools.check import check_path
from mafs_tools.cli.main import main
from mafs_tools.extract import PhotoConfig, course_between, extract_photos
from mafs_tools.geo import local_offsets_m
from mafs_tools.photos import read_photo_meta

DATA = Path(__file__).resolve().parents[1] / "data" / "seneca"
SENECA_GROUND_ALT_M = 220.6
"""The shared data set's estimate of the ground's altitude (its README)."""

# The DJI XMP packet layout of DJI's cameras (rdf:Description attributes in the drone-dji
# namespace). Values: the two DJI M300 photos of wildnav's photo_metadata.csv (BSD-3-Clause,
# TIERS/wildnav; tests/data/wildnav/LICENSE).
DJI_XMP = """<?xpacket begin="\ufeff" id="W5M0MpCehiHzreSzNTczkc9d"?>
<x:xmpmeta xmlns:x="adobe:ns:meta/">
 <rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">
  <rdf:Description rdf:about="DJI Meta Data"
    xmlns:tiff="http://ns.adobe.com/tiff/1.0/"
    xmlns:exif="http://ns.adobe.com/exif/1.0/"
    xmlns:xmp="http://ns.adobe.com/xap/1.0/"
    xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/"
   tiff:Make="DJI"
   tiff:Model="ZH20T"
   drone-dji:AbsoluteAltitude="+152.11"
   drone-dji:RelativeAltitude="{rel}"
   drone-dji:GimbalRollDegree="{groll}"
   {gimbal_yaw}
   drone-dji:GimbalPitchDegree="{gpitch}"
   drone-dji:FlightRollDegree="{froll}"
   drone-dji:FlightYawDegree="{fyaw}"
   drone-dji:FlightPitchDegree="{fpitch}"/>
 </rdf:RDF>
</x:xmpmeta>
<?xpacket end="w"?>"""
M300 = [
    # lat, lon, RelativeAltitude, gimbal roll, yaw, pitch, flight roll, yaw, pitch
    (60.403241666666666, 22.462133333333334, "+119.98", "+0.00", "-4.70", "-90.30", "-8.50", "+1.60", "-11.00"),
    (60.40225833333333, 22.465155555555555, "+120.01", "+0.00", "-92.60", "-90.30", "-1.00", "-86.80", "-10.90"),
]  # fmt: skip


def _dms(value: float) -> tuple[float, float, float]:
    value = abs(value)
    degrees = math.floor(value)
    minutes = math.floor((value - degrees) * 60)
    return float(degrees), float(minutes), round((value - degrees - minutes / 60) * 3600, 6)


def _exif(
    lat: float | None,
    lon: float | None,
    *,
    taken: str,
    focal_35mm: int | None = 24,
    orientation: int = 1,
    img_direction: float | None = None,
    gps_alt: float | None = 152.11,
) -> Image.Exif:
    exif = Image.Exif()
    exif[ExifTags.Base.Model] = "ZH20T"
    exif[ExifTags.Base.Orientation] = orientation
    sub = exif.get_ifd(ExifTags.IFD.Exif)
    sub[ExifTags.Base.DateTimeOriginal] = taken
    if focal_35mm is not None:
        sub[ExifTags.Base.FocalLengthIn35mmFilm] = focal_35mm
    if lat is not None and lon is not None:
        gps = exif.get_ifd(ExifTags.IFD.GPSInfo)
        gps[ExifTags.GPS.GPSLatitudeRef] = "N" if lat >= 0 else "S"
        gps[ExifTags.GPS.GPSLatitude] = _dms(lat)
        gps[ExifTags.GPS.GPSLongitudeRef] = "E" if lon >= 0 else "W"
        gps[ExifTags.GPS.GPSLongitude] = _dms(lon)
        if gps_alt is not None:
            gps[ExifTags.GPS.GPSAltitudeRef] = 0
            gps[ExifTags.GPS.GPSAltitude] = gps_alt
        if img_direction is not None:
            gps[ExifTags.GPS.GPSImgDirectionRef] = "T"
            gps[ExifTags.GPS.GPSImgDirection] = img_direction
    return exif


def _xmp(row: tuple, gimbal_pitch: str | None = None, gimbal_yaw: bool = True) -> bytes:
    _lat, _lon, rel, groll, gyaw, gpitch, froll, fyaw, fpitch = row
    yaw_attribute = f'drone-dji:GimbalYawDegree="{gyaw}"' if gimbal_yaw else ""
    return DJI_XMP.format(
        rel=rel, groll=groll, gimbal_yaw=yaw_attribute, gpitch=gimbal_pitch or gpitch,
        froll=froll, fyaw=fyaw, fpitch=fpitch,
    ).encode("utf-8")  # fmt: skip


def _pattern(width: int, height: int) -> np.ndarray:
    """An image whose top-left quarter is red: shows where the upright top-left went."""
    rgb = np.full((height, width, 3), 90, dtype=np.uint8)
    rgb[: height // 2, : width // 2] = (220, 30, 30)
    return rgb


def _write_dji_jpeg(path: Path, rgb: np.ndarray, exif: Image.Exif, xmp: bytes | None) -> None:
    extra = {"xmp": xmp} if xmp is not None else {}
    Image.fromarray(rgb).save(path, "JPEG", quality=95, exif=exif, **extra)


@pytest.fixture
def dji_folder(tmp_path: Path) -> Path:
    """Four DJI-style photos: two with the M300 XMP (one of them stored rotated, EXIF
    orientation 6), one tilted 30 deg off nadir, one without GPS."""
    folder = tmp_path / "photos"
    folder.mkdir()
    (lat0, lon0, *_), (lat1, lon1, *_) = M300
    _write_dji_jpeg(
        folder / "DJI_0001.JPG", _pattern(160, 120),
        _exif(lat0, lon0, taken="2022:05:04 10:00:00"), _xmp(M300[0]),
    )  # fmt: skip
    # Stored portrait, to be turned 90 deg clockwise (orientation 6) to stand upright.
    upright = _pattern(160, 120)
    stored = np.rot90(upright, k=1).copy()  # 90 deg counter-clockwise
    _write_dji_jpeg(
        folder / "DJI_0002.JPG", stored,
        _exif(lat1, lon1, taken="2022:05:04 10:00:05", orientation=6), _xmp(M300[1]),
    )  # fmt: skip
    _write_dji_jpeg(
        folder / "DJI_0003.JPG", _pattern(160, 120),
        _exif(lat1, lon1 + 0.001, taken="2022:05:04 10:00:10"), _xmp(M300[1], "-60.00"),
    )  # fmt: skip
    _write_dji_jpeg(
        folder / "DJI_0004.JPG", _pattern(160, 120),
        _exif(None, None, taken="2022:05:04 10:00:15"), _xmp(M300[1]),
    )  # fmt: skip
    return folder


def _rows(route: Path) -> list[dict[str, str]]:
    with (route / "route" / "telemetry.csv").open(encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def test_dji_photos_take_height_heading_and_tilt_from_the_xmp(dji_folder: Path, tmp_path: Path):
    out = tmp_path / "route"
    assert main(["extract", str(dji_folder), "--out", str(out), "--quiet"]) == 0
    rows = _rows(out)
    assert [r["frame"] for r in rows] == ["DJI_0001.jpg", "DJI_0002.jpg"]
    assert [float(r["alt_m"]) for r in rows] == [119.98, 120.01]
    # GimbalYawDegree -4.70 and -92.60, clockwise from north in [0, 360).
    assert [float(r["yaw_deg"]) for r in rows] == pytest.approx([355.3, 267.4])
    assert {r["yaw_source"] for r in rows} == {"gimbal"}
    assert [float(r["gimbal_pitch_deg"]) for r in rows] == [-90.3, -90.3]
    for row, (lat, lon, *_rest) in zip(rows, M300, strict=True):
        assert float(row["lat"]) == pytest.approx(lat, abs=1e-8)
        assert float(row["lon"]) == pytest.approx(lon, abs=1e-8)
    assert float(rows[1]["time_s"]) == 5.0
    record = json.loads((out / "route" / "extract.json").read_text())["report"]
    assert record["no_gps"] == ["DJI_0004.JPG"]
    assert record["tilted"] == [{"photo": "DJI_0003.JPG", "tilt_deg": 30.0}]
    assert record["height_sources"] == {"xmp RelativeAltitude": 2}
    camera = json.loads((out / "route" / "camera.json").read_text())
    # 24 mm equivalent on a 4:3 frame: 34.6 mm of the 43.3 mm diagonal across the width.
    assert camera["hfov_deg"] == pytest.approx(
        2 * math.degrees(math.atan(43.267 * 0.8 / 48)), abs=0.01
    )
    assert (camera["width"], camera["height"]) == (160, 120)
    assert check_path(out).errors == 0


def test_exif_orientation_is_applied_to_the_pixels(dji_folder: Path, tmp_path: Path):
    out = tmp_path / "route"
    assert main(["extract", str(dji_folder), "--out", str(out), "--quiet"]) == 0
    for name in ("DJI_0001.jpg", "DJI_0002.jpg"):
        rgb = np.asarray(Image.open(out / "route" / name).convert("RGB"), dtype=np.int32)
        assert rgb.shape == (120, 160, 3)
        assert rgb[10, 10, 0] > 180 and rgb[10, 10, 1] < 80  # red at the upright top-left
        assert rgb[110, 150, 0] < 120  # grey at the bottom-right


def test_flight_yaw_then_image_direction_then_the_course(tmp_path: Path):
    folder = tmp_path / "photos"
    folder.mkdir()
    lat0, lon0 = M300[0][:2]
    rgb = _pattern(160, 120)
    # Flight yaw only (no gimbal yaw in the XMP): -86.80 -> 273.2.
    _write_dji_jpeg(
        folder / "a.jpg", rgb, _exif(lat0, lon0, taken="2022:05:04 10:00:00"),
        _xmp(M300[1], gimbal_yaw=False),
    )  # fmt: skip
    # No XMP: EXIF GPSImgDirection.
    _write_dji_jpeg(
        folder / "b.jpg", rgb,
        _exif(lat0 + 0.0003, lon0, taken="2022:05:04 10:00:02", img_direction=12.5), None,
    )  # fmt: skip
    # Nothing: the course from b to the last photo, then from c to itself's predecessor.
    _write_dji_jpeg(
        folder / "c.jpg", rgb, _exif(lat0 + 0.0006, lon0, taken="2022:05:04 10:00:04"), None
    )
    _write_dji_jpeg(
        folder / "d.jpg",
        rgb,
        _exif(lat0 + 0.0006, lon0 + 0.0006, taken="2022:05:04 10:00:06"),
        None,
    )
    out = tmp_path / "route"
    code = main(["extract", str(folder), "--out", str(out), "--altitude", "80", "--quiet"])
    assert code == 0
    rows = _rows(out)
    assert [r["yaw_source"] for r in rows] == ["drone", "exif_direction", "track", "track"]
    assert float(rows[0]["yaw_deg"]) == pytest.approx(273.2)
    assert float(rows[1]["yaw_deg"]) == pytest.approx(12.5)
    compass = [r["compass_yaw_deg"] for r in rows]  # the images' headings, not the courses
    assert [float(c) for c in compass[:2]] == pytest.approx([273.2, 12.5])
    assert compass[2:] == ["", ""]
    east, north = local_offsets_m(
        lon=np.array([lon0, lon0 + 0.0006]), lat=np.array([lat0 + 0.0003, lat0 + 0.0006]),
        lon0=lon0, lat0=lat0,
    )  # fmt: skip
    b_to_d = math.degrees(math.atan2(east[1] - east[0], north[1] - north[0]))
    assert float(rows[2]["yaw_deg"]) == pytest.approx(b_to_d, abs=0.01)  # b -> d, through c
    assert float(rows[3]["yaw_deg"]) == pytest.approx(90.0, abs=0.01)  # c -> d: due east
    assert {float(r["alt_m"]) for r in rows} == {80.0}


def test_course_between_is_undefined_for_photos_that_do_not_move():
    lat = np.array([60.0, 60.0, 60.0001])
    lon = np.array([22.0, 22.0, 22.0])
    course = course_between(lat, lon)
    assert math.isnan(course[0])  # the first two photos are at one place
    assert course[1] == pytest.approx(0.0, abs=1e-6) and course[2] == pytest.approx(0.0, abs=1e-6)


def test_tiff_photos_with_exif_and_xmp_are_read(tmp_path: Path):
    folder = tmp_path / "photos"
    folder.mkdir()
    for i, row in enumerate(M300):
        exif = _exif(row[0], row[1], taken=f"2022:05:04 10:00:0{5 * i}")
        exif[0x02BC] = _xmp(row)  # TIFF tag 700: XMP packet
        Image.fromarray(_pattern(160, 120)).save(folder / f"p{i}.tif", exif=exif.tobytes())
    meta = read_photo_meta(folder / "p1.tif")
    assert (meta.relative_alt_m, meta.yaw_deg, meta.yaw_source) == (120.01, 267.4, "gimbal")
    out = tmp_path / "route"
    assert main(["extract", str(folder), "--out", str(out), "--quiet"]) == 0
    assert [r["frame"] for r in _rows(out)] == ["p0.jpg", "p1.jpg"]


def test_seneca_survey_photos_become_a_route(tmp_path: Path):
    out = tmp_path / "seneca"
    args = ["extract", str(DATA / "images"), "--out", str(out), "--quiet"]
    assert main([*args, "--ground-alt", str(SENECA_GROUND_ALT_M), "--resize", "200"]) == 0
    rows = _rows(out)
    with (DATA / "telemetry.csv").open(encoding="utf-8") as handle:
        source = list(csv.DictReader(handle))
    assert [r["frame"] for r in rows] == [s["frame"] for s in source]
    for row, expected in zip(rows, source, strict=True):
        assert float(row["lat"]) == pytest.approx(float(expected["lat"]), abs=1e-7)
        assert float(row["lon"]) == pytest.approx(float(expected["lon"]), abs=1e-7)
        assert float(row["alt_m"]) == pytest.approx(float(expected["alt_m"]), abs=0.06)
        assert float(row["yaw_deg"]) == pytest.approx(float(expected["gps_track_deg"]), abs=0.06)
        assert float(row["time_s"]) == float(expected["time_s"]) - 180.0
        assert row["yaw_source"] == "gps_track"
    camera = json.loads((out / "route" / "camera.json").read_text())
    # 4.3 mm on 4000 px / 16393.4 px per inch = 6.197 mm of sensor: 71.56 deg.
    assert camera == {
        "model": "Canon PowerShot ELPH 300 HS", "width": 200, "height": 150, "hfov_deg": 71.557
    }  # fmt: skip
    assert Image.open(out / "route" / "IMG_0474.jpg").size == (200, 150)
    assert check_path(out).errors == 0


def test_photos_without_a_height_name_the_option_to_give(tmp_path: Path, capsys):
    code = main(["extract", str(DATA / "images"), "--out", str(tmp_path / "r"), "--quiet"])
    assert code == 2
    message = capsys.readouterr().err.strip()
    assert "IMG_0474.jpg" in message and "--ground-alt" in message and "--altitude" in message
    assert len(message.splitlines()) == 1
    assert not (tmp_path / "r" / "route").exists()


def test_hfov_and_camera_override_the_exif(tmp_path: Path):
    args = ["extract", str(DATA / "images"), "--ground-alt", "220.6", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "a"), "--hfov", "65"]) == 0
    assert json.loads((tmp_path / "a" / "route" / "camera.json").read_text())["hfov_deg"] == 65
    assert main([*args, "--out", str(tmp_path / "b"), "--camera", "phantom4"]) == 0
    camera = json.loads((tmp_path / "b" / "route" / "camera.json").read_text())
    assert camera["model"] == "DJI Phantom 4" and camera["hfov_deg"] == pytest.approx(83.97)


def test_video_options_are_refused_for_a_photo_folder(tmp_path: Path, capsys):
    code = main(["extract", str(DATA / "images"), "--out", str(tmp_path / "r"), "--every-s", "2"])
    assert code == 2
    assert "--every-s" in capsys.readouterr().err


def test_an_interrupted_photo_extraction_resumes(tmp_path: Path, monkeypatch):
    out = tmp_path / "route"
    config = PhotoConfig(ground_alt_m=SENECA_GROUND_ALT_M)
    decode = extract_module._photo_rgb
    calls: list[Path] = []

    def interrupted(path: Path, size: tuple[int, int]) -> np.ndarray:
        calls.append(path)
        if len(calls) == 5:
            raise KeyboardInterrupt  # Ctrl-C while decoding the fifth photo
        return decode(path, size)

    monkeypatch.setattr(extract_module, "_photo_rgb", interrupted)
    with pytest.raises(KeyboardInterrupt):
        extract_photos(DATA / "images", out, config, progress=False)
    assert not (out / "route").exists() and not (out / "manifest.json").exists()
    monkeypatch.setattr(extract_module, "_photo_rgb", decode)
    _, report = extract_photos(DATA / "images", out, config, progress=False)
    assert (report.kept, report.reused) == (6, 4)
    assert (out / "manifest.json").is_file() and check_path(out).errors == 0


def test_a_malformed_xmp_packet_is_one_line_naming_the_photo(tmp_path: Path, capsys):
    folder = tmp_path / "photos"
    folder.mkdir()
    lat, lon = M300[0][:2]
    bomb = b'<?xml version="1.0"?><!DOCTYPE x [<!ENTITY a "aaaa">]><x>&a;</x>'
    _write_dji_jpeg(
        folder / "bad.jpg", _pattern(160, 120), _exif(lat, lon, taken="2022:05:04 10:00:00"), bomb
    )
    code = main(["extract", str(folder), "--out", str(tmp_path / "r"), "--quiet"])
    message = capsys.readouterr().err.strip()
    assert code == 2 and "bad.jpg" in message and "XMP" in message
    assert len(message.splitlines()) == 1
