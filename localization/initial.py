"""Initial particle sets: uniform, layered, semantic (aligned with the view centre), prior.

Every initialiser takes ``(n, semantic_map, alt_range, generator)`` and its own settings
by keyword, and returns ``n`` :class:`~localization.state.Particles` on the map's device.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from localization.config import InitConfig
from localization.maps import SemanticMap
from localization.state import Particles
from mafs_tools.errors import ConfigError


def _particles(
    col: torch.Tensor, row: torch.Tensor, alt: torch.Tensor, yaw: torch.Tensor
) -> Particles:
    return Particles(col, row, alt, yaw, torch.zeros_like(col))


def _uniform(
    n: int, low: float, high: float, generator: torch.Generator, device: torch.device
) -> torch.Tensor:
    return low + (high - low) * torch.rand(n, generator=generator, device=device)


def uniform(
    n: int,
    semantic_map: SemanticMap,
    alt_range: tuple[float, float],
    generator: torch.Generator,
    *,
    yaw_range: tuple[float, float] | None = None,
) -> Particles:
    """Uniform over the map, the altitude range and all yaws, or the yaws of
    ``yaw_range`` ((start, width) degrees, clockwise)."""
    device = semantic_map.fields.device
    g = semantic_map.georef
    start, width = (0.0, 360.0) if yaw_range is None else yaw_range
    return _particles(
        _uniform(n, 0, g.width, generator, device),
        _uniform(n, 0, g.height, generator, device),
        _uniform(n, *alt_range, generator, device),
        torch.remainder(_uniform(n, start, start + width, generator, device), 360.0),
    )


def layered(
    n: int,
    semantic_map: SemanticMap,
    alt_range: tuple[float, float],
    generator: torch.Generator,
    *,
    layers: int = 4,
) -> Particles:
    """One layer of positions and yaws repeated at ``layers`` evenly spaced altitudes."""
    per_layer = max(1, n // layers)
    base = uniform(per_layer, semantic_map, alt_range, generator)
    low, high = alt_range
    heights = torch.linspace(low, high, layers, device=base.device)
    alt = heights.repeat_interleave(per_layer)
    return _particles(
        base.col.repeat(layers), base.row.repeat(layers), alt, base.yaw.repeat(layers)
    )


def semantic(
    n: int,
    semantic_map: SemanticMap,
    alt_range: tuple[float, float],
    generator: torch.Generator,
    *,
    centre_class: int,
) -> Particles:
    """Uniform, but only where the map has the class seen at the centre of the first view."""
    labels = torch.as_tensor(semantic_map.labels, device=semantic_map.fields.device)
    if not (labels == centre_class).any():
        return uniform(n, semantic_map, alt_range, generator)
    kept: list[Particles] = []
    total = 0
    while total < n:
        candidates = uniform(2 * n, semantic_map, alt_range, generator)
        ci = candidates.col.long().clamp(0, labels.shape[1] - 1)
        ri = candidates.row.long().clamp(0, labels.shape[0] - 1)
        hit = labels[ri, ci] == centre_class
        index = torch.nonzero(hit).reshape(-1)[: n - total]
        kept.append(candidates.take(index))
        total += int(index.shape[0])
    return Particles.concat(kept)


@dataclass(frozen=True)
class PriorPose:
    """A prior pose on the working grid, for ``init='prior'`` (pixels, metres, degrees)."""

    col: float
    row: float
    alt: float
    yaw: float


def prior(
    n: int,
    semantic_map: SemanticMap,
    alt_range: tuple[float, float],
    generator: torch.Generator,
    *,
    pose: PriorPose,
    sigma_m: float = 30.0,
    sigma_alt_m: float = 20.0,
    sigma_yaw_deg: float = 15.0,
) -> Particles:
    """Gaussian around ``pose``; altitudes kept inside ``alt_range`` (as the filter keeps
    them at every step)."""
    device = semantic_map.fields.device
    scale = sigma_m / semantic_map.meters_per_pixel

    def normal() -> torch.Tensor:
        return torch.randn(n, generator=generator, device=device)

    low, high = alt_range
    return _particles(
        pose.col + normal() * scale,
        pose.row + normal() * scale,
        (pose.alt + normal() * sigma_alt_m).clamp(min=max(low, 10.0), max=high),
        torch.remainder(pose.yaw + normal() * sigma_yaw_deg, 360.0),
    )


def start(
    settings: InitConfig,
    n: int,
    semantic_map: SemanticMap,
    alt_range: tuple[float, float],
    generator: torch.Generator,
    *,
    centre_class: int | None = None,
    prior_pose: PriorPose | None = None,
) -> Particles:
    """The first ``n`` particles as ``settings.method`` draws them: ``centre_class`` is
    the satellite class under the first view's centre (semantic start), ``prior_pose``
    the pose of a prior start; either missing when its start needs it is a
    :class:`~mafs_tools.errors.ConfigError`."""
    method = settings.method
    if method == "uniform":
        return uniform(n, semantic_map, alt_range, generator)
    if method == "layered":
        return layered(n, semantic_map, alt_range, generator, layers=settings.layers)
    if method == "semantic":
        if centre_class is None:
            raise ConfigError("semantic initialisation needs the class at the view centre")
        return semantic(n, semantic_map, alt_range, generator, centre_class=centre_class)
    if method == "prior":
        if prior_pose is None:
            raise ConfigError("prior initialisation needs a prior pose (--prior LAT,LON,ALT,YAW)")
        return prior(n, semantic_map, alt_range, generator, pose=prior_pose)
    raise ConfigError(f"unknown initialisation {method!r}")
