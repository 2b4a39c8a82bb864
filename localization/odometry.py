"""Odometry per frame from a route's telemetry.

Uses the ``odom_*`` columns when the route has them (a drone's VIO / IMU, or simulated
sensors: body-frame displacements); otherwise derives the same quantities from
consecutive telemetry positions, heights and yaws, as the paper does with GNSS deltas,
keeping the displacement in the world frame where it was measured.
"""

from __future__ import annotations

import numpy as np

from localization.motion import Odometry
from mafs_tools.dataset import FrameTable
from mafs_tools.dataset.frames import ODOMETRY_COLUMNS
from mafs_tools.errors import DatasetError
from mafs_tools.geo import angle_difference_deg, east_north_to_body, local_offsets_m


def has_odometry_columns(table: FrameTable) -> bool:
    return all(name in table.extra for name in ODOMETRY_COLUMNS)


def odometry_sequence(table: FrameTable) -> tuple[list[Odometry | None], str]:
    """Odometry into each frame (None for the first) and where it came from."""
    if has_odometry_columns(table):
        columns = [np.asarray(table.extra[name], dtype=np.float64) for name in ODOMETRY_COLUMNS]
        for name, column in zip(ODOMETRY_COLUMNS, columns, strict=True):
            bad = np.flatnonzero(~np.isfinite(column[1:]))
            if len(bad):  # a route's reader refuses these already (FrameTable checks)
                frame = table.frame[int(bad[0]) + 1]
                raise DatasetError(f"odometry {name} into {frame} is {column[bad[0] + 1]}")
        forward, right, dyaw, dalt = (np.nan_to_num(c) for c in columns)  # the first row
        return [None] + [
            Odometry(float(forward[i]), float(right[i]), float(dyaw[i]), float(dalt[i]))
            for i in range(1, len(table))
        ], "odometry columns"
    east, north = local_offsets_m(
        lon=table.lon, lat=table.lat, lon0=float(table.lon[0]), lat0=float(table.lat[0])
    )
    previous_yaw = np.concatenate([table.yaw_deg[:1], table.yaw_deg[:-1]])
    de = np.diff(east, prepend=east[:1])
    dn = np.diff(north, prepend=north[:1])
    forward, right = east_north_to_body(de, dn, previous_yaw)
    dyaw = angle_difference_deg(table.yaw_deg, previous_yaw)
    dalt = np.diff(table.alt_m, prepend=table.alt_m[:1])
    # Unknown heading (yaw_source=unknown): the body-frame step and the turn are
    # unknown too; they count as zero and the filter's yaw stays a free state. The
    # world-frame step is known all the same.
    forward, right, dyaw = (np.nan_to_num(c) for c in (forward, right, dyaw))
    return [None] + [
        Odometry(
            float(forward[i]),
            float(right[i]),
            float(dyaw[i]),
            float(dalt[i]),
            east_m=float(de[i]),
            north_m=float(dn[i]),
        )
        for i in range(1, len(table))
    ], "telemetry position deltas"
