"""Telemetry: DJI SRT subtitles and flight-log CSVs, as one :class:`Telemetry` series."""

from mafs_tools.telemetry.series import Interpolated, Telemetry, interpolate, track_heading

__all__ = ["Interpolated", "Telemetry", "interpolate", "track_heading"]
