"""Physical limits of a UAV's telemetry, and the checks every reader of it shares.

A value outside them is a glitch or a forged record, not a flight: ``mafs extract``
refuses such telemetry before decoding, ``mafs check`` reports it per row, and readers of
a route (``mafs localize``) refuse it with the row that is wrong.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mafs_tools.geo import EARTH_RADIUS_M

MAX_ALTITUDE_M = 10_000.0
"""Highest ``alt_m`` (metres above the take-off point or ground) accepted: well above any
UAV's ceiling (multirotors ~6 km, fixed-wing survey UAVs ~5 km)."""
MAX_SPEED_MPS = 150.0
"""Fastest ground speed between two records accepted, m/s (540 km/h; the fastest racing
multirotors reach ~100 m/s): a faster move is a position glitch."""
MAX_CLIMB_MPS = 60.0
"""Fastest climb or descent between two records accepted, m/s."""
SLACK_M = 2.0
"""Metres allowed on top of the speed limits between two records (GNSS noise over the
short interval between two video frames)."""


def ground_distances_m(lat: ArrayLike, lon: ArrayLike) -> NDArray[np.float64]:
    """(N - 1,) great-circle metres between consecutive WGS 84 positions (haversine on the
    sphere of :data:`mafs_tools.geo.EARTH_RADIUS_M`)."""
    phi = np.radians(np.asarray(lat, dtype=np.float64))
    lam = np.radians(np.asarray(lon, dtype=np.float64))
    dphi, dlam = np.diff(phi), np.diff(lam)
    h = np.sin(dphi / 2) ** 2 + np.cos(phi[:-1]) * np.cos(phi[1:]) * np.sin(dlam / 2) ** 2
    return 2.0 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))


def too_fast(distance_m: float, seconds: float, limit_mps: float) -> bool:
    """Whether ``distance_m`` covered in ``seconds`` exceeds ``limit_mps`` (+ :data:`SLACK_M`)."""
    return distance_m > limit_mps * max(seconds, 0.0) + SLACK_M


def jump_message(distance_m: float, seconds: float, what: str = "moves") -> str:
    """``moves 16,012 km in 0.04 s (400,300,000 m/s; no UAV is faster than 150 m/s)``."""
    speed = distance_m / seconds if seconds > 0 else math.inf
    size = f"{distance_m / 1000:,.0f} km" if distance_m >= 10_000 else f"{distance_m:,.1f} m"
    if distance_m >= 1e9:
        size = f"{distance_m:.3g} m"
    rate = f"{speed:,.0f} m/s" if speed < 1e9 else f"{speed:.3g} m/s"
    if not math.isfinite(speed):
        rate = "no time between the records"
    return (
        f"{what} {size} in {seconds:.3g} s ({rate}; no UAV is faster than "
        f"{MAX_SPEED_MPS:g} m/s): a position glitch"
    )


def altitude_problem(alt_m: float) -> str | None:
    """Why ``alt_m`` is not a plausible height of a UAV, or None."""
    if not math.isfinite(alt_m):
        return "is not a finite number"
    if alt_m > MAX_ALTITUDE_M:
        return f"{alt_m:g} m is above {MAX_ALTITUDE_M:g} m (no UAV flies there)"
    return None


def first_jump(
    time_s: ArrayLike, lat: ArrayLike, lon: ArrayLike
) -> tuple[int, float, float] | None:
    """(index, metres, seconds) of the first record reached from the previous one faster
    than :data:`MAX_SPEED_MPS` (records without a finite position are skipped), or None."""
    t = np.asarray(time_s, dtype=np.float64)
    la, lo = np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
    known = np.flatnonzero(np.isfinite(t) & np.isfinite(la) & np.isfinite(lo))
    if len(known) < 2:
        return None
    distance = ground_distances_m(la[known], lo[known])
    seconds = np.diff(t[known])
    bad = np.flatnonzero(distance > MAX_SPEED_MPS * np.maximum(seconds, 0.0) + SLACK_M)
    if not len(bad):
        return None
    i = int(bad[0])
    return int(known[i + 1]), float(distance[i]), float(seconds[i])
