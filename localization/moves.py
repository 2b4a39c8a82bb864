"""The filter's moves over the whole map: the global start, exploration, a recovery's
re-seeding and the recheck for a far rival.

Each move draws its particles from one global search: the structured search
(:mod:`localization.correlation`: the view correlated with the map at every translation
for a grid of yaws x altitudes) when the measurement carries its view's sample points
(SWA), else the best of many uniform poses under the frame's cheap search cost
(:meth:`SearchMoves.rank`, :mod:`localization.search`), or uniform draws when the
measurement has no search cost (the RGB baselines). The filter decides when a move
runs; a move only changes the particle set it is given.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from functools import partial

import torch

from localization import initial, search
from localization.config import FilterConfig, GridConfig
from localization.correlation import MapCorrelator
from localization.estimate import Estimate
from localization.maps import SemanticMap
from localization.modes import mode_reach_m, pose_particles
from localization.motion import Odometry
from localization.resampling import systematic
from localization.search import Ranked
from localization.state import CostFunction, Measurement, Particles
from mafs_tools.errors import ConfigError

AltitudeWindow = tuple[float, float]
"""The altitudes (low, high) metres a particle may hold now."""

RECHECK_FINALISTS = 8
"""Refined recheck candidates (the best) whose cost over the recent frames is computed."""
RIVAL_CLOUD_SIGMA = (3.0, 5.0, 3.0)
"""Spread (horizontal m, altitude m, yaw deg) of the cloud a recheck adds at a rival."""


def is_search(candidates: int, count: int) -> bool:
    """Whether drawing ``count`` particles from ``candidates`` is a search (a choice of the
    best), not ``count`` plain uniform draws."""
    return candidates > count


class SearchMoves:
    """The global moves of one flight; ``recent`` keeps the latest frames' cost functions
    and the odometry into each, for the recheck's comparison over several views (and the
    sequence matching's longer one)."""

    def __init__(
        self, config: FilterConfig, semantic_map: SemanticMap, generator: torch.Generator
    ) -> None:
        if config.likelihood.scale is None:
            raise ConfigError("filter.likelihood.scale is unset: resolve it before the moves")
        self.config = config
        self.scale = config.likelihood.scale
        """The likelihood's cost per e-fold, for sharing particles among the peaks."""
        self.map = semantic_map
        self.generator = generator
        self.recent: deque[tuple[CostFunction, Odometry | None]] = deque(
            maxlen=max(1, config.search.recheck.history, config.search.sequence.backtrack_frames)
        )
        self.correlator = MapCorrelator(semantic_map, config.search.grid)
        self.frames = 0
        self.peaks: Ranked | None = None
        """The latest :meth:`draw`'s structured peaks (None: it drew otherwise)."""

    def remember(self, cost: CostFunction, odometry: Odometry | None) -> None:
        """Keep this frame's cost function and the odometry into it (rechecks)."""
        self.recent.append((cost, odometry))
        self.frames += 1

    def structured(self, measurement: Measurement) -> bool:
        """Whether the structured search can serve ``measurement`` (it carries its view
        and a search cost, and ``search.grid.enabled``)."""
        grid = self.config.search.grid
        return grid.enabled and measurement.view is not None and measurement.search is not None

    def correlate(
        self,
        measurement: Measurement,
        window: AltitudeWindow,
        yaw_range: tuple[float, float] | None = None,
        peaks: int | None = None,
    ) -> Ranked:
        """The structured search's ``peaks`` (default ``search.grid.peaks``) for
        ``measurement``, refined under its full cost, best first, over ``yaw_range``
        ((start, width) degrees; None: the heading's, or every yaw)."""
        if measurement.view is None or measurement.search is None:
            raise ValueError("the structured search needs the view and a search cost")
        yaws = measurement.yaw_range() if yaw_range is None else yaw_range
        costs = (measurement.search, measurement.cost)
        return self.correlator.search(measurement.view, costs, window, self.generator, yaws, peaks)

    def around(self, ranked: Ranked, count: int, window: AltitudeWindow) -> Particles:
        """``count`` equally weighted particles at and around ``ranked``'s poses: every
        pose once (the best ``count`` when there are more), then scattered copies
        (``search.grid.spread_m``) of poses drawn in proportion to their likelihood
        under the filter's scale, so the places that fit the view get the particles to
        resolve their basins (a data-driven proposal, as the best-of-uniform draw is)."""
        device = ranked.particles.device
        poses = ranked.particles.replace(log_w=torch.zeros(len(ranked), device=device))
        if count <= len(ranked):
            return poses.take(torch.arange(count, device=device))
        spread = self.config.search.grid.spread_m
        share = torch.softmax(-(ranked.costs - ranked.costs.min()).double() / self.scale, dim=0)
        drawn = systematic(share.float(), count - len(ranked), self.generator)
        cloud = search.scatter(
            ranked.particles.take(drawn),
            1,
            (spread, 1.5 * spread, spread),
            self.map.meters_per_pixel,
            window,
            self.generator,
        )
        return Particles.concat([poses, cloud])

    def rank(
        self,
        candidates: int,
        keep: int,
        cost: CostFunction,
        window: AltitudeWindow,
        yaw_range: tuple[float, float] | None = None,
    ) -> Ranked:
        """The uniform ranking: the ``keep`` best of ``candidates`` uniform poses over the
        map, ``window`` and all yaws (or ``yaw_range``) under ``cost``, best first."""
        return search.best_of_uniform(
            candidates, keep, cost, self.map, window, self.generator, yaw_range
        )

    def draw(
        self,
        count: int,
        measurement: Measurement,
        candidates: int,
        window: AltitudeWindow,
        structured: bool = True,
    ) -> Particles:
        """``count`` equally weighted particles over the whole map (``window``, all
        yaws): around the structured search's peaks (:meth:`around`) when it serves the
        measurement and ``structured``, else the best of ``candidates`` under its search
        cost, or uniform ones without one (or when ``candidates`` are no more than
        ``count``)."""
        search_cost, yaws = measurement.search, measurement.yaw_range()
        self.peaks = None
        if search_cost is None or not is_search(candidates, count):
            return initial.uniform(count, self.map, window, self.generator, yaw_range=yaws)
        if structured and self.structured(measurement):
            peaks = min(count, self.config.search.grid.peaks)
            self.peaks = self.correlate(measurement, window, peaks=peaks)
            return self.around(self.peaks, count, window)
        return self.rank(candidates, count, search_cost, window, yaws).particles

    def explore(
        self, particles: Particles, measurement: Measurement, window: AltitudeWindow
    ) -> Particles:
        """Replace the lightest ``search.explore.share`` of the configured particles by
        fresh ones drawn over the whole map (:meth:`draw` of ``search.explore.candidates``;
        structured every ``search.grid.explore_frames`` frames), weighted like the
        lightest kept particle (a searched draw ``search.explore.weight`` times that)."""
        settings = self.config.search.explore
        count = min(len(particles) // 2, round(settings.share * self.config.particles))
        if count == 0:
            return particles
        keep = torch.argsort(particles.log_w, descending=True)[: len(particles) - count]
        every = self.config.search.grid.explore_frames
        structured = every > 0 and (self.frames - 1) % every == 0
        fresh = self.draw(count, measurement, settings.candidates, window, structured)
        weight = float(particles.log_w[keep].min())
        if measurement.search is not None and is_search(settings.candidates, count):
            weight += math.log(settings.weight)
        fresh = fresh.replace(log_w=torch.full((count,), weight, device=particles.device))
        return Particles.concat([particles.take(keep), fresh])

    def reseed(
        self,
        particles: Particles,
        log_w: torch.Tensor,
        log_likelihood: Callable[[torch.Tensor], torch.Tensor],
        measurement: Measurement,
        window: AltitudeWindow,
    ) -> tuple[Particles, int]:
        """Recovery: add ``recovery.reseed_share x particles`` fresh particles, weighed by
        this frame's view like the others (``log_likelihood``: costs -> the tempered
        log-likelihood this frame used) and holding as much prior mass as the current
        cloud (``log_w``: its unnormalised log weights). Returns the particles and the
        count added.

        The fresh particles come from a global search (:meth:`draw`), or without
        a search cost the best-fitting ``1 / recovery.reseed_candidates`` of uniform
        candidates. The current cloud is kept: if it was right after all, it wins again,
        and the false alarm cost one frame of extra particles."""
        c = self.config
        count = round(c.recovery.reseed_share * c.particles)
        cost = measurement.cost
        if measurement.search is not None and c.search.candidates > 0:
            fresh = self.draw(count, measurement, c.search.candidates, window)
            fresh_costs = cost(fresh)
        else:
            candidates = initial.uniform(
                count * c.recovery.reseed_candidates,
                self.map,
                window,
                self.generator,
                yaw_range=measurement.yaw_range(),
            )
            candidate_costs = cost(candidates)
            best = torch.topk(candidate_costs, count, largest=False).indices
            fresh, fresh_costs = candidates.take(best), candidate_costs[best]
        fresh_log_w = log_likelihood(fresh_costs) - math.log(count)
        shift = torch.maximum(log_w.max(), fresh_log_w.max())
        kept = particles.replace(log_w=log_w - shift)
        return Particles.concat([kept, fresh.replace(log_w=fresh_log_w - shift)]), count

    def recheck(
        self,
        particles: Particles,
        current: Estimate,
        measurement: Measurement,
        window: AltitudeWindow,
        ruled_out: Callable[[Particles], torch.Tensor] | None = None,
    ) -> tuple[Particles, int]:
        """Ask a global search for a place more than three DBSCAN radii from every mode
        that, once refined, fits the recent views at least as well
        (``search.recheck.ratio``) as the estimate refined the same way; add a cloud there
        holding ``modes.floor_share`` of the mass and of the particles. The modes then
        compete (no convergence is declared while both explain the view) and the views
        to come decide. ``ruled_out`` (poses (M,) -> (M,) bool, the sequence matching's
        :meth:`~localization.sequence.SequenceMatcher.ruled_out`) may strike places that
        fit as well but no better than the estimate; one that fits better is always a
        rival (a wrong fix must end). Returns the particles and the count added."""
        c = self.config
        mpp = self.map.meters_per_pixel
        search_cost = measurement.search
        if search_cost is None:
            return particles, 0
        ranked = self._far_candidates(current, measurement, window)
        if len(ranked) == 0:
            return particles, 0
        refine = partial(search.refine, cost=search_cost, meters_per_pixel=mpp, alt_range=window)
        finalists = refine(ranked, generator=self.generator).take(
            torch.arange(min(RECHECK_FINALISTS, len(ranked)), device=particles.device)
        )
        held = pose_particles([current.mode], particles.device)
        held_refined = refine(Ranked(held, search_cost(held)), generator=self.generator)
        recent = search.sequence_cost(list(self.recent)[-c.search.recheck.history :], mpp)
        rival_costs = recent(finalists.particles)
        held_cost = float(torch.min(recent(Particles.concat([held, held_refined.particles]))))
        rivals = rival_costs <= c.search.recheck.ratio * max(held_cost, c.cost_floor)
        asked = rivals & (rival_costs >= held_cost)
        if ruled_out is not None and bool(asked.any()):
            index = torch.nonzero(asked).reshape(-1)
            rivals[index[ruled_out(finalists.particles.take(index))]] = False
        if not bool(rivals.any()):
            return particles, 0
        best = int(torch.argmin(torch.where(rivals, rival_costs, torch.inf)))
        count = max(10, round(c.modes.floor_share * len(particles)))
        rival = finalists.particles.take(torch.tensor([best], device=particles.device))
        cloud = search.scatter(rival, count, RIVAL_CLOUD_SIGMA, mpp, window, self.generator)
        share = c.modes.floor_share
        total = torch.logsumexp(particles.log_w, dim=0)
        log_w = total + math.log(share / (1 - share)) - math.log(count)
        cloud = cloud.replace(log_w=torch.full((count,), float(log_w), device=particles.device))
        return Particles.concat([particles, cloud]), count

    def _far_candidates(
        self, current: Estimate, measurement: Measurement, window: AltitudeWindow
    ) -> Ranked:
        """The best ``search.recheck.keep`` poses of a recheck's global search that lie
        more than :func:`localization.modes.mode_reach_m` from every mode, best first:
        the structured search near the estimate's heading and height
        (``search.grid.recheck_yaw_deg``, one coarse altitude step), or the uniform
        ranking."""
        settings = self.config.search.recheck
        if self.structured(measurement):
            grid = recheck_grid(self.config.search.grid, current, measurement, window)
            ranked = self.correlate(*grid, peaks=4 * settings.keep)
        elif measurement.search is not None:
            ranked = self.rank(
                settings.candidates,
                4 * settings.keep,
                measurement.search,
                window,
                measurement.yaw_range(),
            )
        else:
            raise ValueError("a recheck needs a search cost")
        far = torch.ones(len(ranked), dtype=torch.bool, device=ranked.costs.device)
        reach_m = mode_reach_m(self.config.modes)
        for mode in current.modes or (current.mode,):
            gap = torch.hypot(ranked.particles.col - mode.col, ranked.particles.row - mode.row)
            far &= gap * self.map.meters_per_pixel > reach_m
        return ranked.take(torch.nonzero(far).reshape(-1)[: settings.keep])


def recheck_grid(
    grid: GridConfig, current: Estimate, measurement: Measurement, window: AltitudeWindow
) -> tuple[Measurement, AltitudeWindow, tuple[float, float]]:
    """The structured recheck's arguments: the altitudes within one coarse step of the
    estimate's (inside ``window``) and the headings within ``grid.recheck_yaw_deg`` of
    its (the compass's, when the frame has one)."""
    alt, yaw = current.mode.alt, current.mode.yaw
    low = min(max(window[0], alt / grid.alt_ratio), window[1])
    high = max(min(window[1], alt * grid.alt_ratio), low)
    span = grid.recheck_yaw_deg
    heading = measurement.yaw_range()
    return measurement, (low, high), (yaw - span, 2 * span) if heading is None else heading
