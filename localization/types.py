"""The value types of a localisation run, below every module that uses them.

``run`` builds them, ``plots`` and ``models.measurement.baselines`` read them; keeping them
here (and not in ``run``) is what keeps the import graph free of cycles.
"""

from __future__ import annotations

__all__ = [
    "LIKELIHOOD_SCALE",
    "METHODS",
    "FrameEstimate",
    "LocalizeOptions",
    "LocalizeResult",
    "MaskSource",
    "Method",
    "RunConfig",
]

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from numpy.typing import NDArray

from localization.config import FilterConfig
from localization.maps import SemanticMap
from localization.metrics import Metrics
from localization.names import LIKELIHOOD_SCALE, METHODS, Method
from mafs_tools.config import NonNegative, Range
from mafs_tools.geo import Pose

MaskSource = Callable[[int], NDArray[np.uint8]]
"""Frame index -> (H, W) uint8 UAV mask of that frame."""


@dataclass(frozen=True)
class LocalizeOptions:
    """Everything of a run that is not the filter: the model, its sampling, the seed."""

    method: Method = "swa"
    samples: int = 1024
    """Mask (or image) points per view."""
    search_samples: int = 128
    """Mask points per view of the cheap cost that scores a global search's candidates
    (SWA only; 0: no search cost, the filter's searches draw uniformly)."""
    map_resolution_m: Annotated[float, Range(0.05, 100.0, unit="m")] = 0.5
    """Working grid, metres per pixel."""
    clip_m: Annotated[float, Range(0.0, 10_000.0, low_open=True, unit="m")] = 25.0
    """Distance fields saturate at this many metres."""
    centre_weight: NonNegative = 1.0
    seed: int = 0
    device: str = "cpu"
    prior: Pose | None = None
    max_frames: int | None = None
    fields_cache: str | None = None
    """Folder for memory-mapped distance fields (big maps: RAM only for the pages the
    particles read), reused by later runs on the same map and settings; None: in RAM.
    CPU only; the costs are the same either way."""


@dataclass(frozen=True)
class RunConfig:
    """Every setting of ``mafs localize``: the keys ``filter.*`` and ``localize.*``."""

    filter: FilterConfig = field(default_factory=FilterConfig)
    localize: LocalizeOptions = field(default_factory=LocalizeOptions)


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


@dataclass(frozen=True)
class LocalizeResult:
    estimates: list[FrameEstimate]
    metrics: Metrics | None
    semantic_map: SemanticMap
    odometry_source: str
    method: str = "swa"
