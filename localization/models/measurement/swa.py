"""The SWA measurement: semantic-weighted distance fields under the UAV mask.

A particle's cost is the weighted mean, over the observation's sample points, of the
distance from where the point lands on the map to the nearest map pixel of the point's
class (working pixels, clipped). Points that land off the map cost ``clip x
outside_penalty``. Cost 0: every point lands on its own class.
"""

from __future__ import annotations

import torch

from localization.maps import SemanticMap
from localization.models.measurement.projection import flat_index, project
from localization.observation import Observation
from localization.state import Particles

CHUNK = 4096
"""Particles per batch: bounds the (chunk, K) temporaries."""


def swa_costs(
    particles: Particles,
    obs: Observation,
    semantic_map: SemanticMap,
    outside_penalty: float = 1.0,
) -> torch.Tensor:
    """(N,) float32 cost per particle, working pixels (0 .. clip x outside_penalty)."""
    fields = semantic_map.fields
    _channels, height, width = fields.shape
    flat = fields.reshape(-1)
    plane = height * width
    offset = (obs.channel * plane)[None, :]
    outside_cost = float(semantic_map.clip_px) * outside_penalty
    costs = []
    for start in range(0, len(particles), CHUNK):
        chunk = Particles(
            particles.col[start : start + CHUNK],
            particles.row[start : start + CHUNK],
            particles.alt[start : start + CHUNK],
            particles.yaw[start : start + CHUNK],
            particles.log_w[start : start + CHUNK],
        )
        cols, rows = project(chunk, obs, semantic_map.meters_per_pixel)
        index, inside = flat_index(cols, rows, width, height)
        distance = torch.take(flat, index + offset).to(torch.float32)
        distance = torch.where(inside, distance, torch.full_like(distance, outside_cost))
        costs.append(distance @ obs.weight)
    return torch.cat(costs) if costs else torch.empty(0, device=fields.device)
