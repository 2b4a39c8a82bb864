"""The particle set: named tensors, never a matrix indexed by column number."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from localization.observation import Observation


@dataclass(frozen=True)
class Particles:
    """N particles on the working grid of a :class:`~localization.maps.SemanticMap`.

    ``col``, ``row``: (N,) float32, map pixels of the working grid (outer-corner convention);
    ``alt``: (N,) float32, metres above ground; ``yaw``: (N,) float32, degrees clockwise from
    north in [0, 360); ``log_w``: (N,) float32, unnormalised log weights.
    """

    col: torch.Tensor
    row: torch.Tensor
    alt: torch.Tensor
    yaw: torch.Tensor
    log_w: torch.Tensor

    def __len__(self) -> int:
        return int(self.col.shape[0])

    @property
    def device(self) -> torch.device:
        return self.col.device

    def take(self, index: torch.Tensor) -> Particles:
        """Particles at ``index``, keeping their weights."""
        return Particles(
            self.col[index], self.row[index], self.alt[index], self.yaw[index], self.log_w[index]
        )

    def resample(self, index: torch.Tensor) -> Particles:
        """Particles at ``index`` with equal weights (log weight 0): the draw of a
        resampling scheme, ``index`` (M,) int64 from :mod:`localization.resampling`."""
        return Particles(
            self.col[index],
            self.row[index],
            self.alt[index],
            self.yaw[index],
            torch.zeros(index.shape[0], dtype=self.log_w.dtype, device=self.device),
        )

    def chunks(self, size: int) -> list[Particles]:
        """Consecutive slices of at most ``size`` particles (views, no copies)."""
        names = ("col", "row", "alt", "yaw", "log_w")
        return [
            Particles(*(getattr(self, n)[start : start + size] for n in names))
            for start in range(0, len(self), size)
        ]

    def replace(self, **tensors: torch.Tensor) -> Particles:
        values = {
            "col": self.col,
            "row": self.row,
            "alt": self.alt,
            "yaw": self.yaw,
            "log_w": self.log_w,
        }
        values.update(tensors)
        return Particles(**values)

    @staticmethod
    def concat(parts: list[Particles]) -> Particles:
        return Particles(
            *(
                torch.cat([getattr(p, name) for p in parts])
                for name in ("col", "row", "alt", "yaw", "log_w")
            )
        )

    def normalised_weights(self) -> torch.Tensor:
        """(N,) weights summing to 1."""
        return torch.softmax(self.log_w.double(), dim=0).to(self.log_w.dtype)

    def ess(self) -> float:
        """Effective sample size, 1 .. N."""
        return effective_sample_size(self.log_w)


def effective_sample_size(log_w: torch.Tensor) -> float:
    """Effective sample size ``1 / sum(w^2)`` of (N,) unnormalised log weights, 1 .. N."""
    w = torch.softmax(log_w.double(), dim=0)
    return float(1.0 / torch.sum(w * w))


YAW_PRIOR_SIGMAS = 3.0
"""A yaw prior keeps the filter's yaws within this many sigma of the heading."""


@dataclass(frozen=True)
class YawPrior:
    """A frame's compass heading: ``yaw_deg`` degrees clockwise from north, good to
    ``sigma_deg`` (1 sigma, bias included). The filter's searches and particles keep
    their yaws within :data:`YAW_PRIOR_SIGMAS` sigma of it."""

    yaw_deg: float
    sigma_deg: float

    def yaw_range(self) -> tuple[float, float]:
        """(start, width) degrees of the yaws the prior allows (width at most 360)."""
        width = min(360.0, 2 * YAW_PRIOR_SIGMAS * self.sigma_deg)
        return self.yaw_deg - width / 2, width


CostFunction = Callable[[Particles], torch.Tensor]
"""A measurement model bound to one frame: particles -> (N,) float32 costs (lower is better)."""


@dataclass(frozen=True)
class Measurement:
    """One frame's measurement model, the seam between every model and the filter:
    ``cost`` weighs the filter's particles; ``search``, when the model has one, is a cheap
    version of the same cost for scoring the many poses of a global search
    (:mod:`localization.moves`); ``view``, when the model has one, is the search cost's
    sample points, which the structured search (:mod:`localization.correlation`)
    correlates with the map at every translation; ``heading``, when the flight records
    one, the compass's yaw prior. A new kind of measurement (another level of detail, a
    confidence) is a new field here, read by the steps that use it."""

    cost: CostFunction
    search: CostFunction | None = None
    view: Observation | None = None
    heading: YawPrior | None = None
    coarse: CostFunction | None = None
    """A cheap approximation of ``cost`` on the same scale (SWA: fewer points on a coarser
    level of the fields) that the coarse-to-fine weighing scores every particle with
    (:mod:`localization.coarse`); None: every particle is weighed on ``cost``."""

    def yaw_range(self) -> tuple[float, float] | None:
        """(start, width) degrees of the yaws the heading allows; None: every yaw."""
        return None if self.heading is None else self.heading.yaw_range()


MeasurementFactory = Callable[[int], Measurement]
"""Frame index -> that frame's :class:`Measurement`."""
