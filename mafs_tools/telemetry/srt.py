"""DJI SRT telemetry subtitles, every known firmware family, parsed by field name.

Families (see ``docs/telemetry.md``):

* ``bracket`` (Mavic 3, Air 2/2S, Mavic 2, Mavic Air): ``[latitude: ..] [longitude: ..]
  [rel_alt: .. abs_alt: ..]`` or ``[altitude: ..]``; misspelt ``longtitude``; newer
  firmware adds ``[gb_yaw: .. gb_pitch: .. gb_roll: ..]`` and ``[drone_yaw: ..]``;
  ``mavic_2_style`` files have no ``-->`` time lines, only a timestamp per record.
* ``inline`` (Mini, Phantom 4 Pro/RTK): ``GPS (lon, lat, sats), D ..m, H ..m``, and on
  RTK models ``HOME (..)``, ``F.PRY (pitch°, roll°, yaw°)``, ``G.PRY (..)``.
* ``legacy`` (Mavic Pro, older Phantoms): ``HOME(lon,lat) date`` / ``GPS(lon,lat,sats)
  BAROMETER:..`` or ``Hb:.. Hs:..``.
* ``m300`` (Matrice 300): ``GPS(lat,lon,0.0M) BAROMETER:0.3M``: latitude first, told
  apart by the ``M`` unit on the third value.

Heights: ``rel_alt``, ``H``, ``BAROMETER`` or ``Hb`` are above the take-off point; a
file with only an absolute ``altitude`` gets heights relative to its first record (and
the absolute value in ``extra['abs_alt_m']``).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np

from mafs_tools.errors import FormatError, MissingFileError
from mafs_tools.telemetry.series import Telemetry, build_telemetry

_TIME_LINE = re.compile(r"^\s*(\d+):(\d+):(\d+)[,.](\d+)\s*-->\s*(\d+):(\d+):(\d+)[,.](\d+)\s*$")
_TAG = re.compile(r"<[^>]*>")
_BRACKET = re.compile(r"\[([^\[\]]*)\]")
_PAIR = re.compile(r"([A-Za-z_]+)\s*:\s*(-?\d+(?:\.\d+)?)")
_NUMBER = r"(-?\d+(?:\.\d+)?)"
_GPS = re.compile(rf"GPS\s*\(\s*{_NUMBER}\s*,\s*{_NUMBER}\s*,\s*{_NUMBER}\s*(M?)\s*\)")
_HOME = re.compile(rf"HOME\s*\(\s*{_NUMBER}\s*,\s*{_NUMBER}")
_PRY = re.compile(
    rf"\b([FG])\.PRY\s*\(\s*{_NUMBER}\s*°?\s*,\s*{_NUMBER}\s*°?\s*,\s*{_NUMBER}\s*°?\s*\)"
)
_SPACED = re.compile(rf"(?:^|[\s,])(D|H|H\.S|V\.S)\s+{_NUMBER}\s*m")
_BARO = re.compile(rf"BAROMETER\s*:\s*{_NUMBER}")
_HB = re.compile(rf"\bHb\s*:\s*{_NUMBER}")
_DATETIME = re.compile(
    r"(\d{4})[-.](\d{1,2})[-.](\d{1,2})\s+(\d{1,2}):(\d{2}):(\d{2})([.,][\d,]+)?"
)


@dataclass
class _Record:
    start_s: float | None = None
    clock: datetime | None = None
    fields: dict[str, float] = field(default_factory=dict)
    family: str = ""


def _seconds(h: str, m: str, s: str, frac: str) -> float:
    return int(h) * 3600 + int(m) * 60 + int(s) + int(frac) / 10 ** len(frac)


def _clock(match: re.Match[str]) -> datetime:
    year, month, day, hour, minute, second, fraction = match.groups()
    micro = 0
    if fraction:
        if fraction[0] == ".":
            micro = round(float("0" + fraction) * 1e6)
        else:  # ",ms,us[,...]" (DJI writes milliseconds, then microseconds)
            parts = [p for p in fraction[1:].split(",") if p]
            micro = int(parts[0][:3].ljust(3, "0")) * 1000 + (
                int(parts[1][:3]) if len(parts) > 1 else 0
            )
    return datetime(
        int(year), int(month), int(day), int(hour), int(minute), int(second), min(micro, 999_999)
    )


def _parse_text(text: str, record: _Record) -> None:
    f = record.fields
    for inside in _BRACKET.findall(text):
        for key, value in _PAIR.findall(inside):
            f[key.lower()] = float(value)
        record.family = record.family or "bracket"
    if "longtitude" in f:
        f["longitude"] = f.pop("longtitude")
    gps = _GPS.search(text)
    if gps:
        a, b, c, unit = gps.groups()
        if unit == "M":  # Matrice 300: GPS(lat, lon, altitude M)
            f["latitude"], f["longitude"] = float(a), float(b)
            record.family = "m300"
        else:  # GPS(lon, lat, satellites)
            f["longitude"], f["latitude"], f["satellites"] = float(a), float(b), float(c)
            record.family = record.family or ("inline" if _SPACED.search(text) else "legacy")
    home = _HOME.search(text)
    if home:
        f["home_longitude"], f["home_latitude"] = float(home.group(1)), float(home.group(2))
    for kind, pitch, roll, yaw in _PRY.findall(text):
        prefix = "drone" if kind == "F" else "gimbal"
        f[f"{prefix}_pitch"], f[f"{prefix}_roll"], f[f"{prefix}_yaw"] = (
            float(pitch),
            float(roll),
            float(yaw),
        )
    for key, value in _SPACED.findall(text):
        f[{"D": "distance", "H": "height", "H.S": "h_speed", "V.S": "v_speed"}[key]] = float(value)
    baro = _BARO.search(text)
    if baro:
        f["barometer"] = float(baro.group(1))
    hb = _HB.search(text)
    if hb:
        f["barometer"] = float(hb.group(1))
    clock = _DATETIME.search(text)
    if clock and record.clock is None:
        record.clock = _clock(clock)


def _blocks(text: str) -> list[list[str]]:
    blocks: list[list[str]] = []
    current: list[str] = []
    for line in text.splitlines():
        if line.strip():
            current.append(line.strip())
        elif current:
            blocks.append(current)
            current = []
    if current:
        blocks.append(current)
    return blocks


def parse_srt(path: str | os.PathLike[str]) -> Telemetry:
    """Read a DJI SRT file into a :class:`Telemetry`.

    Raises :class:`FormatError` for an empty file, a file without GPS positions, or text
    that is not SRT telemetry. A file cut inside its last record (the record lacks the
    position the others have) gives ``truncated=True`` without that record.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "SRT file")
    raw = path.read_bytes()
    text = raw.decode("utf-8-sig", errors="replace")
    blocks = _blocks(text)
    if not blocks:
        raise FormatError(f"{path}: empty SRT file")
    records: list[_Record] = []
    for number, block in enumerate(blocks, start=1):
        record = _Record()
        lines = list(block)
        if lines and lines[0].lstrip("\ufeff").isdigit():
            lines = lines[1:]
        if lines:
            time_match = _TIME_LINE.match(lines[0])
            if time_match:
                record.start_s = _seconds(*time_match.groups()[:4])
                lines = lines[1:]
        try:
            _parse_text(_TAG.sub(" ", " ".join(lines)), record)
        except ValueError as exc:
            raise FormatError(f"{path}: record {number}: invalid value ({exc})") from None
        records.append(record)
    if not any(r.fields or r.clock for r in records):
        raise FormatError(f"{path}: no DJI telemetry found (is this an SRT from a DJI drone?)")
    with_position = ["latitude" in r.fields and "longitude" in r.fields for r in records]
    if not any(with_position):
        raise FormatError(
            f"{path}: the SRT has no GPS positions (this drone records none); use --telemetry with a flight log"
        )
    truncated = not with_position[-1] and sum(with_position) >= 2
    if truncated:
        records = records[:-1]
    times = _record_times(path, records)
    return _to_telemetry(path, records, times, truncated)


def _record_times(path: Path, records: list[_Record]) -> np.ndarray:
    if all(r.start_s is not None for r in records):
        return np.array([r.start_s for r in records], dtype=np.float64)
    clocks = [r.clock for r in records if r.clock is not None]
    if len(clocks) == len(records):
        first = clocks[0]
        return np.array([(c - first).total_seconds() for c in clocks], dtype=np.float64)
    raise FormatError(f"{path}: records have neither '-->' time lines nor timestamps")


def _to_telemetry(
    path: Path, records: list[_Record], times: np.ndarray, truncated: bool
) -> Telemetry:
    def column(key: str) -> np.ndarray:
        return np.array([r.fields.get(key, math.nan) for r in records], dtype=np.float64)

    extra: dict[str, np.ndarray] = {}
    alt = np.full(len(records), math.nan)
    for key in ("rel_alt", "height", "barometer"):
        values = column(key)
        if np.isfinite(values).any():
            alt = values
            break
    else:
        absolute = column("altitude")
        if np.isfinite(absolute).any():
            extra["abs_alt_m"] = absolute
            alt = absolute - absolute[np.isfinite(absolute)][0]
    if np.isfinite(column("abs_alt")).any():
        extra["abs_alt_m"] = column("abs_alt")
    drone_yaw = column("drone_yaw")
    gimbal_yaw = column("gimbal_yaw")
    if not np.isfinite(gimbal_yaw).any():
        gimbal_yaw = column("gb_yaw")
    for name, key in (
        ("pitch_deg", "drone_pitch"),
        ("roll_deg", "drone_roll"),
        ("gimbal_pitch_deg", "gimbal_pitch"),
        ("h_speed_mps", "h_speed"),
        ("v_speed_mps", "v_speed"),
        ("home_distance_m", "distance"),
        ("frame_count", "framecnt"),
    ):
        values = column(key)
        if np.isfinite(values).any():
            extra[name] = values
    families = sorted({r.family for r in records if r.family})
    return build_telemetry(
        times,
        column("latitude"),
        column("longitude"),
        alt,
        source="dji-srt:" + "+".join(families or ["unknown"]),
        yaw_deg=drone_yaw,
        gimbal_yaw_deg=gimbal_yaw,
        extra=extra,
        truncated=truncated,
        name=str(path),
    )


def find_srt(video: str | os.PathLike[str]) -> Path | None:
    """The SRT beside ``video`` with the same stem, any case of ``.srt``."""
    video = Path(video)
    if not video.parent.is_dir():
        return None
    for candidate in sorted(video.parent.iterdir()):
        if (
            candidate.stem == video.stem
            and candidate.suffix.lower() == ".srt"
            and candidate.is_file()
        ):
            return candidate
    return None


def _srt_time(seconds: float) -> str:
    millis = round(seconds * 1000)
    h, rest = divmod(millis, 3_600_000)
    m, rest = divmod(rest, 60_000)
    s, ms = divmod(rest, 1000)
    return f"{h:02d}:{m:02d}:{s:02d},{ms:03d}"


def write_srt(
    path: str | os.PathLike[str],
    time_s: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    rel_alt_m: np.ndarray,
    gimbal_yaw_deg: np.ndarray | None = None,
    abs_alt_m: float = 0.0,
    start: datetime | None = None,
) -> Path:
    """Write a DJI Mavic 3 style SRT (``[latitude: ..] [longitude: ..] [rel_alt: ..]``,
    plus ``[gb_yaw: ..]`` when yaw is given), one record per entry of ``time_s``."""
    from datetime import timedelta

    from mafs_tools.dataset.atomic import atomic_write_text

    start = start or datetime(2024, 6, 1, 12, 0, 0)
    lines: list[str] = []
    for i, t in enumerate(time_s):
        end = time_s[i + 1] if i + 1 < len(time_s) else t + (t - time_s[i - 1] if i else 0.033)
        clock = start + timedelta(seconds=float(t))
        yaw = (
            ""
            if gimbal_yaw_deg is None
            else f" [gb_yaw: {gimbal_yaw_deg[i]:.1f} gb_pitch: -90.0 gb_roll: 0.0]"
        )
        lines += [
            str(i + 1),
            f"{_srt_time(float(t))} --> {_srt_time(float(end))}",
            f'<font size="28">FrameCnt: {i + 1}, DiffTime: {round((end - t) * 1000)}ms',
            clock.strftime("%Y-%m-%d %H:%M:%S.") + f"{clock.microsecond // 1000:03d}",
            f"[iso: 100] [shutter: 1/1000.0] [fnum: 2.8] [ev: 0] [latitude: {lat[i]:.7f}] "
            f"[longitude: {lon[i]:.7f}] [rel_alt: {rel_alt_m[i]:.3f} "
            f"abs_alt: {abs_alt_m + rel_alt_m[i]:.3f}]{yaw} </font>",
            "",
        ]
    return atomic_write_text(path, "\n".join(lines) + "\n")
