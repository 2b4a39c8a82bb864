"""Every real DJI SRT family: counts, first/last positions, heights and yaw, checked
against values read from the files with grep (see the table), not with the parser."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from mafs_tools.errors import FormatError
from mafs_tools.telemetry.srt import find_srt, parse_srt

DATA = Path(__file__).resolve().parents[2] / "data" / "srt"

# name: (records, first (lat, lon), last (lat, lon), first alt, last alt, first yaw, gimbal yaw, family)
EXPECTED = {
    "MAVIC3.srt": (
        12318,
        (3.41531, -3.37440),
        (3.41368, -3.37721),
        -2.4,
        3.6,
        None,
        None,
        "bracket",
    ),
    "air2s.srt": (
        17,
        (41.424724, 2.234156),
        (41.424730, 2.234102),
        0.0,
        0.1,
        None,
        None,
        "bracket",
    ),
    "m2zoom.SRT": (
        7113,
        (31.452012, 74.398751),
        (31.450438, 74.398905),
        0.0,
        264.541992 - 213.983002,
        None,
        None,
        "bracket",
    ),
    "mavic_air2.srt": (
        25,
        (41.420684, 2.162162),
        (41.420686, 2.162162),
        0.0,
        29.2 - 27.3,
        None,
        None,
        "bracket",
    ),
    "mavic_2pro_new.SRT": (
        8952,
        (-35.080155, -60.286702),
        (-35.077976, -60.314572),
        None,
        None,
        None,
        None,
        "bracket",
    ),
    "mavic_2_style.SRT": (
        468,
        (-20.2533, 149.0251),
        (-20.2532, 149.0251),
        None,
        None,
        None,
        None,
        "bracket",
    ),
    "mavic_mini.SRT": (
        117,
        (48.0771, -121.7458),
        (48.0775, -121.7476),
        200.70,
        200.80,
        None,
        None,
        "inline",
    ),
    "p4p_sample.SRT": (5, (47.4692, 8.2090), (47.4692, 8.2090), 45.60, 45.60, None, None, "inline"),
    "p4_rtk.SRT": (
        55,
        (-34.237922, -58.851745),
        (-34.232349, -58.849196),
        85.80,
        85.80,
        110.1,
        110.4,
        "inline",
    ),
    "mavic_pro.SRT": (
        468,
        (-20.2533, 149.0251),
        (-20.2532, 149.0251),
        1.9,
        0.0,
        None,
        None,
        "legacy",
    ),
    "old_format.SRT": (
        468,
        (-20.2533, 149.0251),
        (-20.2532, 149.0251),
        1.9,
        0.0,
        None,
        None,
        "legacy",
    ),
    "matrice_300.srt": (381, (36.6146, -6.1120), (36.6146, -6.1120), 0.3, 0.0, None, None, "m300"),
    "mix_p4rtk_mavic2pro.srt": (12, None, None, None, None, None, None, "bracket+inline"),
}


@pytest.fixture
def srt(tmp_path: Path):
    def unpack(name: str) -> Path:
        path = tmp_path / name
        path.write_bytes(gzip.decompress((DATA / f"{name}.gz").read_bytes()))
        return path

    return unpack


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_real_srt_files(srt, name: str) -> None:
    records, first, last, alt0, alt1, yaw0, gimbal0, family = EXPECTED[name]
    t = parse_srt(srt(name))
    assert len(t) == records
    assert t.source == f"dji-srt:{family}"
    assert np.all(np.diff(t.time_s) >= 0)
    if first is not None:
        assert (t.lat[0], t.lon[0]) == pytest.approx(first, abs=1e-9)
        assert (t.lat[-1], t.lon[-1]) == pytest.approx(last, abs=1e-9)
    if alt0 is None:
        assert first is None or np.isnan(t.alt_m).all()
    else:
        assert t.alt_m[0] == pytest.approx(alt0, abs=1e-6)
        assert t.alt_m[-1] == pytest.approx(alt1, abs=1e-6)
    if yaw0 is None and name != "mix_p4rtk_mavic2pro.srt":
        assert not t.has_yaw
    elif yaw0 is not None:
        assert t.yaw_deg[0] == pytest.approx(yaw0)
        assert t.gimbal_yaw_deg[0] == pytest.approx(gimbal0)
    assert not t.truncated


def test_time_comes_from_time_lines_or_timestamps(srt) -> None:
    mavic3 = parse_srt(srt("MAVIC3.srt"))
    assert mavic3.time_s[1] == pytest.approx(0.020)
    assert mavic3.time_s[-1] == pytest.approx(246.340)  # 00:04:06,340
    no_time_lines = parse_srt(srt("mavic_2_style.SRT"))  # only "2017.08.05 14:11:51,393,525"
    assert no_time_lines.time_s[1] == pytest.approx(1.0)
    assert no_time_lines.time_s[-1] == pytest.approx(468.0)


def test_mixed_file_keeps_both_families(srt) -> None:
    t = parse_srt(srt("mix_p4rtk_mavic2pro.srt"))
    assert np.isfinite(t.yaw_deg).sum() == 6  # the six P4 RTK records have F.PRY
    assert np.all(np.abs(t.lat + 34.65) < 0.01) and np.all(np.abs(t.lon + 59.41) < 0.01)
    # F.PRY yaw -75.0 becomes 285.0 clockwise from north.
    assert 285.0 in np.round(t.yaw_deg[np.isfinite(t.yaw_deg)], 1)


def test_truncated_file_is_clearly_partial(srt) -> None:
    t = parse_srt(srt("broken_incomplete.SRT"))
    assert t.truncated
    assert len(t) == 19  # 20 blocks, the last cut before its GPS line
    assert t.alt_m[0] == pytest.approx(20.1) and t.alt_m[-1] == pytest.approx(7.7)


def test_srt_without_gps_and_empty_files(srt, tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="no GPS positions"):
        parse_srt(srt("mavic_air.SRT"))
    empty = tmp_path / "empty.srt"
    empty.write_text("")
    with pytest.raises(FormatError, match="empty SRT"):
        parse_srt(empty)
    junk = tmp_path / "junk.srt"
    junk.write_text("hello\nworld\n")
    with pytest.raises(FormatError, match="no DJI telemetry"):
        parse_srt(junk)


def test_srt_found_beside_the_video_in_any_case(tmp_path: Path) -> None:
    (tmp_path / "DJI_0042.MP4").write_bytes(b"")
    assert find_srt(tmp_path / "DJI_0042.MP4") is None
    (tmp_path / "DJI_0042.SRT").write_text("x")
    assert find_srt(tmp_path / "DJI_0042.MP4") == tmp_path / "DJI_0042.SRT"
