"""The SWA measurement: semantic-weighted distance fields under the UAV mask.

A particle's cost is the weighted mean, over the observation's sample points, of the
distance from where the point lands on the map to the nearest map pixel of the point's
class (working pixels, clipped). Points off the map cost the map's ``outside_px``. Cost
0: every point lands on its own class.

Vectorised over particles and points: the projection of all points is one matrix
product per chunk, coordinates are clamped into the fields' one-pixel border (which
holds the off-map cost), so there is no mask and no branch, and the index arithmetic is
done in float32, exact while a field plane has fewer than 2**24 pixels.
"""

from __future__ import annotations

import torch

from localization.maps import SemanticMap
from localization.observation import Observation
from localization.state import Particles

CHUNK = 512
"""Particles per batch: keeps the (chunk, K) temporaries in cache."""
_FLOAT_EXACT = 1 << 24


def swa_costs(particles: Particles, obs: Observation, semantic_map: SemanticMap) -> torch.Tensor:
    """(N,) float32 cost per particle, working pixels (0 .. ``outside_px``)."""
    fields = semantic_map.fields
    _, height, width = fields.shape  # padded sizes
    plane = height * width
    flat = fields.reshape(-1)
    offset = obs.channel * plane
    points = torch.stack([obs.right, obs.forward])  # (2, K)
    scale = particles.alt / semantic_map.meters_per_pixel
    yaw = torch.deg2rad(particles.yaw)
    a, b = scale * torch.cos(yaw), scale * torch.sin(yaw)
    col0, row0 = particles.col + 1.0, particles.row + 1.0  # padded coordinates
    exact_float = plane < _FLOAT_EXACT
    costs = []
    for start in range(0, len(particles), CHUNK):
        part = slice(start, start + CHUNK)
        # col = x + a r + b f ; row = y + b r - a f  (see projection.project)
        cols = torch.addmm(col0[part, None], torch.stack([a[part], b[part]], 1), points)
        rows = torch.addmm(row0[part, None], torch.stack([b[part], -a[part]], 1), points)
        cols.clamp_(0, width - 1)
        rows.clamp_(0, height - 1)
        if exact_float:
            index = torch.addcmul(cols.floor_(), rows.floor_(), torch.tensor(float(width)))
            index = index.to(torch.int64).add_(offset)
        else:
            index = rows.to(torch.int64).mul_(width).add_(cols.to(torch.int64)).add_(offset)
        costs.append(torch.take(flat, index).to(torch.float32) @ obs.weight)
    return torch.cat(costs) if costs else torch.empty(0, device=fields.device)
