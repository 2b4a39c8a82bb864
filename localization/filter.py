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
from dataclasses import dataclass, field, replace
from functools import partial

import torch

from localization import adaptive, init, search
from localization.consistency import ConsistencyMonitor, plausible
from localization.estimate import Estimate, Mode, estimate, single_mode
from localization.likelihood import LIKELIHOODS, LikelihoodParams, temper
from localization.maps import SemanticMap
from localization.models.motion import (
    MotionNoise,
    Odometry,
    altitude_window,
    clamp_altitude,
    predict,
)
from localization.names import (
    LIKELIHOOD_SCALE,
    AdaptiveScheme,
    InitMethod,
    LikelihoodName,
    Method,
    ResamplerName,
)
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
class FilterConfig:
    """Every setting of the filter. Defaults are what ``mafs localize`` uses."""

    particles: int = 5000
    min_particles: int = 1000
    adaptive: AdaptiveScheme = "shrink"
    shrink_factor: float = 0.8
    init: InitMethod = "uniform"
    altitude_range_m: tuple[float, float] = (100.0, 500.0)
    layers: int = 4
    likelihood: LikelihoodName = "exponential"
    gamma: float = 1.0
    """Normalisation constant of the inverse-square likelihood (working pixels)."""
    exp_scale: float | None = None
    """Cost per e-fold of the exponential likelihood (the measurement model's cost units);
    None: the model's own scale, :data:`localization.names.LIKELIHOOD_SCALE`."""
    ess_share: float = 0.3
    """Tempering keeps the effective sample size above this share of the particles."""
    resample_threshold: float = 0.6
    resampler: ResamplerName = "systematic"
    roughening: float = 0.15
    """Gordon's roughening constant K: jitter sigma = K * spread * N^(-1/4)."""
    roughen_min_m: float = 0.5
    roughen_min_alt_m: float = 0.5
    roughen_min_yaw_deg: float = 0.3
    motion: MotionNoise = field(default_factory=MotionNoise)
    altitude_noise_m: float | None = 1.0
    """Altitude follows the odometry's height deltas (a barometer): this is their assumed
    1-sigma error per frame, used as the altitude noise of the prediction and as the cap
    of the altitude roughening, so a particle cannot drift to whatever height makes a
    wrong place fit. None: the motion noise and free roughening (the paper's way)."""
    altitude_bounded: bool = True
    """Keep every particle inside ``altitude_range_m`` shifted by the odometry's measured
    climb (and widened by its accumulated error): the range is a prior on the whole
    flight, not only on the first frame."""
    dbscan_eps_m: float = 12.0
    converge_m: float = 15.0
    rival_share: float = 0.05
    """A second DBSCAN cluster holding this share of the mass is a competing mode: no
    convergence is declared while one exists."""
    converge_frames: int = 3
    """Convergence is declared once a single tight mode has held this many consecutive
    frames, each where the odometry predicts it."""
    mode_floor_share: float = 0.1
    """While modes compete, every mode that still explains the view (see
    ``rival_cost_ratio``) holds at least this share of the mass, and resampling is done
    mode by mode with at least this share of the particles each: a look-alike place is
    not dropped on the luck of a few frames."""
    rival_cost_ratio: float = 1.5
    """A mode explains the view while the cost at its centre is within this multiple of
    the best mode's."""
    recovery: bool = True
    divergence_ratio: float = 2.5
    """A frame whose cost at the estimate is over this multiple of the running reference
    (median of the recent consistent tracked frames) is inconsistent."""
    divergence_floor: float = 0.1
    """The reference is never taken below this cost (working px)."""
    divergence_frames: int = 3
    """Consecutive inconsistent frames that start a recovery."""
    recovery_cooldown: int = 6
    """Frames after a recovery before the next may start (the search needs them)."""
    reseed_share: float = 0.5
    reseed_candidates: int = 4
    """A recovery draws this many uniform candidates per fresh particle and keeps the
    best-fitting ones."""
    shrink_after_convergence: bool = True
    """Apply the shrinking schedule only once the estimate has converged (the paper shrinks
    from the first step, which can starve the search of the right mode)."""
    explore_share: float = 0.05
    """While not converged, this share of the configured particles is drawn afresh every
    frame (see ``explore_candidates``), so a wrong early mode cannot lock the search."""
    search_candidates: int = 400_000
    """A uniform start (``init`` uniform; the layered, semantic and prior starts are kept
    as chosen) and a recovery's re-seeding draw their particles as the best of this many
    uniform poses under the frame's search cost (a cheap version of the measurement,
    :mod:`localization.search`); 0, or a measurement without a search cost: uniform."""
    explore_candidates: int = 20_000
    """The explored particles are the best of this many uniform poses under the search
    cost (0: uniform draws)."""
    explore_weight: float = 0.1
    """Searched explored particles start at this multiple of the lightest kept particle's
    weight: they were chosen for fitting this frame's view, and the next view, which
    overlaps it, would otherwise count that fit a second time, so one blurred or
    mis-segmented frame would hand the mass to look-alikes."""
    recheck_frames: int = 10
    """Every this many frames (counted from the first declaration while converged) a
    global search asks whether a place far from every mode fits the recent views as well
    as the estimate; one that does is added as a rival mode (0: never)."""
    recheck_candidates: int = 50_000
    recheck_keep: int = 32
    """Best candidates of a recheck that are refined and compared with the estimate."""
    recheck_history: int = 5
    """Frames a recheck compares over (:func:`localization.search.sequence_cost`): a
    look-alike that fits one view rarely fits several in a row."""
    recheck_ratio: float = 1.1
    """A far place is a rival when its cost over the recent frames is at most this
    multiple of the estimate's: one within 10 % is a look-alike that the views have not
    ruled out yet (a street of identical houses), so no convergence is declared while it
    lives."""

    def likelihood_scale(self, method: Method = "swa") -> float:
        """``exp_scale``, or ``method``'s scale when it is unset."""
        return LIKELIHOOD_SCALE[method] if self.exp_scale is None else self.exp_scale

    def __post_init__(self) -> None:
        if self.exp_scale is not None and not self.exp_scale > 0:
            raise ConfigError(f"exp_scale must be positive, got {self.exp_scale}")
        if self.particles < 10 or self.min_particles < 10:
            raise ConfigError("the filter needs at least 10 particles")
        if self.resampler not in RESAMPLERS:
            raise ConfigError(f"unknown resampler {self.resampler!r}: use {', '.join(RESAMPLERS)}")
        if self.likelihood not in LIKELIHOODS:
            raise ConfigError(
                f"unknown likelihood {self.likelihood!r}: use {', '.join(LIKELIHOODS)}"
            )
        self._check_search()
        low, high = self.altitude_range_m
        if not 0 < low <= high:
            raise ConfigError(
                f"altitude range must satisfy 0 < low <= high, got {self.altitude_range_m}"
            )

    def _check_search(self) -> None:
        counts = {
            "search_candidates": self.search_candidates,
            "explore_candidates": self.explore_candidates,
            "recheck_frames": self.recheck_frames,
            "recheck_candidates": self.recheck_candidates,
        }
        for name, value in counts.items():
            if value < 0:
                raise ConfigError(f"{name} must be 0 or more, got {value}")
        if self.recheck_keep < 1 or self.recheck_history < 1:
            raise ConfigError(
                "recheck_keep and recheck_history must be at least 1, got "
                f"{self.recheck_keep} and {self.recheck_history}"
            )
        if not 0 < self.explore_weight <= 1:
            raise ConfigError(f"explore_weight must be in (0, 1], got {self.explore_weight}")
        if not self.recheck_ratio > 0:
            raise ConfigError(f"recheck_ratio must be positive, got {self.recheck_ratio}")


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
        self._exp_scale = config.likelihood_scale()
        self.map = semantic_map
        self.device = semantic_map.fields.device
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self.particles: Particles | None = None
        self.count = config.particles
        self.monitor = ConsistencyMonitor(
            ratio=config.divergence_ratio,
            floor=config.divergence_floor,
            frames=config.divergence_frames,
            cooldown=config.recovery_cooldown,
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
            maxlen=max(1, config.recheck_history)
        )
        """The latest frames' cost functions and the odometry into each (rechecks)."""

    # -- initialisation

    def initialise(
        self, centre_class: int | None = None, prior: init.PriorPose | None = None
    ) -> Particles:
        c = self.config
        n = c.particles
        if c.init == "uniform":
            self.particles = init.uniform(n, self.map, c.altitude_range_m, self.generator)
        elif c.init == "layered":
            self.particles = init.layered(
                n, self.map, c.altitude_range_m, self.generator, layers=c.layers
            )
        elif c.init == "semantic":
            if centre_class is None:
                raise ConfigError("semantic initialisation needs the class at the view centre")
            self.particles = init.semantic(
                n, self.map, c.altitude_range_m, self.generator, centre_class=centre_class
            )
        elif c.init == "prior":
            if prior is None:
                raise ConfigError(
                    "prior initialisation needs a prior pose (--prior LAT,LON,ALT,YAW)"
                )
            self.particles = init.prior(n, self.map, c.altitude_range_m, self.generator, pose=prior)
        else:
            raise ConfigError(f"unknown initialisation {c.init!r}")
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
        if self._frame == 0 and c.init == "uniform" and search_cost is not None:
            particles = self._draw_global(len(particles), search_cost, c.search_candidates)
        self._recent.append((cost_fn, odometry))
        if odometry is not None:
            motion = c.motion
            if c.altitude_noise_m is not None:
                motion = replace(motion, altitude_m=c.altitude_noise_m)
            particles = predict(particles, odometry, motion, mpp, self.generator)
            self._climb_m += odometry.dalt_m
            self._steps += 1
        if c.altitude_bounded:
            particles = clamp_altitude(particles, self.altitude_window())
        prior_log_w = particles.log_w - torch.logsumexp(particles.log_w, dim=0)
        costs = cost_fn(particles)
        log_lik = self._log_likelihood(costs)
        beta = temper(prior_log_w, log_lik, c.ess_share)
        log_w = prior_log_w + beta * log_lik
        particles = particles.replace(log_w=log_w - log_w.max())
        weights = particles.normalised_weights()
        mean_cost = float(torch.sum(weights * costs))

        raw = estimate(
            particles,
            mpp,
            self.generator,
            eps_m=c.dbscan_eps_m,
            converge_m=c.converge_m,
            rival_share=c.rival_share,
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
        if c.recovery and recover:
            particles, reseeded = self._reseed(particles, log_w, beta, cost_fn, search_cost)
            self._last_recovery = self._frame
            self._on_trial = self._track_start if tracking else None
            self._search_pending = True
        self._frame += 1
        ess = particles.ess()
        if reseeded or ess < c.resample_threshold * len(particles):
            particles = self._resample(particles, result_estimate)
        if c.explore_share > 0 and not result_estimate.converged:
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
        alive = plausible(costs, c.rival_cost_ratio, c.divergence_floor)
        groups = assign_modes(particles, modes, self.map.meters_per_pixel, 3 * c.dbscan_eps_m)
        weights = torch.softmax(log_w.double(), dim=0)
        log_w = log_w.clone()
        for k, keep in enumerate(alive):
            mass = float(weights[groups == k].sum())
            if keep and 0 < mass < c.mode_floor_share:
                log_w[groups == k] += math.log(c.mode_floor_share / mass)
        weights = torch.softmax(log_w.double(), dim=0)
        masses = [float(weights[groups == k].sum()) for k in range(len(modes))]
        order = sorted(range(len(modes)), key=lambda k: -masses[k])
        lifted = tuple(replace(modes[k], mass=masses[k], plausible=alive[k]) for k in order)
        updated = Estimate.at_mode(
            lifted[0],
            converged=single_mode(
                lifted,
                c.converge_m,
                rival_share=c.rival_share,
                meters_per_pixel=self.map.meters_per_pixel,
                place_m=c.dbscan_eps_m,
            ),
            modes=lifted,
            rival_share=current.rival_share,
        )
        return log_w, updated, [costs[k] for k in order]

    def altitude_window(self) -> tuple[float, float]:
        """Altitudes (m) a particle may hold now: the configured range moved by the
        odometry's climb so far (the range itself when the range is no flight-long bound)."""
        c = self.config
        if not c.altitude_bounded:
            return c.altitude_range_m
        noise = c.altitude_noise_m if c.altitude_noise_m is not None else c.motion.altitude_m
        return altitude_window(c.altitude_range_m, self._climb_m, self._steps, noise)

    def _log_likelihood(self, costs: torch.Tensor) -> torch.Tensor:
        c = self.config
        return LIKELIHOODS[c.likelihood](
            costs, LikelihoodParams(gamma=c.gamma, scale=self._exp_scale)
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
        if (held or found) and self._frame - self._last_recovery >= self.config.converge_frames:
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
            return self._streak >= self.config.converge_frames
        mpp = self.map.meters_per_pixel
        col, row = previous.col, previous.row
        if odometry is not None:
            east, north = odometry.east_north(previous.yaw)
            col, row = col + east / mpp, row - north / mpp
        jump_m = math.hypot(current.col - col, current.row - row) * mpp
        if jump_m < self.config.converge_m:
            self._streak += 1
        else:
            self._streak = 1
            self._track_start = self._frame
        return self._streak >= self.config.converge_frames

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
        count = round(c.reseed_share * c.particles)
        if search_cost is not None and c.search_candidates > 0:
            fresh = self._draw_global(count, search_cost, c.search_candidates)
            fresh_costs = cost_fn(fresh)
        else:
            candidates = init.uniform(
                count * c.reseed_candidates, self.map, self.altitude_window(), self.generator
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
        count = min(len(particles) // 2, round(self.config.explore_share * self.config.particles))
        if count == 0:
            return particles
        keep = torch.argsort(particles.log_w, descending=True)[: len(particles) - count]
        fresh = self._draw_global(count, search_cost, self.config.explore_candidates)
        weight = float(particles.log_w[keep].min())
        if search_cost is not None and _searches(self.config.explore_candidates, count):
            weight += math.log(self.config.explore_weight)
        fresh = fresh.replace(log_w=torch.full((count,), weight, device=self.device))
        return Particles.concat([particles.take_weighted(keep), fresh])

    def _recheck_due(self, current: Estimate, reseeded: int) -> bool:
        """Converged: at the first declaration and every ``recheck_frames`` tracked frames
        after; searching (several modes, or none tight): every ``recheck_frames`` frames
        once ``recheck_history`` frames have been seen. Never in a recovery's frame."""
        c = self.config
        if reseeded or c.recheck_frames <= 0:
            return False
        if current.converged:
            tracked = self._frame - 1 - self._track_start
            return tracked % c.recheck_frames == (c.converge_frames - 1) % c.recheck_frames
        return self._frame >= c.recheck_history and self._frame % c.recheck_frames == 0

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
            c.recheck_candidates, 4 * c.recheck_keep, search_cost, self.map, window, self.generator
        )
        far = torch.ones(len(ranked), dtype=torch.bool, device=self.device)
        for mode in current.modes or (current,):
            gap = torch.hypot(ranked.particles.col - mode.col, ranked.particles.row - mode.row)
            far &= gap * mpp > 3 * c.dbscan_eps_m
        ranked = ranked.take(torch.nonzero(far).reshape(-1)[: c.recheck_keep])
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
        if not float(rival_costs[best]) <= c.recheck_ratio * max(held_cost, c.divergence_floor):
            return particles, 0
        count = max(10, round(c.mode_floor_share * len(particles)))
        cloud = search.scatter(
            finalists.particles.take(torch.tensor([best], device=self.device)),
            count,
            RIVAL_CLOUD_SIGMA,
            mpp,
            window,
            self.generator,
        )
        share = c.mode_floor_share
        total = torch.logsumexp(particles.log_w, dim=0)
        log_w = total + math.log(share / (1 - share)) - math.log(count)
        cloud = cloud.replace(log_w=torch.full((count,), float(log_w), device=self.device))
        return Particles.concat([particles, cloud]), count

    def _resample(self, particles: Particles, current: Estimate) -> Particles:
        c = self.config
        if c.adaptive == "shrink" and (current.converged or not c.shrink_after_convergence):
            self.count = adaptive.shrink(self.count, c.shrink_factor, c.min_particles)
        elif c.adaptive == "kld":
            self.count = adaptive.kld_count(
                particles, self.map.meters_per_pixel, floor=c.min_particles, ceiling=c.particles
            )
        if len(current.modes) < 2:
            index = RESAMPLERS[c.resampler](
                particles.normalised_weights(), self.count, self.generator
            )
            return self._roughen(particles.take(index))
        groups = assign_modes(
            particles, current.modes, self.map.meters_per_pixel, 3 * c.dbscan_eps_m
        )
        weights = particles.normalised_weights()
        masses = [float(weights[groups == g].sum()) for g in range(len(current.modes) + 1)]
        background = round(masses[-1] * self.count)
        budget = [
            *adaptive.mode_budget(
                masses[:-1],
                self.count - background,
                c.mode_floor_share,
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
            index = members[RESAMPLERS[c.resampler](local, n, self.generator)]
            part = self._roughen(particles.take(index))
            parts.append(part.replace(log_w=torch.full_like(part.log_w, math.log(masses[g] / n))))
        return Particles.concat(parts)

    def _roughen(self, particles: Particles) -> Particles:
        c = self.config
        return roughen(
            particles,
            c.roughening,
            self.map.meters_per_pixel,
            (c.roughen_min_m, c.roughen_min_alt_m, c.roughen_min_yaw_deg),
            self.generator,
            max_alt=c.altitude_noise_m,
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
