"""A run scored against the truth, once, after the run: :class:`Scored`, and ``scored.csv``.

:func:`score` pairs each frame's estimate with the telemetry's pose and computes the
errors and the first converged frame; the metrics (:mod:`localization.metrics`), the
pictures (:mod:`localization.plots`), ``scored.csv`` and the bench harness all read that
one value. ``scored.csv`` is written apart from ``trajectory.csv`` (which never holds
truth), so that a tool reading the estimate cannot pick the truth up by mistake.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from localization.trajectory import ESTIMATE_COLUMNS, FrameEstimate, estimate_cells
from mafs_tools.dataset import FrameTable
from mafs_tools.dataset.atomic import atomic_write_text
from mafs_tools.geo import angle_difference_deg, local_offsets_m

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


def horizontal_errors_m(
    *,
    lat: NDArray[np.float64],
    lon: NDArray[np.float64],
    true_lat: NDArray[np.float64],
    true_lon: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(N,) ground distance in metres between estimated and true positions (degrees)."""
    lat0, lon0 = float(true_lat.mean()), float(true_lon.mean())
    east, north = local_offsets_m(lon=lon, lat=lat, lon0=lon0, lat0=lat0)
    true_east, true_north = local_offsets_m(lon=true_lon, lat=true_lat, lon0=lon0, lat0=lat0)
    return np.hypot(east - true_east, north - true_north)


@dataclass(frozen=True)
class Scored:
    """Each frame's estimate beside the truth: ``points`` (N,) the estimates, ``truth`` the
    telemetry's first N rows; ``error_m`` (N,) float64 horizontal distance, metres;
    ``alt_error_m`` (N,) estimate - truth, metres; ``yaw_error_deg`` (N,) signed smallest
    difference, degrees; ``fitting_frame``: the first converged frame (-1: never)."""

    points: Sequence[FrameEstimate]
    truth: FrameTable
    error_m: NDArray[np.float64]
    alt_error_m: NDArray[np.float64]
    yaw_error_deg: NDArray[np.float64]
    fitting_frame: int

    def __len__(self) -> int:
        return len(self.points)

    @property
    def converged(self) -> NDArray[np.bool_]:
        """(N,) whether the filter declared each frame converged."""
        return np.array([bool(p.converged) for p in self.points], dtype=bool)

    @property
    def after_convergence(self) -> slice:
        """The frames the paper's errors are over: from the first converged frame on
        (every frame when the run never converged)."""
        return slice(max(self.fitting_frame, 0), None)


def score(points: Sequence[FrameEstimate], frames: FrameTable) -> Scored:
    """Score ``points``, the estimates of the first ``len(points)`` frames of ``frames``."""
    n = len(points)
    truth = frames.take(np.arange(n))
    lat = np.array([p.lat for p in points], dtype=np.float64)
    lon = np.array([p.lon for p in points], dtype=np.float64)
    errors = (
        horizontal_errors_m(lat=lat, lon=lon, true_lat=truth.lat, true_lon=truth.lon)
        if n
        else np.zeros(0)
    )
    hits = np.flatnonzero([bool(p.converged) for p in points])
    return Scored(
        points=points,
        truth=truth,
        error_m=errors,
        alt_error_m=np.array([p.alt_m for p in points], dtype=np.float64) - truth.alt_m,
        yaw_error_deg=angle_difference_deg(
            np.array([p.yaw_deg for p in points], dtype=np.float64), truth.yaw_deg
        ),
        fitting_frame=int(hits[0]) if len(hits) else -1,
    )


def scored_csv(scored: Scored) -> str:
    """The text of ``scored.csv``: one row per frame (degrees, metres)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(SCORED_COLUMNS)
    truth, first = scored.truth, max(scored.fitting_frame, 0)
    for i, p in enumerate(scored.points):
        writer.writerow(
            [
                *estimate_cells(p),
                f"{truth.lat[i]:.8f}",
                f"{truth.lon[i]:.8f}",
                f"{truth.alt_m[i]:.2f}",
                f"{truth.yaw_deg[i]:.2f}",
                f"{scored.error_m[i]:.3f}",
                f"{scored.alt_error_m[i]:.2f}",
                f"{scored.yaw_error_deg[i]:.2f}",
                int(i >= first),
            ]
        )
    return buffer.getvalue()


def write_scored_csv(path: Path, scored: Scored) -> Path:
    """Write ``scored.csv`` atomically."""
    return atomic_write_text(path, scored_csv(scored))
