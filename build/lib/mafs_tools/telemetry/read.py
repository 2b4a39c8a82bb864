"""Pick the parser for a telemetry file by its format."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from mafs_tools.errors import FormatError, MissingFileError
from mafs_tools.telemetry.flightlog import parse_flight_log
from mafs_tools.telemetry.series import Telemetry
from mafs_tools.telemetry.srt import parse_srt


def read_telemetry(
    path: str | os.PathLike[str],
    columns: Mapping[str, str] | None = None,
    time_offset_s: float | None = None,
) -> Telemetry:
    """A DJI SRT (``.srt``, any case) or a flight-log CSV (``.csv``)."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "telemetry file")
    suffix = path.suffix.lower()
    if suffix == ".srt":
        telemetry = parse_srt(path)
        return telemetry.shifted(-time_offset_s) if time_offset_s else telemetry
    if suffix == ".csv":
        return parse_flight_log(path, columns, time_offset_s)
    raise FormatError(
        f"{path}: unknown telemetry format {suffix or '(no extension)'!r}: use a DJI .SRT or a flight-log .csv"
    )
