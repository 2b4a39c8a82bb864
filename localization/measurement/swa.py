"""The SWA measurement: semantic-weighted distance fields under the UAV mask.

A particle's cost is the weighted mean, over the observation's sample points, of the
distance from where the point lands on the map to the nearest map pixel of the point's
class (working pixels, clipped). Points off the map cost the map's ``outside_px``. Cost
0: every point lands on its own class.

Two implementations of the same arithmetic, chosen by the device of the map's fields:

- CPU tensors: :func:`swa_costs_fused`, a numba kernel parallel over particles that
  projects each point, clamps it into the fields' one-pixel border (which holds the
  off-map cost), gathers its distance and accumulates the weighted cost in one pass, so
  no (N, K) temporary is ever written. Particles are visited cell by cell of the map
  (:func:`locality_order`), so overlapping views read the fields from cache.
- Any other device (CUDA): :func:`swa_costs_torch`, vectorised over particles and points:
  the projection of all points is one matrix product per chunk, the index arithmetic is
  done in float32, exact while a field plane has fewer than 2**24 pixels.

Both floor the same float32 coordinates ``col0 + a r + b f``, ``row0 + b r - a f``. The
torch path sums in float32; the kernel sums exactly, in integers (:data:`WEIGHT_UNIT`), so
its costs do not depend on how the compiler orders the sum (a freshly compiled and a
cached kernel, a CPU with other vector units, any thread count give the same bits). Costs
agree to ~1e-4 px, except where a point within float32 rounding of a pixel edge falls on
the other side of it (the costs then differ by that point's weight times the field step
there).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numba
import numpy as np
import torch
from numpy.typing import NDArray

from localization.maps import MODEL_CLASSES, SemanticMap, class_channel_lut
from localization.observation import DEFAULT_CLASS_WEIGHTS, Observation
from localization.state import Particles
from mafs_tools.classes import SemanticClass, uav_to_sat_lut
from mafs_tools.errors import InputError
from mafs_tools.modelcard import Validation

CHUNK = 512
"""Particles per batch of the torch path on CPU: keeps the (chunk, K) temporaries in cache."""
GPU_CHUNK = 65536
"""Particles per batch on a GPU: few kernel launches, (chunk, K) temporaries of ~0.3 GB."""
_FLOAT_EXACT = 1 << 24
WEIGHT_UNIT = 2.0**-32
"""The fused kernel holds each point weight as an integer multiple of this (relative error
<= 2**-33 / weight, ~1e-6 for a thousand points) and sums ``weight x distance`` in int64,
which is exact and so the same in any order. Floating-point reassociation (``fastmath``)
let the compiler pick the order of a float32 sum: the costs then differed between a
freshly compiled and a disk-cached kernel, so a ``--jobs`` worker (cached) and the serial
run (fresh) drifted apart."""


class FieldGrid(Protocol):
    """What the SWA cost reads of a map: ``fields`` (C, H + 2, W + 2) uint8 distance
    fields with a one-pixel off-map border, on a grid of ``meters_per_pixel``
    (:class:`~localization.maps.SemanticMap`, or one of its :class:`FieldLevel`)."""

    @property
    def fields(self) -> torch.Tensor: ...

    @property
    def meters_per_pixel(self) -> float: ...


def swa_costs(particles: Particles, obs: Observation, semantic_map: FieldGrid) -> torch.Tensor:
    """(N,) float32 cost per particle, working pixels (0 .. ``outside_px``).

    CPU fields go through the fused numba kernel, any other device through torch.
    """
    if semantic_map.fields.device.type == "cpu":
        return swa_costs_fused(particles, obs, semantic_map)
    return swa_costs_torch(particles, obs, semantic_map)


def _coefficients(
    particles: Particles, meters_per_pixel: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(N,) float32 ``a = s cos(yaw)``, ``b = s sin(yaw)`` (``s = alt / m per px``) and the
    padded-grid origin columns and rows of every particle."""
    scale = particles.alt / meters_per_pixel
    yaw = torch.deg2rad(particles.yaw)
    return scale * torch.cos(yaw), scale * torch.sin(yaw), particles.col + 1.0, particles.row + 1.0


def swa_costs_torch(
    particles: Particles, obs: Observation, semantic_map: FieldGrid
) -> torch.Tensor:
    """(N,) float32 costs with torch operations on the fields' device (the CUDA path)."""
    fields = semantic_map.fields
    _, height, width = fields.shape  # padded sizes
    plane = height * width
    flat = fields.reshape(-1)
    offset = obs.channel * plane
    points = torch.stack([obs.right, obs.forward])  # (2, K)
    a, b, col0, row0 = _coefficients(particles, semantic_map.meters_per_pixel)
    exact_float = plane < _FLOAT_EXACT
    chunk = CHUNK if fields.device.type == "cpu" else GPU_CHUNK
    costs = []
    for start in range(0, len(particles), chunk):
        part = slice(start, start + chunk)
        # col = x + a r + b f ; row = y + b r - a f  (see projection.project)
        cols = torch.addmm(col0[part, None], torch.stack([a[part], b[part]], 1), points)
        rows = torch.addmm(row0[part, None], torch.stack([b[part], -a[part]], 1), points)
        cols.nan_to_num_(0.0).clamp_(0, width - 1)  # a NaN pose costs the off-map border
        rows.nan_to_num_(0.0).clamp_(0, height - 1)
        if exact_float:
            index = torch.addcmul(cols.floor_(), rows.floor_(), torch.tensor(float(width)))
            index = index.to(torch.int64).add_(offset)
        else:
            index = rows.to(torch.int64).mul_(width).add_(cols.to(torch.int64)).add_(offset)
        costs.append(torch.take(flat, index).to(torch.float32) @ obs.weight)
    return torch.cat(costs) if costs else torch.empty(0, device=fields.device)


@numba.njit(parallel=True, cache=True, nogil=True, boundscheck=False)
def _fused_kernel(
    flat: NDArray[np.uint8],
    height: int,
    width: int,
    order: NDArray[np.int64],
    a: NDArray[np.float32],
    b: NDArray[np.float32],
    col0: NDArray[np.float32],
    row0: NDArray[np.float32],
    right: NDArray[np.float32],
    forward: NDArray[np.float32],
    offset: NDArray[np.int64],
    weight_units: NDArray[np.int64],
    out: NDArray[np.float32],
) -> None:
    """``out[i] = WEIGHT_UNIT sum_j weight_units[j] flat[offset[j] + row_ij * width +
    col_ij]`` for every particle i, visited in ``order`` (flat: the padded (C, H + 2,
    W + 2) fields; ``height``, ``width``: padded sizes; coordinates clamped into the
    border, a NaN coordinate (a particle of NaN or infinite pose) onto the border's
    off-map cost, so no pose can read outside ``flat``). No fastmath: the coordinates are
    computed as written, the sum is in int64."""
    max_col = np.float32(width - 1)
    max_row = np.float32(height - 1)
    zero = np.float32(0.0)
    unit = np.float64(WEIGHT_UNIT)
    for n in numba.prange(order.shape[0]):
        i = order[n]
        ai = a[i]
        bi = b[i]
        ci = col0[i]
        ri = row0[i]
        total = np.int64(0)
        for j in range(right.shape[0]):
            r = right[j]
            f = forward[j]
            x = ci + (ai * r + bi * f)
            y = ri + (bi * r - ai * f)
            col = min(x if x > zero else zero, max_col)  # NaN fails x > 0: the border
            row = min(y if y > zero else zero, max_row)
            pixel = offset[j] + np.int64(row) * width + np.int64(col)
            total += weight_units[j] * np.int64(flat[pixel])
        out[i] = np.float32(np.float64(total) * unit)


def weight_units(weight: torch.Tensor) -> NDArray[np.int64]:
    """(K,) int64 point weights in :data:`WEIGHT_UNIT` (``weight``: (K,) non-negative,
    summing to about 1, so every particle's sum stays far inside int64)."""
    return np.rint(weight.cpu().numpy().astype(np.float64) / WEIGHT_UNIT).astype(np.int64)


LOCALITY_CELL_PX = 64
"""The fused kernel visits particles cell by cell of this size (working pixels), so
neighbouring particles, whose views overlap, read the fields while they are in cache."""


def locality_order(col: NDArray[np.float32], row: NDArray[np.float32]) -> NDArray[np.int64]:
    """(N,) int64 permutation visiting particles in row-major order of
    :data:`LOCALITY_CELL_PX` cells (a cost order only: every cost is the same)."""
    col, row = (np.clip(np.nan_to_num(v), -_FLOAT_EXACT, _FLOAT_EXACT) for v in (col, row))
    cell_col = np.floor_divide(col, LOCALITY_CELL_PX).astype(np.int64)
    cell_row = np.floor_divide(row, LOCALITY_CELL_PX).astype(np.int64)
    span = int(cell_col.max() - cell_col.min()) + 1 if len(col) else 1
    return np.argsort(
        (cell_row - cell_row.min(initial=0)) * span + cell_col - cell_col.min(initial=0),
        kind="stable",
    ).astype(np.int64)


def swa_costs_fused(
    particles: Particles, obs: Observation, semantic_map: FieldGrid
) -> torch.Tensor:
    """(N,) float32 costs with the fused numba kernel (CPU fields only)."""
    fields = semantic_map.fields
    if fields.device.type != "cpu":
        raise ValueError(f"the fused SWA kernel runs on CPU fields, these are on {fields.device}")
    _, height, width = fields.shape  # padded sizes
    a, b, col0, row0 = (
        np.ascontiguousarray(t.numpy(), dtype=np.float32)
        for t in _coefficients(particles, semantic_map.meters_per_pixel)
    )
    out = np.empty(len(particles), dtype=np.float32)
    if len(particles) == 0:
        return torch.from_numpy(out)
    offset = obs.channel.numpy().astype(np.int64) * (height * width)
    _fused_kernel(
        fields.reshape(-1).numpy(),
        height,
        width,
        locality_order(col0, row0),
        a,
        b,
        col0,
        row0,
        np.ascontiguousarray(obs.right.numpy(), dtype=np.float32),
        np.ascontiguousarray(obs.forward.numpy(), dtype=np.float32),
        offset,
        weight_units(obs.weight),
        out,
    )
    return torch.from_numpy(out)


# ----------------------------------------------------------------- a coarser level of the fields

COARSE_FACTOR = 4
"""Working pixels per side of a coarse level's cell. The fields change by at most one
working pixel per pixel, so their block means keep the ranking: on the agreement
frames (20,000 particles, 256 points) the costs' Spearman against the full cost is the
same to 1e-4 at factors 1, 2 and 4, and the gathers of a 16x smaller array run ~2.6x
faster per point (docs/benchmarks.md, issue 24)."""


LEVEL_STRIP_ROWS = 64
"""Cells of a field level built per strip (a 20,000-px-wide map: 20 MB of float32)."""


@dataclass(frozen=True)
class FieldLevel:
    """A map's distance fields at ``factor`` working pixels per cell: ``fields`` (C, h +
    2, w + 2) uint8, each cell the rounded mean of its block of working-grid fields (still
    in working pixels; blocks cut by the map's edge repeat its last pixels), the border
    the map's off-map cost; ``meters_per_pixel`` of a cell."""

    fields: torch.Tensor
    meters_per_pixel: float
    factor: int

    @classmethod
    def of(
        cls,
        semantic_map: SemanticMap,
        factor: int = COARSE_FACTOR,
        strip_rows: int = LEVEL_STRIP_ROWS,
    ) -> FieldLevel:
        """The level of ``semantic_map`` at ``factor`` (>= 1), on the map's device; built
        on the CPU ``strip_rows`` cells high at a time (memory of one strip's float32
        copy, whatever the map's size; memory-mapped fields are read once)."""
        if factor < 1 or strip_rows < 1:
            raise ValueError(f"a field level needs factor and strip_rows >= 1, got {factor}")
        fields = semantic_map.fields
        channels, padded_height, padded_width = fields.shape
        height, width = padded_height - 2, padded_width - 2
        h, w = -(-height // factor), -(-width // factor)
        out = np.full((channels, h + 2, w + 2), semantic_map.outside_px, dtype=np.uint8)
        for c in range(channels):
            for top in range(0, h, strip_rows):
                cells = min(strip_rows, h - top)
                rows = slice(1 + top * factor, 1 + min((top + cells) * factor, height))
                strip = fields[c, rows, 1 : width + 1].cpu().numpy().astype(np.float32)
                pad = ((0, cells * factor - strip.shape[0]), (0, w * factor - width))
                blocks = np.pad(strip, pad, mode="edge").reshape(cells, factor, w, factor)
                out[c, 1 + top : 1 + top + cells, 1:-1] = np.rint(blocks.mean(axis=(1, 3)))
        level = torch.from_numpy(out).to(fields.device)
        return cls(level, semantic_map.meters_per_pixel * factor, factor)


def level_costs(particles: Particles, obs: Observation, level: FieldLevel) -> torch.Tensor:
    """(N,) float32 SWA costs of ``particles`` (working-grid poses) read from ``level``
    (working pixels, as :func:`swa_costs`; a cheaper approximation of it)."""
    scaled = particles.replace(col=particles.col / level.factor, row=particles.row / level.factor)
    return swa_costs(scaled, obs, level)


# ----------------------------------------------------------------- the segmenter's quality


@dataclass(frozen=True)
class ChannelConfusion:
    """A segmenter's validation confusion in the fields' channels (:data:`MODEL_CLASSES`):
    (S, S) float64 pixel counts, rows = true channel, columns = predicted channel.

    Built from the (C, C) matrix of UAV class ids that the model card (or a route's
    ``labels/confusion.json``) carries, with roof folded into building and vehicle into
    road as the measurement folds the masks.
    """

    counts: NDArray[np.float64]

    @classmethod
    def from_uav_matrix(cls, matrix: NDArray[np.integer]) -> ChannelConfusion:
        """Fold a (C, C) UAV-id confusion matrix (rows = truth, columns = prediction) into
        the channels; classes without a channel (none today) are dropped."""
        m = np.asarray(matrix, dtype=np.float64)
        if m.ndim != 2 or m.shape[0] != m.shape[1] or (m < 0).any():
            raise InputError(f"a confusion matrix is (C, C) pixel counts, got shape {m.shape}")
        channel = class_channel_lut()[uav_to_sat_lut()[: m.shape[0]]]
        keep = channel >= 0
        s = len(MODEL_CLASSES)
        counts = np.zeros((s, s))
        np.add.at(counts, (channel[keep][:, None], channel[keep][None, :]), m[keep][:, keep])
        return cls(counts)

    def precision(self) -> NDArray[np.float64]:
        """(S,) share of the pixels predicted as each channel that truly are it (0 for a
        channel never predicted)."""
        predicted = self.counts.sum(0)
        return np.divide(
            np.diag(self.counts), predicted, out=np.zeros(len(predicted)), where=predicted > 0
        )

    def class_weights(
        self, base: Mapping[SemanticClass, float] = DEFAULT_CLASS_WEIGHTS
    ) -> dict[SemanticClass, float]:
        """SWA's per-class weights alpha, measured: ``base`` (how distinctive a class is on
        the map) times the class's precision (how often a point the segmenter gives that
        class really is it). A class the model confuses weighs less; a class it never
        predicts keeps its base weight (no point will carry it)."""
        precision = self.precision()
        predicted = self.counts.sum(0) > 0
        return {
            cls: base.get(cls, 1.0) * (float(precision[c]) if predicted[c] else 1.0)
            for c, cls in enumerate(MODEL_CLASSES)
        }


def validation_confusion(validation: Validation | None) -> ChannelConfusion | None:
    """The :class:`ChannelConfusion` of a segmenter's validation (its model card's, or a
    route's ``labels/confusion.json``); None without one."""
    if validation is None:
        return None
    return ChannelConfusion.from_uav_matrix(np.asarray(validation.confusion_matrix))
