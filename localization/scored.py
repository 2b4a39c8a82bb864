"""``scored.csv``: each frame's estimate beside the truth and its errors.

Written after the run from the telemetry, apart from ``trajectory.csv`` (which never holds
truth), so that a tool reading the estimate cannot pick the truth up by mistake.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from localization.gis import TrackPoint
from localization.metrics import horizontal_errors_m
from localization.types import ESTIMATE_COLUMNS
from mafs_tools.dataset import FrameTable
from mafs_tools.dataset.atomic import atomic_write_text
from mafs_tools.geo import angle_difference_deg

SCORED_COLUMNS: tuple[str, ...] = (
    *ESTIMATE_COLUMNS,
    "true_lat",
    "true_lon",
    "true_alt_m",
    "true_yaw_deg",
    "error_m",
    "alt_error_m",
    "yaw_error_deg",
    "after_convergence",
)
"""``error_m``: horizontal distance, metres; ``alt_error_m`` estimate - truth; ``yaw_error_deg``
signed smallest difference; ``after_convergence``: 1 from the first converged frame on, the
frames ``rmse_m`` and ``median_m`` are computed over (every frame when the run never
converged, as in ``metrics.json``)."""


def write_scored_csv(path: Path, points: Sequence[TrackPoint], truth: FrameTable) -> Path:
    """Write ``scored.csv`` for ``points`` (the first ``len(points)`` rows of ``truth``)."""
    n = len(points)
    rows = truth.take(np.arange(n))
    lat = np.array([p.lat for p in points], dtype=np.float64)
    lon = np.array([p.lon for p in points], dtype=np.float64)
    errors = horizontal_errors_m(lat, lon, rows.lat, rows.lon) if n else np.zeros(0)
    converged = np.array([bool(p.converged) for p in points])
    hits = np.flatnonzero(converged)
    first = int(hits[0]) if len(hits) else 0
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(SCORED_COLUMNS)
    for i, p in enumerate(points):
        writer.writerow(
            [
                p.frame,
                f"{p.time_s:.3f}",
                f"{p.lat:.8f}",
                f"{p.lon:.8f}",
                f"{p.alt_m:.2f}",
                f"{p.yaw_deg:.2f}",
                int(p.converged),
                f"{p.spread_m:.2f}",
                f"{rows.lat[i]:.8f}",
                f"{rows.lon[i]:.8f}",
                f"{rows.alt_m[i]:.2f}",
                f"{rows.yaw_deg[i]:.2f}",
                f"{errors[i]:.3f}",
                f"{p.alt_m - rows.alt_m[i]:.2f}",
                f"{float(angle_difference_deg(p.yaw_deg, rows.yaw_deg[i])):.2f}",
                int(i >= first),
            ]
        )
    return atomic_write_text(path, buffer.getvalue())
