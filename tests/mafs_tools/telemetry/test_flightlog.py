from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mafs_tools.errors import FormatError
from mafs_tools.telemetry.flightlog import parse_column_mapping, parse_flight_log
from mafs_tools.telemetry.series import build_telemetry, interpolate, merge_yaw, track_heading
from mafs_tools.telemetry.srt import parse_srt

AIRDATA_HEADER = (
    "time(millisecond),datetime(utc),latitude,longitude,height_above_takeoff(feet),"
    " compass_heading(degrees),gimbal_heading(degrees),isVideo"
)


def write_airdata(path: Path, video_starts_ms: int = 2000) -> None:
    rows = [AIRDATA_HEADER]
    for i in range(60):
        ms = i * 100
        rows.append(
            f"{ms},2024-06-01 12:00:{ms // 1000:02d},{60.17 + i * 1e-5:.7f},{24.94:.7f},"
            f"{100 + i:.1f},{(350 + i) % 360:.1f},{(352 + i) % 360:.1f},{int(ms >= video_starts_ms)}"
        )
    path.write_text("\n".join(rows) + "\n")


def test_airdata_log_units_and_video_start(tmp_path: Path) -> None:
    path = tmp_path / "flight.csv"
    write_airdata(path)
    t = parse_flight_log(path)
    assert t.source == "airdata-csv"
    assert t.time_s[20] == pytest.approx(0.0)  # the isVideo rising edge is the video's t = 0
    assert t.alt_m[0] == pytest.approx(100 * 0.3048)
    assert t.yaw_deg[0] == pytest.approx(350.0)  # read from " compass_heading(degrees)"
    assert t.gimbal_yaw_deg[15] == pytest.approx(7.0)
    shifted = parse_flight_log(path, time_offset_s=1.0)
    assert shifted.time_s[10] == pytest.approx(0.0)


def test_generic_csv_with_a_mapping(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    path.write_text("t,Lat,Lon,h,hdg\n0,60.0,24.0,50,10\n1,60.0001,24.0,51,20\n")
    t = parse_flight_log(path, parse_column_mapping("time_s=t,lat=Lat,lon=Lon,alt_m=h,yaw_deg=hdg"))
    assert t.source == "flight-log-csv" and len(t) == 2 and t.yaw_deg[1] == 20.0
    with pytest.raises(FormatError, match="use QUANTITY=COLUMN"):
        parse_column_mapping("speed=v")
    with pytest.raises(FormatError, match="missing columns"):
        parse_flight_log(path)  # not an Airdata export


def test_yaw_interpolates_on_the_circle() -> None:
    t = build_telemetry([0, 1], [60, 60], [24, 24.001], [100, 110], "test", yaw_deg=[359.0, 3.0])
    mid = interpolate(t, [0.5, 2.0])
    assert mid.yaw_deg[0] == pytest.approx(1.0)
    assert mid.alt_m[0] == pytest.approx(105.0)
    assert not mid.inside[1] and np.isnan(mid.lat[1])  # never extrapolated


def test_track_heading_and_hover() -> None:
    n = 40
    lat = np.r_[60 + np.arange(20) * 1e-4, np.full(20, 60 + 19e-4)]  # north, then hover
    t = build_telemetry(np.arange(n, dtype=float), lat, np.full(n, 24.0), np.full(n, 50.0), "test")
    heading, defined = track_heading(t)
    assert np.all(np.abs(((heading[:15] + 180) % 360) - 180) < 1)  # due north
    assert defined[:15].all() and not defined[-5:].any()
    assert heading[-1] == pytest.approx(heading[10], abs=1)  # carried while hovering


def test_newer_firmware_fields_and_merged_yaw(tmp_path: Path) -> None:
    srt = tmp_path / "new.srt"
    srt.write_text(
        '1\n00:00:00,000 --> 00:00:00,033\n<font size="28">FrameCnt: 1, DiffTime: 33ms\n'
        "2024-01-01 10:00:00.000\n[latitude: 60.1] [longitude: 24.9] [rel_alt: 80.0 abs_alt: 95.0] "
        "[gb_yaw: -15.0 gb_pitch: -90.0 gb_roll: 0.0] [drone_yaw: -20.5] </font>\n\n"
        '2\n00:00:00,033 --> 00:00:00,066\n<font size="28">FrameCnt: 2, DiffTime: 33ms\n'
        "2024-01-01 10:00:00.033\n[latitude: 60.1001] [longitude: 24.9] [rel_alt: 80.5 abs_alt: 95.5] "
        "[gb_yaw: -14.0 gb_pitch: -90.0 gb_roll: 0.0] [drone_yaw: -19.5] </font>\n"
    )
    t = parse_srt(srt)
    assert t.gimbal_yaw_deg[0] == pytest.approx(345.0)
    assert t.yaw_deg[1] == pytest.approx(340.5)
    assert t.extra["abs_alt_m"][1] == pytest.approx(95.5)
    log = build_telemetry(
        [-1, 1], [60, 60], [24, 24], [0, 0], "log", yaw_deg=[10, 20], gimbal_yaw_deg=[12, 22]
    )
    merged = merge_yaw(t, log)
    assert merged.yaw_deg[0] == pytest.approx(15.0) and merged.gimbal_yaw_deg[0] == pytest.approx(
        17.0
    )
    assert merged.source.endswith("+yaw:log")
