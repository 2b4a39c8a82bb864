"""Structured global search: the view correlated with the map at every translation.

At a fixed yaw and altitude, SWA's cost is a correlation: the view's sample points sit
at fixed offsets from the nadir point, so the cost at every translation is
``sum_j w_j D_{c_j}(p + offset_j)`` over the distance fields ``D``, one shifted field
per point. :func:`translation_costs` evaluates it for every translation of a coarse
grid at once (a shifted-row sum, parallel over rows); :func:`grid_peaks` does so for a
grid of yaws x altitudes and keeps the lowest local minima; :func:`structured_search`
refines those peaks at full resolution on a finer yaw/translation lattice and then by
local search. Unlike uniform candidates, which land in the true pose's 3-5 m, 3 deg
basin with a probability of ~1e-8 on a map of look-alike places, the grid visits
every aligned pose, so a look-alike never hides the truth.

Pure functions of arrays, a cost function and a generator; the filter decides when.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import torch
from numpy.typing import NDArray

from localization.config import GridConfig
from localization.maps import SemanticMap
from localization.observation import Observation
from localization.search import Ranked, RefineSteps, refine
from localization.state import CostFunction, Particles

_STRIP_CELLS = 64
"""Coarse rows averaged per strip (bounds the float32 temporaries on a big map)."""


@dataclass(frozen=True)
class CoarseFields:
    """The map's distance fields averaged over ``factor`` x ``factor`` working-pixel
    blocks: ``values`` (C, Hc, Wc) float32, working pixels (the fields' own units), inside
    a border of ``pad`` cells holding ``outside`` (the cost of a point off the map). Cell
    (r, c) stands for the translation at working pixel ((c + 0.5) factor, (r + 0.5)
    factor)."""

    values: NDArray[np.float32]
    factor: int
    pad: int
    outside: float

    @property
    def shape(self) -> tuple[int, int]:
        """(Hc, Wc): cells of the coarse grid without the border."""
        _, height, width = self.values.shape
        return height - 2 * self.pad, width - 2 * self.pad

    @classmethod
    def build(cls, semantic_map: SemanticMap, factor: int, pad: int) -> CoarseFields:
        """Block means of ``semantic_map``'s fields (partial blocks at the right and
        bottom edges count the off-map cost for their missing pixels), bordered by
        ``pad`` cells of the off-map cost."""
        if factor < 1 or pad < 0:
            raise ValueError(f"factor must be >= 1 and pad >= 0, got {factor} and {pad}")
        interior = semantic_map.interior.cpu().numpy()
        channels, height, width = interior.shape
        rows, cols = -(-height // factor), -(-width // factor)
        outside = float(semantic_map.outside_px)
        values = np.full((channels, rows + 2 * pad, cols + 2 * pad), outside, dtype=np.float32)
        for channel in range(channels):
            for top in range(0, rows, _STRIP_CELLS):  # strips: small temporaries on big maps
                count = min(_STRIP_CELLS, rows - top)
                block = np.full((count * factor, cols * factor), outside, dtype=np.float32)
                strip = interior[channel, top * factor : (top + count) * factor]
                block[: strip.shape[0], :width] = strip
                means = block.reshape(count, factor, cols, factor).mean(axis=(1, 3))
                values[channel, pad + top : pad + top + count, pad : pad + cols] = means
        return cls(values, factor, pad, outside)


@numba.njit(parallel=True, cache=True, nogil=True, boundscheck=False)
def _shifted_sums(
    values: NDArray[np.float32],
    pad: int,
    dy: NDArray[np.int64],
    dx: NDArray[np.int64],
    channel: NDArray[np.int64],
    weight: NDArray[np.float32],
    out: NDArray[np.float32],
) -> None:
    """``out[y, r, c] = sum_j weight[j] values[channel[j], pad + r + dy[y, j], pad + c +
    dx[y, j]]`` for every grid pose y and cell (r, c); offsets lie within ``pad``."""
    poses, rows, cols = out.shape
    for task in numba.prange(poses * rows):
        y = task // rows
        r = task % rows
        # A local row summed by whole-row array expressions, which numba vectorises (about
        # 3.5x the element loop on ``out``'s row; the same float32 sums in the same order).
        line = np.zeros(cols, dtype=np.float32)
        for j in range(channel.shape[0]):
            start = pad + dx[y, j]
            line += weight[j] * values[channel[j], pad + r + dy[y, j], start : start + cols]
        out[y, r, :] = line


def point_offsets(
    obs: Observation, yaw_deg: NDArray[np.float64], alt_m: float, cell_px: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(Y, K) int64 column and row offsets, in cells of ``cell_px`` working pixels, of the
    view's K points from the nadir point at each of the Y yaws (degrees) at ``alt_m``
    metres (``cell_px`` holds the working pixel's metres: ``alt_m`` is divided by the
    metres per cell). The arithmetic of :func:`localization.projection.project`, rounded
    to the nearest cell."""
    yaw = np.deg2rad(np.asarray(yaw_deg, dtype=np.float64))[:, None]
    right = obs.right.cpu().numpy().astype(np.float64)[None, :]
    forward = obs.forward.cpu().numpy().astype(np.float64)[None, :]
    scale = alt_m / cell_px
    a, b = scale * np.cos(yaw), scale * np.sin(yaw)
    cols = np.floor(0.5 + a * right + b * forward).astype(np.int64)
    rows = np.floor(0.5 + b * right - a * forward).astype(np.int64)
    return cols, rows


def reach_cells(obs: Observation, max_alt_m: float, cell_m: float) -> int:
    """The largest offset (cells of ``cell_m`` metres) a point of the view reaches at
    ``max_alt_m`` at any yaw: the border :class:`CoarseFields` needs."""
    radius = float(torch.max(torch.hypot(obs.right, obs.forward))) if len(obs) else 0.0
    return math.ceil(radius * max_alt_m / cell_m) + 1


def translation_costs(
    coarse: CoarseFields,
    obs: Observation,
    yaw_deg: NDArray[np.float64],
    alt_m: float,
    meters_per_pixel: float,
) -> NDArray[np.float32]:
    """(Y, Hc, Wc) float32 cost of the view at every coarse translation for each of the
    Y yaws (degrees) at ``alt_m`` metres: the weighted mean distance (working pixels) of
    its points to their class, as :func:`localization.measurement.swa.swa_costs` with
    every point rounded to the coarse grid (``meters_per_pixel``: of the working grid)."""
    dx, dy = point_offsets(obs, yaw_deg, alt_m, coarse.factor * meters_per_pixel)
    if max(int(np.abs(dx).max(initial=0)), int(np.abs(dy).max(initial=0))) > coarse.pad:
        raise ValueError(f"the view reaches beyond the coarse fields' border of {coarse.pad}")
    rows, cols = coarse.shape
    out = np.empty((len(yaw_deg), rows, cols), dtype=np.float32)
    _shifted_sums(
        coarse.values,
        coarse.pad,
        dy,
        dx,
        obs.channel.cpu().numpy().astype(np.int64),
        obs.weight.cpu().numpy().astype(np.float32),
        out,
    )
    return out


@dataclass(frozen=True)
class PoseGrid:
    """The yaws (Y,) degrees and altitudes (A,) metres a structured search visits."""

    yaws_deg: NDArray[np.float64]
    alts_m: NDArray[np.float64]

    @classmethod
    def spanning(
        cls,
        window: tuple[float, float],
        alt_ratio: float,
        yaw_step_deg: float,
        yaw_range: tuple[float, float] | None = None,
    ) -> PoseGrid:
        """Altitudes spaced by the factor ``alt_ratio`` (the footprint's relative change)
        from the centre of their band across ``window`` (low, high metres); yaws every
        ``yaw_step_deg`` over a circle, or over ``yaw_range`` (start, width) degrees."""
        low, high = window
        bands = max(1, math.ceil(math.log(high / low) / math.log(alt_ratio))) if high > low else 1
        edges = np.geomspace(low, high, bands + 1)
        alts = np.sqrt(edges[:-1] * edges[1:])
        if yaw_range is None:
            count = max(1, math.ceil(360.0 / yaw_step_deg))
            yaws = np.arange(count) * (360.0 / count)
        else:
            start, width = yaw_range
            count = max(1, math.ceil(width / yaw_step_deg))
            yaws = np.remainder(start + (np.arange(count) + 0.5) * (width / count), 360.0)
        return cls(yaws.astype(np.float64), alts.astype(np.float64))


def _local_minima(best: NDArray[np.float32], radius: int) -> NDArray[np.bool_]:
    """(Hc, Wc) True where a cell is the lowest within ``radius`` cells."""
    import cv2

    size = 2 * radius + 1
    lowest = cv2.erode(best, np.ones((size, size), np.uint8), borderType=cv2.BORDER_REPLICATE)
    return best <= lowest


def grid_peaks(
    coarse: CoarseFields,
    obs: Observation,
    grid: PoseGrid,
    meters_per_pixel: float,
    keep: int,
    nms_cells: int = 1,
) -> Ranked:
    """The ``keep`` lowest local minima (within ``nms_cells``) over the coarse
    translations of the best cost over ``grid``'s yaws and altitudes at each, best
    first, as working-grid poses at their cells' centres (on ``obs``'s device)."""
    rows, cols = coarse.shape
    best = np.full((rows, cols), np.inf, dtype=np.float32)
    pose = np.zeros((rows, cols), dtype=np.int64)
    yaws = len(grid.yaws_deg)
    for a_index, alt in enumerate(grid.alts_m):
        costs = translation_costs(coarse, obs, grid.yaws_deg, float(alt), meters_per_pixel)
        lowest = costs.argmin(axis=0)
        value = np.take_along_axis(costs, lowest[None], axis=0)[0]
        better = value < best
        best[better] = value[better]
        pose[better] = a_index * yaws + lowest[better]
    peaks = np.flatnonzero(_local_minima(best, nms_cells).reshape(-1))
    order = peaks[np.argsort(best.reshape(-1)[peaks], kind="stable")[:keep]]
    r, c = np.divmod(order, cols)
    chosen = pose.reshape(-1)[order]
    f = coarse.factor

    def tensor(values: NDArray[np.generic]) -> torch.Tensor:
        return torch.as_tensor(np.asarray(values, dtype=np.float32), device=obs.right.device)

    particles = Particles(
        tensor((c + 0.5) * f),
        tensor((r + 0.5) * f),
        tensor(grid.alts_m[chosen // yaws]),
        tensor(grid.yaws_deg[chosen % yaws]),
        torch.zeros(len(order), device=obs.right.device),
    )
    return Ranked(particles, tensor(best.reshape(-1)[order]))


def lattice(
    peaks: Particles,
    xy_px: float,
    xy_steps: int,
    yaw_deg: float,
    yaw_steps: int,
    alt_m: float,
    alt_steps: int,
) -> Particles:
    """Every peak at the offsets of a regular lattice, peak-major ((K x L,): offset l of
    peak k at ``k * L + l``): ``xy_steps`` x ``xy_steps`` translations ``xy_px`` working
    pixels apart, ``yaw_steps`` yaws ``yaw_deg`` apart and ``alt_steps`` altitudes
    ``alt_m`` apart, each centred on the peak."""

    def centred(step: float, count: int) -> torch.Tensor:
        return (torch.arange(count, dtype=torch.float32) - (count - 1) / 2) * step

    d_col, d_row, d_yaw, d_alt = torch.meshgrid(
        centred(xy_px, xy_steps),
        centred(xy_px, xy_steps),
        centred(yaw_deg, yaw_steps),
        centred(alt_m, alt_steps),
        indexing="ij",
    )
    offsets = len(d_col.reshape(-1))

    def spread(base: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        return (base[:, None] + delta.reshape(1, -1).to(base.device)).reshape(-1)

    return Particles(
        spread(peaks.col, d_col),
        spread(peaks.row, d_row),
        spread(peaks.alt, d_alt),
        torch.remainder(spread(peaks.yaw, d_yaw), 360.0),
        torch.zeros(len(peaks) * offsets, device=peaks.device),
    )


def fine_lattice(
    peaks: Ranked, settings: GridConfig, grid: PoseGrid, meters_per_pixel: float
) -> Particles:
    """The full-resolution lattice around each coarse peak that covers its cell and
    half a coarse step of yaw and altitude either way."""
    xy_steps = max(1, math.ceil(settings.cell_m / settings.fine_xy_m)) + 1
    yaw_steps = max(1, math.ceil(settings.yaw_step_deg / settings.fine_yaw_deg))
    alt_steps = 3 if len(grid.alts_m) > 1 else 1
    alt_m = float(np.median(grid.alts_m)) * (settings.alt_ratio - 1) / 2
    return lattice(
        peaks.particles,
        settings.fine_xy_m / meters_per_pixel,
        xy_steps,
        settings.fine_yaw_deg,
        yaw_steps,
        alt_m,
        alt_steps,
    )


SHORTLIST = 4
"""Lattice poses per peak, the best under the cheap search cost, scored under the full
cost (the cheap cost places a peak to a few metres; the full cost picks among them)."""


def best_per_peak(
    candidates: Particles, peaks: int, search_cost: CostFunction, cost: CostFunction
) -> Ranked:
    """(peaks,) the best of each peak's consecutive run of lattice poses in
    ``candidates`` (peak-major): its :data:`SHORTLIST` best under ``search_cost``, then
    the best of those under ``cost``; in peak order, with their ``cost``."""
    device = candidates.device
    cheap = search_cost(candidates).reshape(peaks, -1)
    short = min(SHORTLIST, cheap.shape[1])
    picked = torch.topk(cheap, short, dim=1, largest=False).indices
    offsets = torch.arange(peaks, device=device)[:, None] * cheap.shape[1]
    shortlist = candidates.take((offsets + picked).reshape(-1))
    costs = cost(shortlist).reshape(peaks, short)
    choice = torch.argmin(costs, dim=1)
    index = torch.arange(peaks, device=device) * short + choice
    return Ranked(shortlist.take(index), costs.gather(1, choice[:, None])[:, 0])


def structured_search(
    coarse: CoarseFields,
    obs: Observation,
    costs: tuple[CostFunction, CostFunction],
    grid: PoseGrid,
    settings: GridConfig,
    meters_per_pixel: float,
    window: tuple[float, float],
    generator: torch.Generator,
    peaks: int | None = None,
) -> Ranked:
    """The best poses of the view over the whole map, one per coarse peak (``peaks``,
    default ``settings.peaks``), best first,
    with their costs under the frame's full cost. ``costs``: (the cheap search cost of
    ``obs``'s points, the full cost; on a map of look-alike places only the dense view
    tells the true block by its trees and gaps). The coarse peaks of
    :func:`grid_peaks`, each replaced by the best pose of its :func:`fine_lattice`
    (:func:`best_per_peak`), then moved downhill under the full cost
    (:func:`localization.search.refine`). Altitudes stay in ``window``."""
    search_cost, cost = costs
    found = grid_peaks(coarse, obs, grid, meters_per_pixel, peaks or settings.peaks)
    if len(found) == 0:
        return found
    candidates = fine_lattice(found, settings, grid, meters_per_pixel)
    low, high = window
    candidates = candidates.replace(alt=candidates.alt.clamp(low, high))
    best = best_per_peak(candidates, len(found), search_cost, cost)
    steps = RefineSteps(
        xy_m=settings.fine_xy_m / 2, alt_m=max(1.0, alt_m_step(grid, settings) / 2), yaw_deg=1.8
    )
    return refine(best, cost, meters_per_pixel, window, generator, steps)


def alt_m_step(grid: PoseGrid, settings: GridConfig) -> float:
    """The coarse altitude step (metres) at the grid's median altitude."""
    return float(np.median(grid.alts_m)) * (settings.alt_ratio - 1)


class MapCorrelator:
    """The structured search over one map: its coarse fields are built on first use and
    again, with a wider border, when a view reaches further than the border."""

    def __init__(self, semantic_map: SemanticMap, settings: GridConfig) -> None:
        self.map = semantic_map
        self.settings = settings
        self.factor = max(1, round(settings.cell_m / semantic_map.meters_per_pixel))
        self._coarse: CoarseFields | None = None

    def coarse(self, view: Observation, max_alt_m: float) -> CoarseFields:
        """The coarse fields with a border wide enough for ``view`` at ``max_alt_m``."""
        pad = reach_cells(view, max_alt_m, self.factor * self.map.meters_per_pixel)
        if self._coarse is None or self._coarse.pad < pad:
            self._coarse = CoarseFields.build(self.map, self.factor, pad)
        return self._coarse

    def search(
        self,
        view: Observation,
        costs: tuple[CostFunction, CostFunction],
        window: tuple[float, float],
        generator: torch.Generator,
        yaw_range: tuple[float, float] | None = None,
        peaks: int | None = None,
    ) -> Ranked:
        """:func:`structured_search` of ``view`` (``costs``: its search cost, the full
        cost) over altitudes ``window`` (metres) and all yaws, or ``yaw_range`` (start,
        width degrees), keeping ``peaks`` (default ``settings.peaks``)."""
        s = self.settings
        grid = PoseGrid.spanning(window, s.alt_ratio, s.yaw_step_deg, yaw_range)
        coarse = self.coarse(view, window[1])
        mpp = self.map.meters_per_pixel
        return structured_search(coarse, view, costs, grid, s, mpp, window, generator, peaks)
