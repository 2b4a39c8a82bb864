"""The SWA-PF loop: predict -> weigh -> estimate -> recover -> resample.

The loop holds no model code: it is given a cost function per frame (any measurement
model of :mod:`localization.models.measurement`) and odometry, and composes the pure
functions of the other modules.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import partial

import torch

from localization import adaptive, init, search
from localization.config import FilterConfig
from localization.consistency import ConsistencyMonitor, plausible
from localization.estimate import Estimate, Mode, estimate, single_mode
from localization.likelihood import LIKELIHOODS, LikelihoodParams, temper
from localization.maps import SemanticMap
from localization.models.motion import Odometry, altitude_window, clamp_altitude, predict
from localization.resampling import RESAMPLERS
from localization.state import CostFunction, Particles
from mafs_tools.errors import ConfigError

FILTER_THREADS = 1
"""Torch threads for the filter's own arithmetic. Its sums over all particles (weights,
log-sum-exp, spreads) are split across threads above 32,768 elements, so their float
results, and from them the whole run, would depend on the thread count: a serial run
and a ``--jobs`` worker (which gets a share of the cores) would differ. On one thread
they are the same everywhere; the measurement runs with the caller's threads (its
per-particle sums do not depend on them), and below 32,768 particles torch used one
thread for these sums anyway."""


RECHECK_FINALISTS = 8
"""Refined recheck candidates (the best) whose cost over the recent frames is computed."""
RIVAL_CLOUD_SIGMA = (3.0, 5.0, 3.0)
"""Spread (horizontal m, altitude m, yaw deg) of the cloud a recheck adds at a rival."""


@contextmanager
def torch_threads(count: int) -> Iterator[None]:
    """Run the block with ``count`` torch intra-op threads, then restore the setting.

    Both are set even when equal: numba's first parallel kernel resets the OpenMP thread
    count (which torch reads) to numba's own, so the setting may change inside the block."""
    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


@dataclass(frozen=True)
class StepResult:
    """One frame's outcome. ``inconsistent``: the cost at the estimate was far above the
    running reference; ``reseeded``: particles added by a recovery this frame."""

    estimate: Estimate
    particles: int
    ess: float
    beta: float
    mean_cost: float
    reseeded: int
    estimate_cost: float = float("nan")
    """Observation cost at the estimate (NaN before the filter first tracked a mode)."""
    inconsistent: bool = False
    rival: int = 0
    """Particles added this frame around a far place that a recheck found to fit the view
    as well as the estimate."""


def _circular_std_deg(yaw: torch.Tensor) -> float:
    rad = torch.deg2rad(yaw)
    r = torch.sqrt(torch.cos(rad).mean() ** 2 + torch.sin(rad).mean() ** 2).clamp(1e-9, 1.0)
    return float(torch.rad2deg(torch.sqrt(-2 * torch.log(r))))


def roughen(
    particles: Particles,
    constant: float,
    meters_per_pixel: float,
    minimum: tuple[float, float, float],
    generator: torch.Generator,
    max_alt: float | None = None,
) -> Particles:
    """Add jitter proportional to the cloud's spread in each dimension (after resampling);
    the altitude jitter is at most ``max_alt`` metres when given."""
    n = len(particles)
    factor = constant * n ** (-1 / 4)
    min_m, min_alt, min_yaw = minimum
    if n < 2:
        return particles
    sigma_xy = max(
        factor * float(torch.std(particles.col) + torch.std(particles.row)) / 2,
        min_m / meters_per_pixel,
    )
    sigma_alt = max(factor * float(torch.std(particles.alt)), min_alt)
    if max_alt is not None:
        sigma_alt = min(sigma_alt, max_alt)
    sigma_yaw = max(factor * _circular_std_deg(particles.yaw), min_yaw)

    def normal() -> torch.Tensor:
        return torch.randn(n, generator=generator, device=particles.device)

    return particles.replace(
        col=particles.col + normal() * sigma_xy,
        row=particles.row + normal() * sigma_xy,
        alt=(particles.alt + normal() * sigma_alt).clamp(min=10.0),
        yaw=torch.remainder(particles.yaw + normal() * sigma_yaw, 360.0),
    )


class ParticleFilter:
    """SWA-PF over a prepared semantic map. Reproducible from ``seed``."""

    def __init__(self, config: FilterConfig, semantic_map: SemanticMap, seed: int = 0) -> None:
        self.config = config
        self._exp_scale = config.likelihood.scale_for()
        self.map = semantic_map
        self.device = semantic_map.fields.device
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self.particles: Particles | None = None
        self.count = config.particles
        self.monitor = ConsistencyMonitor(
            ratio=config.recovery.divergence_ratio,
            floor=config.cost_floor,
            frames=config.recovery.divergence_frames,
            cooldown=config.recovery.cooldown,
        )
        self._streak = 0
        self._previous: Estimate | None = None
        self._frame = 0
        self._track_start = 0
        self._on_trial: int | None = None
        """Start frame of the track that held through a recovery's global re-seeding."""
        self._last_recovery = -1
        self._search_pending = False
        """A recovery's search has not yet confirmed a track (see ``_confirm``)."""
        self._climb_m = 0.0
        self._steps = 0
        self._recent: deque[tuple[CostFunction, Odometry | None]] = deque(
            maxlen=max(1, config.search.recheck.history)
        )
        """The latest frames' cost functions and the odometry into each (rechecks)."""

    # -- initialisation

    def initialise(
        self, centre_class: int | None = None, prior: init.PriorPose | None = None
    ) -> Particles:
        c = self.config
        n = c.particles
        if c.init.method == "uniform":
            self.particles = init.uniform(n, self.map, c.altitude.range_m, self.generator)
        elif c.init.method == "layered":
            self.particles = init.layered(
                n, self.map, c.altitude.range_m, self.generator, layers=c.init.layers
            )
        elif c.init.method == "semantic":
            if centre_class is None:
                raise ConfigError("semantic initialisation needs the class at the view centre")
            self.particles = init.semantic(
                n, self.map, c.altitude.range_m, self.generator, centre_class=centre_class
            )
        elif c.init.method == "prior":
            if prior is None:
                raise ConfigError(
                    "prior initialisation needs a prior pose (--prior LAT,LON,ALT,YAW)"
                )
            self.particles = init.prior(n, self.map, c.altitude.range_m, self.generator, pose=prior)
        else:
            raise ConfigError(f"unknown initialisation {c.init.method!r}")
        self.count = len(self.particles)
        return self.particles

    # -- one frame

    def step(
        self,
        odometry: Odometry | None,
        cost_fn: CostFunction,
        search_cost: CostFunction | None = None,
    ) -> StepResult:
        """Process one frame: ``odometry`` since the previous frame (None on the first);
        ``search_cost``: a cheap version of ``cost_fn`` for global searches over many poses
        (None: the searches draw uniform particles instead).

        The filter's arithmetic runs on :data:`FILTER_THREADS` torch threads, the cost
        functions on the caller's, so the result does not depend on the thread count."""
        caller_threads = torch.get_num_threads()

        def on_caller_threads(function: CostFunction) -> CostFunction:
            def measure(particles: Particles) -> torch.Tensor:
                with torch_threads(caller_threads):
                    return function(particles)

            return measure

        search = None if search_cost is None else on_caller_threads(search_cost)
        with torch_threads(FILTER_THREADS):
            return self._step(odometry, on_caller_threads(cost_fn), search)

    def _step(
        self, odometry: Odometry | None, cost_fn: CostFunction, search_cost: CostFunction | None
    ) -> StepResult:
        if self.particles is None:
            raise RuntimeError("call initialise() before step()")
        c = self.config
        mpp = self.map.meters_per_pixel
        particles = self.particles
        if self._frame == 0 and c.init.method == "uniform" and search_cost is not None:
            particles = self._draw_global(len(particles), search_cost, c.search.candidates)
        self._recent.append((cost_fn, odometry))
        if odometry is not None:
            particles = predict(particles, odometry, c.prediction_noise(), mpp, self.generator)
            self._climb_m += odometry.dalt_m
            self._steps += 1
        if c.altitude.bounded:
            particles = clamp_altitude(particles, self.altitude_window())
        prior_log_w = particles.log_w - torch.logsumexp(particles.log_w, dim=0)
        costs = cost_fn(particles)
        log_lik = self._log_likelihood(costs)
        beta = temper(prior_log_w, log_lik, c.likelihood.ess_share)
        log_w = prior_log_w + beta * log_lik
        particles = particles.replace(log_w=log_w - log_w.max())
        weights = particles.normalised_weights()
        mean_cost = float(torch.sum(weights * costs))

        raw = estimate(
            particles,
            mpp,
            self.generator,
            eps_m=c.modes.eps_m,
            converge_m=c.modes.converge_m,
            rival_share=c.modes.rival_share,
        )
        mode_costs: list[float] = []
        if len(raw.modes) >= 2:
            log_w, raw, mode_costs = self._keep_rivals(particles, log_w, raw, cost_fn)
            particles = particles.replace(log_w=log_w - log_w.max())
        tracking = self._track(raw, odometry)
        self._confirm(tracking)
        estimate_cost = float("nan")
        inconsistent = recover = False
        if tracking or self.monitor.reference() is not None:
            estimate_cost = (
                mode_costs[0] if mode_costs else float(cost_fn(_pose_particle(raw, self.device))[0])
            )
            inconsistent, recover = self.monitor.update(estimate_cost, tracking)
        result_estimate = replace(raw, converged=tracking and not inconsistent)
        reseeded = 0
        if c.recovery.enabled and recover:
            particles, reseeded = self._reseed(particles, log_w, beta, cost_fn, search_cost)
            self._last_recovery = self._frame
            self._on_trial = self._track_start if tracking else None
            self._search_pending = True
        self._frame += 1
        ess = particles.ess()
        if reseeded or ess < c.resampling.threshold * len(particles):
            particles = self._resample(particles, result_estimate)
        if c.search.explore.share > 0 and not result_estimate.converged:
            particles = self._explore(particles, search_cost)
        rival = 0
        if self._recheck_due(result_estimate, reseeded) and search_cost is not None:
            particles, rival = self._recheck(particles, result_estimate, search_cost)
        self.particles = particles
        return StepResult(
            result_estimate,
            len(particles),
            ess,
            beta,
            mean_cost,
            reseeded,
            estimate_cost,
            inconsistent,
            rival,
        )

    def _keep_rivals(
        self,
        particles: Particles,
        log_w: torch.Tensor,
        current: Estimate,
        cost_fn: CostFunction,
    ) -> tuple[torch.Tensor, Estimate, list[float]]:
        """Lift every mode that still explains the view to at least ``mode_floor_share``
        of the mass; returns the log weights, the estimate with the new masses (heaviest
        first) and the cost at each mode's centre in that order."""
        c = self.config
        modes = current.modes
        centres = Particles.concat([_pose_particle(m, self.device) for m in modes])
        costs = [float(v) for v in cost_fn(centres)]
        alive = plausible(costs, c.modes.rival_cost_ratio, c.cost_floor)
        groups = assign_modes(particles, modes, self.map.meters_per_pixel, 3 * c.modes.eps_m)
        weights = torch.softmax(log_w.double(), dim=0)
        log_w = log_w.clone()
        for k, keep in enumerate(alive):
            mass = float(weights[groups == k].sum())
            if keep and 0 < mass < c.modes.floor_share:
                log_w[groups == k] += math.log(c.modes.floor_share / mass)
        weights = torch.softmax(log_w.double(), dim=0)
        masses = [float(weights[groups == k].sum()) for k in range(len(modes))]
        order = sorted(range(len(modes)), key=lambda k: -masses[k])
        lifted = tuple(replace(modes[k], mass=masses[k], plausible=alive[k]) for k in order)
        updated = Estimate.at_mode(
            lifted[0],
            converged=single_mode(
                lifted,
                c.modes.converge_m,
                rival_share=c.modes.rival_share,
                meters_per_pixel=self.map.meters_per_pixel,
                place_m=c.modes.eps_m,
            ),
            modes=lifted,
            rival_share=current.rival_share,
        )
        return log_w, updated, [costs[k] for k in order]

    def altitude_window(self) -> tuple[float, float]:
        """Altitudes (m) a particle may hold now: the configured range moved by the
        odometry's climb so far (the range itself when the range is no flight-long bound)."""
        c = self.config
        if not c.altitude.bounded:
            return c.altitude.range_m
        noise = c.altitude.noise_m if c.altitude.noise_m is not None else c.motion.altitude_m
        return altitude_window(c.altitude.range_m, self._climb_m, self._steps, noise)

    def _log_likelihood(self, costs: torch.Tensor) -> torch.Tensor:
        c = self.config
        return LIKELIHOODS[c.likelihood.function](
            costs, LikelihoodParams(gamma=c.likelihood.gamma, scale=self._exp_scale)
        )

    def _confirm(self, tracking: bool) -> None:
        """After a recovery, the first track that holds ``converge_frames`` frames against
        the global re-seed is the best place there is: the one that held through the
        recovery (the re-seed found nothing better) or the one the re-seed found (a
        track started at or after the recovery). The view's cost level has changed (new
        terrain), so the monitor restarts its reference from it; until then the old
        reference keeps judging, and the estimate is not declared converged."""
        if not self._search_pending or not tracking:
            return
        held = self._on_trial is not None and self._track_start == self._on_trial
        found = self._track_start >= self._last_recovery
        if (
            held or found
        ) and self._frame - self._last_recovery >= self.config.modes.converge_frames:
            self.monitor.restart()
            self._on_trial = None
            self._search_pending = False

    def _track(self, current: Estimate, odometry: Odometry | None) -> bool:
        """Whether the filter tracks one mode: a single tight mode (``current.converged``)
        for ``converge_frames`` frames in a row, each found where the odometry predicted
        the previous one. A mode found in one frame and lost in the next is not a fix."""
        previous, self._previous = self._previous, current
        if not current.converged:
            self._streak = 0
            return False
        if previous is None or not previous.converged:
            self._streak = 1
            self._track_start = self._frame
            return self._streak >= self.config.modes.converge_frames
        mpp = self.map.meters_per_pixel
        col, row = previous.col, previous.row
        if odometry is not None:
            east, north = odometry.east_north(previous.yaw)
            col, row = col + east / mpp, row - north / mpp
        jump_m = math.hypot(current.col - col, current.row - row) * mpp
        if jump_m < self.config.modes.converge_m:
            self._streak += 1
        else:
            self._streak = 1
            self._track_start = self._frame
        return self._streak >= self.config.modes.converge_frames

    def _reseed(
        self,
        particles: Particles,
        log_w: torch.Tensor,
        beta: float,
        cost_fn: CostFunction,
        search_cost: CostFunction | None,
    ) -> tuple[Particles, int]:
        """Recovery: add ``reseed_share x particles`` fresh particles, weighed by this
        frame's view like the others and holding as much prior mass as the current cloud.

        The fresh particles are the best of a global search (:meth:`_draw_global`), or
        without a search cost the best-fitting ``1 / reseed_candidates`` of uniform
        candidates. The current cloud is kept: if it was right after all, it wins again,
        and the false alarm cost one frame of extra particles.
        """
        c = self.config
        count = round(c.recovery.reseed_share * c.particles)
        if search_cost is not None and c.search.candidates > 0:
            fresh = self._draw_global(count, search_cost, c.search.candidates)
            fresh_costs = cost_fn(fresh)
        else:
            candidates = init.uniform(
                count * c.recovery.reseed_candidates,
                self.map,
                self.altitude_window(),
                self.generator,
            )
            candidate_costs = cost_fn(candidates)
            best = torch.topk(candidate_costs, count, largest=False).indices
            fresh, fresh_costs = candidates.take(best), candidate_costs[best]
        fresh_log_w = beta * self._log_likelihood(fresh_costs) - math.log(count)
        shift = torch.maximum(log_w.max(), fresh_log_w.max())
        self.count = c.particles
        return (
            Particles.concat(
                [particles.replace(log_w=log_w - shift), fresh.replace(log_w=fresh_log_w - shift)]
            ),
            count,
        )

    def _draw_global(
        self, count: int, search_cost: CostFunction | None, candidates: int
    ) -> Particles:
        """``count`` equally weighted particles over the whole map (the altitude window,
        all yaws): the best of ``candidates`` uniform poses under ``search_cost``, or
        uniform ones without it."""
        window = self.altitude_window()
        if search_cost is None or not _searches(candidates, count):
            return init.uniform(count, self.map, window, self.generator)
        ranked = search.best_of_uniform(
            candidates, count, search_cost, self.map, window, self.generator
        )
        return ranked.particles

    def _explore(self, particles: Particles, search_cost: CostFunction | None) -> Particles:
        """Replace the lightest ``explore_share`` of the particles by fresh ones drawn over
        the whole map (:meth:`_draw_global` of ``explore_candidates``)."""
        count = min(
            len(particles) // 2, round(self.config.search.explore.share * self.config.particles)
        )
        if count == 0:
            return particles
        keep = torch.argsort(particles.log_w, descending=True)[: len(particles) - count]
        fresh = self._draw_global(count, search_cost, self.config.search.explore.candidates)
        weight = float(particles.log_w[keep].min())
        if search_cost is not None and _searches(self.config.search.explore.candidates, count):
            weight += math.log(self.config.search.explore.weight)
        fresh = fresh.replace(log_w=torch.full((count,), weight, device=self.device))
        return Particles.concat([particles.take_weighted(keep), fresh])

    def _recheck_due(self, current: Estimate, reseeded: int) -> bool:
        """Converged: at the first declaration and every ``recheck_frames`` tracked frames
        after; searching (several modes, or none tight): every ``recheck_frames`` frames
        once ``recheck_history`` frames have been seen. Never in a recovery's frame."""
        c = self.config
        if reseeded or c.search.recheck.frames <= 0:
            return False
        if current.converged:
            tracked = self._frame - 1 - self._track_start
            return (
                tracked % c.search.recheck.frames
                == (c.modes.converge_frames - 1) % c.search.recheck.frames
            )
        return (
            self._frame >= c.search.recheck.history and self._frame % c.search.recheck.frames == 0
        )

    def _recheck(
        self, particles: Particles, current: Estimate, search_cost: CostFunction
    ) -> tuple[Particles, int]:
        """Ask a global search for a place more than three DBSCAN radii from every mode
        that, once refined, fits the recent views at least as well (``recheck_ratio``) as
        the estimate refined the same way; add a cloud there holding ``mode_floor_share``
        of the mass and of the particles. The modes then compete (no convergence is
        declared while both explain the view) and the views to come decide. Returns the
        particles and the count added (0: no rival)."""
        c = self.config
        mpp = self.map.meters_per_pixel
        window = self.altitude_window()
        ranked = search.best_of_uniform(
            c.search.recheck.candidates,
            4 * c.search.recheck.keep,
            search_cost,
            self.map,
            window,
            self.generator,
        )
        far = torch.ones(len(ranked), dtype=torch.bool, device=self.device)
        for mode in current.modes or (current,):
            gap = torch.hypot(ranked.particles.col - mode.col, ranked.particles.row - mode.row)
            far &= gap * mpp > 3 * c.modes.eps_m
        ranked = ranked.take(torch.nonzero(far).reshape(-1)[: c.search.recheck.keep])
        if len(ranked) == 0:
            return particles, 0
        refine = partial(search.refine, cost=search_cost, meters_per_pixel=mpp, alt_range=window)
        finalists = refine(ranked, generator=self.generator).take(
            torch.arange(min(RECHECK_FINALISTS, len(ranked)), device=self.device)
        )
        held = _pose_particle(current, self.device)
        held_refined = refine(search.Ranked(held, search_cost(held)), generator=self.generator)
        recent = search.sequence_cost(list(self._recent), mpp)
        rival_costs = recent(finalists.particles)
        held_cost = float(torch.min(recent(Particles.concat([held, held_refined.particles]))))
        best = int(torch.argmin(rival_costs))
        if not float(rival_costs[best]) <= c.search.recheck.ratio * max(held_cost, c.cost_floor):
            return particles, 0
        count = max(10, round(c.modes.floor_share * len(particles)))
        cloud = search.scatter(
            finalists.particles.take(torch.tensor([best], device=self.device)),
            count,
            RIVAL_CLOUD_SIGMA,
            mpp,
            window,
            self.generator,
        )
        share = c.modes.floor_share
        total = torch.logsumexp(particles.log_w, dim=0)
        log_w = total + math.log(share / (1 - share)) - math.log(count)
        cloud = cloud.replace(log_w=torch.full((count,), float(log_w), device=self.device))
        return Particles.concat([particles, cloud]), count

    def _resample(self, particles: Particles, current: Estimate) -> Particles:
        c = self.config
        if c.adaptive.scheme == "shrink" and (
            current.converged or not c.adaptive.shrink_after_convergence
        ):
            self.count = adaptive.shrink(
                self.count, c.adaptive.shrink_factor, c.adaptive.min_particles
            )
        elif c.adaptive.scheme == "kld":
            self.count = adaptive.kld_count(
                particles,
                self.map.meters_per_pixel,
                floor=c.adaptive.min_particles,
                ceiling=c.particles,
            )
        if len(current.modes) < 2:
            index = RESAMPLERS[c.resampling.scheme](
                particles.normalised_weights(), self.count, self.generator
            )
            return self._roughen(particles.take(index))
        groups = assign_modes(
            particles, current.modes, self.map.meters_per_pixel, 3 * c.modes.eps_m
        )
        weights = particles.normalised_weights()
        masses = [float(weights[groups == g].sum()) for g in range(len(current.modes) + 1)]
        background = round(masses[-1] * self.count)
        budget = [
            *adaptive.mode_budget(
                masses[:-1],
                self.count - background,
                c.modes.floor_share,
                [m.plausible for m in current.modes],
            ),
            background,
        ]
        parts: list[Particles] = []
        for g, n in enumerate(budget):
            members = torch.nonzero(groups == g).reshape(-1)
            if n == 0 or len(members) == 0 or masses[g] <= 0:
                continue
            local = weights[members] / masses[g]
            index = members[RESAMPLERS[c.resampling.scheme](local, n, self.generator)]
            part = self._roughen(particles.take(index))
            parts.append(part.replace(log_w=torch.full_like(part.log_w, math.log(masses[g] / n))))
        return Particles.concat(parts)

    def _roughen(self, particles: Particles) -> Particles:
        c = self.config
        return roughen(
            particles,
            c.roughening.constant,
            self.map.meters_per_pixel,
            (c.roughening.min_m, c.roughening.min_alt_m, c.roughening.min_yaw_deg),
            self.generator,
            max_alt=c.altitude.noise_m,
        )


def _searches(candidates: int, count: int) -> bool:
    """Whether drawing ``count`` particles from ``candidates`` is a search (a choice of the
    best), not ``count`` plain uniform draws."""
    return candidates > count


def _pose_particle(pose: Estimate | Mode, device: torch.device) -> Particles:
    """A one-particle set at ``pose`` (to ask a cost function about the estimate)."""

    def one(value: float) -> torch.Tensor:
        return torch.tensor([value], dtype=torch.float32, device=device)

    return Particles(one(pose.col), one(pose.row), one(pose.alt), one(pose.yaw), one(0.0))


def assign_modes(
    particles: Particles, modes: tuple[Mode, ...], meters_per_pixel: float, radius_m: float
) -> torch.Tensor:
    """(N,) int64 index of the mode each particle belongs to: the nearest mode centre in
    (x, y, altitude) metres, when within ``radius_m`` or three times the mode's spread;
    ``len(modes)`` for particles near none (the background)."""
    col = torch.tensor([m.col for m in modes], device=particles.device)
    row = torch.tensor([m.row for m in modes], device=particles.device)
    alt = torch.tensor([m.alt for m in modes], device=particles.device)
    reach = torch.tensor([max(radius_m, 3 * m.spread_m) for m in modes], device=particles.device)
    d2 = (
        ((particles.col[:, None] - col[None]) * meters_per_pixel) ** 2
        + ((particles.row[:, None] - row[None]) * meters_per_pixel) ** 2
        + (particles.alt[:, None] - alt[None]) ** 2
    )
    nearest = torch.argmin(d2, dim=1)
    inside = d2.gather(1, nearest[:, None]).reshape(-1) <= reach[nearest] ** 2
    return torch.where(inside, nearest, torch.full_like(nearest, len(modes)))


def spread_m(particles: Particles, meters_per_pixel: float) -> float:
    """RMS horizontal distance of all particles from their weighted mean, metres."""
    w = particles.normalised_weights()
    col = torch.sum(w * particles.col)
    row = torch.sum(w * particles.row)
    var = torch.sum(w * ((particles.col - col) ** 2 + (particles.row - row) ** 2))
    return math.sqrt(float(var)) * meters_per_pixel
