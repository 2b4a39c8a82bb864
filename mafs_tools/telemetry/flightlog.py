"""Flight-log CSVs: the Airdata export, or any CSV with a column mapping.

Airdata columns (names as exported, some with a leading space): ``time(millisecond)``,
``latitude``, ``longitude``, ``height_above_takeoff(feet)``, `` compass_heading(degrees)``,
``gimbal_heading(degrees)``, ``isVideo``. The log's clock starts at power-on; the video's
at the first ``isVideo`` = 1 row (its rising edge), or wherever ``time_offset_s`` says.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mafs_tools.errors import FormatError, MissingFileError
from mafs_tools.telemetry.series import Telemetry, build_telemetry

FEET = 0.3048

AIRDATA_COLUMNS: dict[str, str] = {
    "time_ms": "time(millisecond)",
    "lat": "latitude",
    "lon": "longitude",
    "alt_ft": "height_above_takeoff(feet)",
    "yaw_deg": "compass_heading(degrees)",
    "gimbal_yaw_deg": "gimbal_heading(degrees)",
    "is_video": "isVideo",
}
"""Our quantity -> Airdata column (compared after stripping spaces)."""

QUANTITIES = (
    "time_s",
    "time_ms",
    "lat",
    "lon",
    "alt_m",
    "alt_ft",
    "yaw_deg",
    "gimbal_yaw_deg",
    "is_video",
)


def parse_column_mapping(text: str) -> dict[str, str]:
    """``time_s=t,lat=Lat,lon=Lon,alt_m=h`` -> mapping; raises FormatError when malformed."""
    mapping: dict[str, str] = {}
    for item in filter(None, (p.strip() for p in text.split(","))):
        key, sep, column = item.partition("=")
        if not sep or key not in QUANTITIES:
            raise FormatError(
                f"column mapping {item!r}: use QUANTITY=COLUMN with QUANTITY in {', '.join(QUANTITIES)}"
            )
        mapping[key] = column.strip()
    return mapping


def _number(cell: str) -> float:
    cell = cell.strip()
    try:
        return float(cell) if cell else np.nan
    except ValueError:
        return 1.0 if cell.lower() == "true" else 0.0 if cell.lower() == "false" else np.nan


def _column_index(path: Path, header: list[str], mapping: dict[str, str]) -> dict[str, int]:
    """Quantity -> column index of the ``mapping``'s columns found in ``header``; a log
    without lat, lon and a time column is a :class:`FormatError`."""
    index: dict[str, int] = {}
    for quantity, column in mapping.items():
        if column.strip() in header:
            index[quantity] = header.index(column.strip())
    missing = [q for q in ("lat", "lon") if q not in index]
    if missing or not ({"time_s", "time_ms"} & set(index)):
        wanted = [
            mapping.get(q, q) for q in (*missing, "time_s" if "time_s" in mapping else "time_ms")
        ]
        raise FormatError(
            f"{path}: not a known flight log: missing columns {', '.join(wanted)} "
            "(an Airdata CSV, or pass --columns time_s=..,lat=..,lon=..)"
        )
    return index


def parse_flight_log(
    path: str | os.PathLike[str],
    columns: Mapping[str, str] | None = None,
    time_offset_s: float | None = None,
) -> Telemetry:
    """Read a flight-log CSV (Airdata unless ``columns`` maps quantities to columns).

    Times are put on the video's clock: minus ``time_offset_s`` when given, else minus
    the time of the ``isVideo`` rising edge when the log has one.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "flight log")
    text = path.read_text(encoding="utf-8-sig", errors="replace")
    rows = list(csv.reader(io.StringIO(text)))
    if len(rows) < 2:
        raise FormatError(f"{path}: empty flight log (no data rows)")
    header = [h.strip() for h in rows[0]]
    index = _column_index(path, header, dict(columns) if columns else dict(AIRDATA_COLUMNS))
    data = np.array(
        [
            [_number(row[i]) if i < len(row) else np.nan for i in range(len(header))]
            for row in rows[1:]
            if row
        ],
        dtype=np.float64,
    )

    def col(quantity: str) -> NDArray[np.float64] | None:
        return data[:, index[quantity]] if quantity in index else None

    def required(quantity: str) -> NDArray[np.float64]:
        return data[:, index[quantity]]  # present: checked above

    time_s = required("time_s") if "time_s" in index else required("time_ms") / 1000.0
    if "alt_m" in index:
        alt = required("alt_m")
    elif "alt_ft" in index:
        alt = required("alt_ft") * FEET
    else:
        alt = np.full(len(data), np.nan)
    is_video = col("is_video")
    offset = time_offset_s
    if offset is None and is_video is not None:
        recording = np.flatnonzero(np.nan_to_num(is_video) > 0.5)
        if len(recording):
            offset = float(time_s[recording[0]])
    source = "airdata-csv" if not columns else "flight-log-csv"
    telemetry = build_telemetry(
        time_s, required("lat"), required("lon"), alt, source,
        yaw_deg=col("yaw_deg"), gimbal_yaw_deg=col("gimbal_yaw_deg"), name=str(path),
    )  # fmt: skip
    return telemetry.shifted(-offset) if offset else telemetry
