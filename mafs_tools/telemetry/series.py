"""One telemetry time series, whatever file it came from, and interpolation at frame times.

Positions are interpolated in a local metric frame (east/north metres around the first
record), yaw on the circle (359 -> 1 degree goes through 0, not 180), altitude linearly.
Nothing is extrapolated: times outside the records are reported, not invented.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mafs_tools.errors import FormatError
from mafs_tools.geo import local_offsets_m, offsets_to_lonlat, wrap_degrees

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Telemetry:
    """(N,) records sorted by time. Missing quantities are NaN.

    ``time_s``: seconds on the video's clock; ``lat``/``lon``: WGS84 degrees; ``alt_m``:
    height above the take-off point; ``yaw_deg``: heading of the drone (clockwise from
    north); ``gimbal_yaw_deg``: heading of the camera when the file has it; ``extra``:
    other numeric fields by name (``abs_alt_m``, ``pitch_deg``, ``speed_mps``, ...).
    """

    time_s: FloatArray
    lat: FloatArray
    lon: FloatArray
    alt_m: FloatArray
    yaw_deg: FloatArray
    gimbal_yaw_deg: FloatArray
    source: str
    """Which parser read it, e.g. 'dji-srt:bracket' or 'airdata-csv'."""
    extra: Mapping[str, FloatArray] = field(default_factory=dict)
    truncated: bool = False
    """The file ended inside a record; the incomplete record was dropped."""

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def has_yaw(self) -> bool:
        return bool(np.isfinite(self.yaw_deg).any() or np.isfinite(self.gimbal_yaw_deg).any())

    @property
    def camera_yaw_deg(self) -> FloatArray:
        """The camera's heading: gimbal yaw where known, else the drone's yaw."""
        return np.where(np.isfinite(self.gimbal_yaw_deg), self.gimbal_yaw_deg, self.yaw_deg)

    def shifted(self, seconds: float) -> Telemetry:
        """The same records on a clock shifted by ``seconds`` (a flight log vs the video)."""
        return replace(self, time_s=self.time_s + seconds)


def build_telemetry(
    time_s: ArrayLike,
    lat: ArrayLike,
    lon: ArrayLike,
    alt_m: ArrayLike,
    source: str,
    yaw_deg: ArrayLike | None = None,
    gimbal_yaw_deg: ArrayLike | None = None,
    extra: Mapping[str, ArrayLike] | None = None,
    truncated: bool = False,
    name: str = "telemetry",
) -> Telemetry:
    """Validate and sort records into a :class:`Telemetry`; drops records without a position.

    Raises :class:`FormatError` (naming ``name``) when no record has a position.
    """
    t = np.asarray(time_s, dtype=np.float64)
    n = len(t)

    def column(values: ArrayLike | None) -> FloatArray:
        if values is None:
            return np.full(n, np.nan)
        array = np.asarray(values, dtype=np.float64)
        if array.shape != (n,):
            raise FormatError(f"{name}: a column has {array.shape} values for {n} records")
        return array

    lat_a, lon_a = column(lat), column(lon)
    has_position = np.isfinite(lat_a) & np.isfinite(lon_a) & np.isfinite(t)
    # DJI writes 0,0 before the GPS has a fix.
    has_position &= ~((lat_a == 0) & (lon_a == 0))
    if not has_position.any():
        raise FormatError(
            f"{name}: no GPS positions in {n} records; this file cannot georeference frames"
        )
    if np.any(np.abs(lat_a[has_position]) > 90) or np.any(np.abs(lon_a[has_position]) > 180):
        raise FormatError(
            f"{name}: positions outside the globe (are latitude and longitude swapped?)"
        )
    order = np.argsort(t[has_position], kind="stable")
    keep = np.flatnonzero(has_position)[order]
    extras = {k: column(v)[keep] for k, v in (extra or {}).items()}
    yaw = column(yaw_deg)[keep]
    gimbal = column(gimbal_yaw_deg)[keep]
    return Telemetry(
        t[keep],
        lat_a[keep],
        lon_a[keep],
        column(alt_m)[keep],
        np.where(np.isfinite(yaw), wrap_degrees(yaw), np.nan),
        np.where(np.isfinite(gimbal), wrap_degrees(gimbal), np.nan),
        source,
        extras,
        truncated,
    )


def _interp_circular(times: FloatArray, t: FloatArray, angles: FloatArray) -> FloatArray:
    valid = np.isfinite(angles)
    if valid.sum() < 1:
        return np.full(len(times), np.nan)
    unwrapped = np.degrees(np.unwrap(np.radians(angles[valid])))
    return wrap_degrees(np.interp(times, t[valid], unwrapped))


@dataclass(frozen=True)
class Interpolated:
    """Telemetry at requested times; ``inside`` says which times the records cover."""

    inside: NDArray[np.bool_]
    lat: FloatArray
    lon: FloatArray
    alt_m: FloatArray
    yaw_deg: FloatArray
    gimbal_yaw_deg: FloatArray
    extra: dict[str, FloatArray]


def interpolate(telemetry: Telemetry, times: ArrayLike) -> Interpolated:
    """Values at ``times`` (s, the video clock); times outside the records get NaN."""
    times = np.asarray(times, dtype=np.float64)
    t = telemetry.time_s
    inside = (times >= t[0]) & (times <= t[-1]) if len(t) else np.zeros(len(times), bool)
    lon0, lat0 = float(telemetry.lon[0]), float(telemetry.lat[0])
    east, north = local_offsets_m(lon=telemetry.lon, lat=telemetry.lat, lon0=lon0, lat0=lat0)
    if len(t) == 1:
        e_i, n_i = np.full(len(times), east[0]), np.full(len(times), north[0])
    else:
        e_i, n_i = np.interp(times, t, east), np.interp(times, t, north)
    lon, lat = offsets_to_lonlat(e_i, n_i, lon0=lon0, lat0=lat0)

    def linear(values: FloatArray) -> FloatArray:
        valid = np.isfinite(values)
        if not valid.any():
            return np.full(len(times), np.nan)
        return np.interp(times, t[valid], values[valid])

    nan = np.where(inside, 1.0, np.nan)
    return Interpolated(
        inside,
        lat * nan,
        lon * nan,
        linear(telemetry.alt_m) * nan,
        _interp_circular(times, t, telemetry.yaw_deg) * nan,
        _interp_circular(times, t, telemetry.gimbal_yaw_deg) * nan,
        {k: linear(v) * nan for k, v in telemetry.extra.items()},
    )


def track_heading(
    telemetry: Telemetry, smooth_s: float = 2.0, min_speed_mps: float = 1.0
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Heading of the ground track per record (deg) and whether it is defined there.

    Positions are smoothed over ``smooth_s``; below ``min_speed_mps`` (hovering) the
    heading is undefined and the last defined value is carried (flagged False).
    """
    from scipy.ndimage import gaussian_filter1d

    t = telemetry.time_s
    east, north = local_offsets_m(
        lon=telemetry.lon,
        lat=telemetry.lat,
        lon0=float(telemetry.lon[0]),
        lat0=float(telemetry.lat[0]),
    )
    if len(t) < 2:
        return np.full(len(t), np.nan), np.zeros(len(t), bool)
    dt = float(np.median(np.diff(t))) or 1.0
    sigma = max(smooth_s / dt, 0.5)
    east_s, north_s = gaussian_filter1d(east, sigma), gaussian_filter1d(north, sigma)
    ve, vn = np.gradient(east_s, t), np.gradient(north_s, t)
    speed = np.hypot(ve, vn)
    heading = wrap_degrees(np.degrees(np.arctan2(ve, vn)))
    defined = speed >= min_speed_mps
    carried = heading.copy()
    last = math.nan
    first_defined = np.flatnonzero(defined)
    if len(first_defined):
        last = heading[first_defined[0]]
    for i in range(len(t)):
        if defined[i]:
            last = heading[i]
        carried[i] = last
    return carried, defined


def merge_yaw(primary: Telemetry, yaw_source: Telemetry) -> Telemetry:
    """``primary`` with drone and gimbal yaw interpolated (on the circle) from ``yaw_source``
    at its record times (both on the video clock). Records outside ``yaw_source`` get NaN."""
    t = primary.time_s
    inside = (t >= yaw_source.time_s[0]) & (t <= yaw_source.time_s[-1])
    nan = np.where(inside, 1.0, np.nan)
    return replace(
        primary,
        yaw_deg=_interp_circular(t, yaw_source.time_s, yaw_source.yaw_deg) * nan,
        gimbal_yaw_deg=_interp_circular(t, yaw_source.time_s, yaw_source.gimbal_yaw_deg) * nan,
        source=f"{primary.source}+yaw:{yaw_source.source}",
    )
