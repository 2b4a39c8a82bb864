"""The value types of a localisation run, below every module that uses them.

``run`` builds them, ``plots`` and ``measurement.baselines`` read them; keeping them
here (and not in ``run``) is what keeps the import graph free of cycles. The per-frame
record is :class:`localization.trajectory.FrameEstimate`.
"""

from __future__ import annotations

__all__ = [
    "LIKELIHOOD_SCALE",
    "METHODS",
    "LocalizeOptions",
    "LocalizeResult",
    "MaskSource",
    "Method",
    "RunConfig",
]

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated

from localization.config import FilterConfig
from localization.maps import SemanticMap
from localization.metrics import Metrics
from localization.names import LIKELIHOOD_SCALE, METHODS, Method, SemanticWeights
from localization.scored import Scored
from localization.trajectory import FrameEstimate
from mafs_tools.config import NonNegative, Range
from mafs_tools.geo import Pose
from mafs_tools.masks import Mask

MaskSource = Callable[[int], Mask]
"""Frame index -> that frame's UAV mask: (H, W) uint8 class ids or a soft mask."""


@dataclass(frozen=True)
class LocalizeOptions:
    """Everything of a run that is not the filter: the model, its sampling, the seed."""

    method: Method = "swa"
    samples: Annotated[int, Range(16, 65_536)] = 1024
    """Mask (or image) points per view."""
    search_samples: Annotated[int, Range(0, 65_536)] = 128
    """Mask points per view of the cheap cost that scores a global search's candidates
    (SWA only; 0: no search cost, the filter's searches draw uniformly)."""
    coarse_samples: Annotated[int, Range(0, 65_536)] = 256
    """Mask points per view of the coarse cost that the coarse-to-fine weighing scores
    every particle with (``filter.likelihood.coarse_keep``; SWA only, read from a 4x
    coarser level of the distance fields; 0: no coarse cost, every particle is weighed
    on the full cost)."""
    map_resolution_m: Annotated[float, Range(0.05, 100.0, unit="m")] = 0.5
    """Working grid, metres per pixel."""
    clip_m: Annotated[float, Range(0.0, 10_000.0, low_open=True, unit="m")] = 25.0
    """Distance fields saturate at this many metres."""
    centre_weight: NonNegative = 1.0
    semantic_weights: SemanticWeights = "measured"
    """SWA's per-class weights: ``measured`` from the segmenter's validation confusion
    matrix when the run has one (``--model`` with a model card that carries it, or a
    route's ``labels/confusion.json``): a class the segmenter confuses weighs less; else,
    and with ``fixed``, the hand-set defaults."""
    soft_masks: bool = False
    """SWA on the segmenter's class probabilities (``--model`` runs): each mask point
    costs its expected distance under the model's posterior instead of the distance of
    its most likely class (:mod:`localization.observation`); routes' masks
    (``--masks``) have no probabilities and are read as they are."""
    seed: Annotated[int, Range(0, 2**63 - 1)] = 0
    """Seed of every random generator of the run (numpy's and torch's: 0 .. 2**63 - 1)."""
    device: str = "cpu"
    prior: Pose | None = None
    max_frames: Annotated[int | None, Range(1)] = None
    yaw_prior_deg: Annotated[float | None, Range(0.0, 180.0, low_open=True, unit="deg")] = 10.0
    """1-sigma of the compass heading prior (the telemetry's ``compass_yaw_deg``, used
    when the route has that column): the searches and the particles keep their yaws
    within 3 sigma of each frame's heading. None: no yaw prior."""
    fields_cache: str | None = None
    """Folder for memory-mapped distance fields (big maps: RAM only for the pages the
    particles read), reused by later runs on the same map and settings; None: in RAM.
    CPU only; the costs are the same either way."""


@dataclass(frozen=True)
class RunConfig:
    """Every setting of ``mafs localize``: the keys ``filter.*`` and ``localize.*``."""

    filter: FilterConfig = field(default_factory=FilterConfig)
    localize: LocalizeOptions = field(default_factory=lambda: LocalizeOptions(device="auto"))
    """A command's run picks its device (``auto``: CUDA when there, else the CPU; resolved
    before it is shown or run); the library's :class:`LocalizeOptions` default to the CPU."""


@dataclass(frozen=True)
class LocalizeResult:
    """A finished run: every frame's estimate, and (when there are any) the run scored
    against the telemetry and its metrics, both made once after the run."""

    estimates: list[FrameEstimate]
    scored: Scored | None
    metrics: Metrics | None
    semantic_map: SemanticMap
    odometry_source: str
    method: str = "swa"
