"""Flight trajectories on a map: smooth random paths, lawn-mower surveys, given tracks.

A trajectory is sampled at the frame rate and expressed in map pixels (``col``, ``row``,
outer-corner convention) plus altitude above ground (metres) and camera yaw (degrees
clockwise from north).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter1d

from mafs_tools.config import Range, check_ranges
from mafs_tools.errors import ConfigError, InputError
from mafs_tools.geo import MapGeoref, local_offsets_m, wrap_degrees

PathKind = Literal["smooth", "lawnmower", "track"]
YawMode = Literal["track", "independent"]


@dataclass(frozen=True)
class FlightPlan:
    """What to fly. Lengths in metres, speed in m/s, rate in frames per second; the ranges
    are those ``mafs simulate``'s options enforce (``--set plan.KEY`` reaches every field)."""

    kind: PathKind = "smooth"
    length_m: Annotated[float, Range(1.0, unit="m")] = 4000.0
    speed_mps: Annotated[float, Range(0.1, unit="m/s")] = 10.0
    rate_hz: Annotated[float, Range(0.01, unit="Hz")] = 1.0
    altitude_m: Annotated[float | tuple[float, float], Range(0.0, low_open=True, unit="m")] = 200.0
    """A fixed height, or a (low, high) range the height wanders smoothly within."""
    yaw_mode: YawMode = "track"
    margin_m: Annotated[float, Range(0.0, unit="m")] = 60.0
    """Distance the path keeps from the map edge."""
    lane_spacing_m: Annotated[float, Range(0.0, low_open=True, unit="m")] = 150.0
    """Distance between lawn-mower lanes."""
    kidnap_frame: Annotated[int | None, Range(1)] = None
    """Kidnapped UAV: from this frame on the true path jumps by ``kidnap_m`` metres, which
    the odometry does not see."""
    kidnap_m: Annotated[float, Range(0.0, unit="m")] = 500.0

    def __post_init__(self) -> None:
        check_ranges(self)
        low, high = self.altitude_range
        if not low <= high:
            raise ConfigError(
                "FlightPlan.altitude_m must be a (low, high) range with low <= high, "
                f"got {self.altitude_m}"
            )

    @property
    def altitude_range(self) -> tuple[float, float]:
        if isinstance(self.altitude_m, tuple):
            return float(self.altitude_m[0]), float(self.altitude_m[1])
        return float(self.altitude_m), float(self.altitude_m)

    @property
    def frames(self) -> int:
        return max(2, round(self.length_m / self.speed_mps * self.rate_hz) + 1)


@dataclass(frozen=True)
class Trajectory:
    """(N,) arrays: time (s), map position (px), height above ground (m), yaw (deg)."""

    time_s: NDArray[np.float64]
    col: NDArray[np.float64]
    row: NDArray[np.float64]
    alt_m: NDArray[np.float64]
    yaw_deg: NDArray[np.float64]
    jump: tuple[int, float, float] | None = None
    """(frame, dcol, drow) of a kidnapping: the path is displaced from ``frame`` on."""

    def __len__(self) -> int:
        return len(self.time_s)

    def odometry_positions(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The path as the drone's odometry sees it (without the kidnapping jump)."""
        if self.jump is None:
            return self.col, self.row
        frame, dcol, drow = self.jump
        col, row = self.col.copy(), self.row.copy()
        col[frame:] -= dcol
        row[frame:] -= drow
        return col, row

    def length_m(self, georef: MapGeoref) -> float:
        steps = np.hypot(np.diff(self.col), np.diff(self.row))
        return float(georef.pixels_to_meters(steps.sum()))


def _heading_deg(dcol: NDArray[np.float64], drow: NDArray[np.float64]) -> NDArray[np.float64]:
    """Heading (clockwise from north) of a displacement in map pixels (rows grow south)."""
    return wrap_degrees(np.degrees(np.arctan2(dcol, -drow)))


def _smooth_path(
    plan: FlightPlan, georef: MapGeoref, rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A random path of constant speed whose turn rate wanders, steering off the edges."""
    n = plan.frames
    mpp = georef.meters_per_pixel
    step_px = plan.speed_mps / plan.rate_hz / mpp
    margin = plan.margin_m / mpp
    low = np.array([margin, margin])
    high = np.array([georef.width - margin, georef.height - margin])
    if np.any(high <= low):
        raise InputError(
            f"map of {georef.width}x{georef.height} px is too small for a {plan.margin_m} m margin"
        )
    position = rng.uniform(low + 0.25 * (high - low), high - 0.25 * (high - low))
    heading = rng.uniform(0, 2 * math.pi)
    turn = 0.0
    cols, rows = np.empty(n), np.empty(n)
    centre = (low + high) / 2
    half = (high - low) / 2
    for i in range(n):
        cols[i], rows[i] = position
        # The turn rate follows an Ornstein-Uhlenbeck process: smooth, occasionally sharp.
        turn = 0.85 * turn + rng.normal(0, 0.06)
        # Near the edge, steer towards the centre.
        offset = (position - centre) / half
        edge = float(np.max(np.abs(offset)))
        if edge > 0.7:
            to_centre = math.atan2(centre[1] - position[1], centre[0] - position[0])
            wanted = (to_centre - heading + math.pi) % (2 * math.pi) - math.pi
            turn += 0.35 * (edge - 0.7) / 0.3 * wanted
        heading += float(np.clip(turn, -0.5, 0.5))
        position = position + step_px * np.array([math.cos(heading), math.sin(heading)])
        position = np.clip(position, low, high)
    return cols, rows


def _lawnmower_path(
    plan: FlightPlan, georef: MapGeoref, rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Back-and-forth survey lanes (north-south) across the map, sampled at constant speed."""
    mpp = georef.meters_per_pixel
    margin = plan.margin_m / mpp
    spacing = plan.lane_spacing_m / mpp
    x0, x1 = margin, georef.width - margin
    y0, y1 = margin, georef.height - margin
    if x1 <= x0 or y1 <= y0:
        raise InputError("map too small for a survey with this margin")
    start = x0 + rng.uniform(0, min(spacing, x1 - x0))
    corners = []
    x, down = start, True
    while x <= x1:
        corners += [(x, y0), (x, y1)] if down else [(x, y1), (x, y0)]
        x += spacing
        down = not down
    vertices = np.array(corners, dtype=np.float64)
    seg = np.hypot(*np.diff(vertices, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    step_px = plan.speed_mps / plan.rate_hz / mpp
    wanted = np.arange(plan.frames) * step_px
    wanted = np.mod(wanted, arc[-1] * 2)  # fly the pattern back when it is shorter
    wanted = np.where(wanted > arc[-1], 2 * arc[-1] - wanted, wanted)
    return np.interp(wanted, arc, vertices[:, 0]), np.interp(wanted, arc, vertices[:, 1])


def track_from_positions(
    lat: NDArray[np.float64],
    lon: NDArray[np.float64],
    georef: MapGeoref,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A recorded track moved onto the map: same shape and scale, centred on the map.

    Raises :class:`InputError` when the track does not fit inside the map.
    """
    east, north = local_offsets_m(lon=lon, lat=lat, lon0=float(lon[0]), lat0=float(lat[0]))
    mpp = georef.meters_per_pixel
    cols = east / mpp
    rows = -north / mpp
    span_c = cols.max() - cols.min()
    span_r = rows.max() - rows.min()
    if span_c >= georef.width or span_r >= georef.height:
        raise InputError(
            f"the track spans {span_c * mpp:.0f} x {span_r * mpp:.0f} m, larger than the map"
        )
    slack_c = georef.width - span_c
    slack_r = georef.height - span_r
    shift_c = slack_c / 2 + rng.uniform(-0.25, 0.25) * slack_c - cols.min()
    shift_r = slack_r / 2 + rng.uniform(-0.25, 0.25) * slack_r - rows.min()
    return cols + shift_c, rows + shift_r


def _resample_by_distance(
    cols: NDArray[np.float64], rows: NDArray[np.float64], step_px: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Points every ``step_px`` along a polyline (flown at constant speed)."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(cols), np.diff(rows)))])
    if arc[-1] <= 0:
        raise InputError("the recorded track does not move")
    wanted = np.arange(0.0, arc[-1] + 1e-9, step_px)
    if len(wanted) < 2:
        wanted = np.array([0.0, arc[-1]])
    return np.interp(wanted, arc, cols), np.interp(wanted, arc, rows)


def _smooth_series(
    n: int, low: float, high: float, rng: np.random.Generator, sigma: float
) -> NDArray[np.float64]:
    """A smooth random series spanning [low, high] (constant when low == high)."""
    if high <= low:
        return np.full(n, low)
    noise = gaussian_filter1d(rng.normal(size=n + 4 * int(sigma)), sigma, mode="reflect")
    noise = noise[2 * int(sigma) : 2 * int(sigma) + n]
    noise = (noise - noise.min()) / max(float(np.ptp(noise)), 1e-9)
    return low + noise * (high - low)


def plan_trajectory(
    plan: FlightPlan,
    georef: MapGeoref,
    rng: np.random.Generator,
    track: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> Trajectory:
    """Sample a trajectory following ``plan`` (``track``: recorded lat, lon for 'track')."""
    if plan.kind == "smooth":
        cols, rows = _smooth_path(plan, georef, rng)
    elif plan.kind == "lawnmower":
        cols, rows = _lawnmower_path(plan, georef, rng)
    elif plan.kind == "track":
        if track is None:
            raise InputError("a 'track' flight needs a recorded track (--track FILE)")
        cols, rows = _resample_by_distance(
            *track_from_positions(track[0], track[1], georef, rng),
            plan.speed_mps / plan.rate_hz / georef.meters_per_pixel,
        )
    else:
        raise InputError(f"unknown path kind {plan.kind!r}: use smooth, lawnmower or track")
    n = len(cols)
    low, high = plan.altitude_range
    alt = _smooth_series(n, low, high, rng, sigma=max(3.0, n / 12))
    dcol = np.gradient(cols)
    drow = np.gradient(rows)
    if plan.yaw_mode == "track":
        heading = _heading_deg(dcol, drow)
        # Smooth on the circle so the camera does not snap at every wiggle.
        rad = np.radians(heading)
        yaw = wrap_degrees(
            np.degrees(
                np.arctan2(gaussian_filter1d(np.sin(rad), 1.0), gaussian_filter1d(np.cos(rad), 1.0))
            )
        )
    elif plan.yaw_mode == "independent":
        yaw = wrap_degrees(np.cumsum(rng.normal(0, 4.0, n)) + rng.uniform(0, 360))
    else:
        raise InputError(f"unknown yaw mode {plan.yaw_mode!r}: use track or independent")
    time_s = np.arange(n) / plan.rate_hz
    jump = None
    if plan.kidnap_frame is not None:
        cols, rows, jump = _kidnap(cols, rows, plan, georef, rng)
    return Trajectory(time_s, cols, rows, alt, yaw, jump)


def _kidnap(
    cols: NDArray[np.float64],
    rows: NDArray[np.float64],
    plan: FlightPlan,
    georef: MapGeoref,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[int, float, float]]:
    """Displace the path from ``plan.kidnap_frame`` on by ``plan.kidnap_m`` metres, in the
    direction that keeps most of the displaced path on the map."""
    frame = plan.kidnap_frame
    if frame is None or not 0 < frame < len(cols):
        raise InputError(
            f"kidnap frame must be within the flight (1..{len(cols) - 1}), got {frame}"
        )
    distance = plan.kidnap_m / georef.meters_per_pixel
    margin = plan.margin_m / georef.meters_per_pixel
    best, best_inside = (0.0, 0.0), -1.0
    start = rng.uniform(0, 2 * math.pi)
    for k in range(24):
        angle = start + k * 2 * math.pi / 24
        dcol, drow = distance * math.cos(angle), distance * math.sin(angle)
        c, r = cols[frame:] + dcol, rows[frame:] + drow
        inside = float(
            np.mean(
                (c > margin)
                & (c < georef.width - margin)
                & (r > margin)
                & (r < georef.height - margin)
            )
        )
        if inside > best_inside:
            best, best_inside = (dcol, drow), inside
    cols, rows = cols.copy(), rows.copy()
    cols[frame:] = np.clip(cols[frame:] + best[0], margin, georef.width - margin)
    rows[frame:] = np.clip(rows[frame:] + best[1], margin, georef.height - margin)
    return cols, rows, (frame, best[0], best[1])
