"""The estimate of each frame of a run: :class:`FrameEstimate`, and ``trajectory.csv``.

The one record every writer of a run reads (``trajectory.csv``, the GIS files,
``scored.csv``); it holds the estimate only, never the truth. Light on purpose (no torch).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass

ESTIMATE_COLUMNS: tuple[str, ...] = (
    "frame",
    "time_s",
    "lat",
    "lon",
    "alt_m",
    "yaw_deg",
    "converged",
    "spread_m",
)
"""The per-frame estimate columns that ``trajectory.csv`` and ``scored.csv`` both begin with."""

TRAJECTORY_COLUMNS: tuple[str, ...] = (*ESTIMATE_COLUMNS, "modes", "top_two_ratio", "inconsistent")
"""The columns of ``trajectory.csv``."""


@dataclass(frozen=True, kw_only=True)
class FrameEstimate:
    """The filter's estimate at one frame (degrees, metres, seconds); built by keyword."""

    frame: str
    time_s: float
    lat: float
    lon: float
    alt_m: float
    yaw_deg: float
    converged: bool
    spread_m: float
    particle_count: int
    """Particles after the frame's step."""
    processing_s: float
    """Cumulative processing time up to and including this frame."""
    modes: int = 1
    """DBSCAN clusters holding at least the rival share of the mass (0: none)."""
    top_two_ratio: float = 0.0
    """Mass of the second mode over the first (0: a single mode)."""
    inconsistent: bool = False
    """The view's cost at the estimate was far above the recent consistent frames'."""


def estimate_cells(point: FrameEstimate) -> list[str | int]:
    """The :data:`ESTIMATE_COLUMNS` of one frame as written (degrees to 1e-8, metres and
    degrees to 0.01, seconds to 0.001)."""
    return [
        point.frame,
        f"{point.time_s:.3f}",
        f"{point.lat:.8f}",
        f"{point.lon:.8f}",
        f"{point.alt_m:.2f}",
        f"{point.yaw_deg:.2f}",
        int(point.converged),
        f"{point.spread_m:.2f}",
    ]


def trajectory_csv(estimates: Sequence[FrameEstimate]) -> str:
    """The text of ``trajectory.csv``: one row per frame (:data:`TRAJECTORY_COLUMNS`)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(TRAJECTORY_COLUMNS)
    for e in estimates:
        writer.writerow(
            [*estimate_cells(e), e.modes, f"{e.top_two_ratio:.3f}", int(e.inconsistent)]
        )
    return buffer.getvalue()
