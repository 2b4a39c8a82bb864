"""The SWA-PF loop: predict -> weigh -> estimate -> recover -> resample.

The loop holds no model code: it is given a cost function per frame (any measurement
model of :mod:`localization.models.measurement`) and odometry, and composes the pure
functions of the other modules.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import torch

from localization import adaptive, init
from localization.estimate import Estimate, estimate
from localization.likelihood import LIKELIHOODS, temper
from localization.maps import SemanticMap
from localization.models.motion import MotionNoise, Odometry, predict
from localization.names import (
    LIKELIHOOD_SCALE,
    AdaptiveScheme,
    InitMethod,
    LikelihoodName,
    Method,
    ResamplerName,
)
from localization.resampling import RESAMPLERS
from localization.state import Particles
from mafs_tools.errors import ConfigError

CostFunction = Callable[[Particles], torch.Tensor]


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
    dbscan_eps_m: float = 12.0
    converge_m: float = 15.0
    recovery: bool = True
    divergence_ratio: float = 2.5
    reseed_share: float = 0.5
    shrink_after_convergence: bool = True
    """Apply the shrinking schedule only once the estimate has converged (the paper shrinks
    from the first step, which can starve the search of the right mode)."""
    explore_share: float = 0.05
    """While not converged, this share of the configured particles is drawn afresh
    uniformly every frame, so a wrong early mode cannot lock the search."""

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
        low, high = self.altitude_range_m
        if not 0 < low <= high:
            raise ConfigError(
                f"altitude range must satisfy 0 < low <= high, got {self.altitude_range_m}"
            )


@dataclass(frozen=True)
class StepResult:
    estimate: Estimate
    particles: int
    ess: float
    beta: float
    mean_cost: float
    reseeded: int


@dataclass(frozen=True)
class PriorPose:
    """A prior pose on the working grid, for ``init='prior'``."""

    col: float
    row: float
    alt: float
    yaw: float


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
) -> Particles:
    """Add jitter proportional to the cloud's spread in each dimension (after resampling)."""
    n = len(particles)
    factor = constant * n ** (-1 / 4)
    min_m, min_alt, min_yaw = minimum
    sigma_xy = max(
        factor * float(torch.std(particles.col) + torch.std(particles.row)) / 2,
        min_m / meters_per_pixel,
    )
    sigma_alt = max(factor * float(torch.std(particles.alt)), min_alt)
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
        self._converged_costs: deque[float] = deque(maxlen=10)
        self._was_converged = False
        self._previous: Estimate | None = None

    # -- initialisation

    def initialise(
        self, centre_class: int | None = None, prior: PriorPose | None = None
    ) -> Particles:
        c = self.config
        n = c.particles
        if c.init == "uniform":
            self.particles = init.uniform(n, self.map, c.altitude_range_m, self.generator)
        elif c.init == "layered":
            self.particles = init.layered(n, self.map, c.altitude_range_m, self.generator, c.layers)
        elif c.init == "semantic":
            if centre_class is None:
                raise ConfigError("semantic initialisation needs the class at the view centre")
            self.particles = init.semantic(
                n, self.map, c.altitude_range_m, self.generator, centre_class
            )
        elif c.init == "prior":
            if prior is None:
                raise ConfigError(
                    "prior initialisation needs a prior pose (--prior LAT,LON,ALT,YAW)"
                )
            self.particles = init.prior(
                n,
                prior.col,
                prior.row,
                prior.alt,
                prior.yaw,
                self.map.meters_per_pixel,
                self.generator,
                self.device,
            )
        else:
            raise ConfigError(f"unknown initialisation {c.init!r}")
        self.count = len(self.particles)
        return self.particles

    # -- one frame

    def step(self, odometry: Odometry | None, cost_fn: CostFunction) -> StepResult:
        """Process one frame: ``odometry`` since the previous frame (None on the first)."""
        if self.particles is None:
            raise RuntimeError("call initialise() before step()")
        c = self.config
        mpp = self.map.meters_per_pixel
        particles = self.particles
        if odometry is not None:
            particles = predict(particles, odometry, c.motion, mpp, self.generator)
        costs = cost_fn(particles)
        log_lik = LIKELIHOODS[c.likelihood](
            costs, c.gamma if c.likelihood == "inverse_square" else self._exp_scale
        )
        beta = temper(particles.log_w, log_lik, c.ess_share)
        log_w = particles.log_w + beta * log_lik
        log_w = log_w - log_w.max()
        particles = particles.replace(log_w=log_w)
        weights = particles.normalised_weights()
        mean_cost = float(torch.sum(weights * costs))

        reseeded = 0
        if c.recovery and self._diverged(mean_cost):
            particles, reseeded = self._reseed(particles)
        result_estimate = self._stable(
            estimate(particles, mpp, self.generator, eps_m=c.dbscan_eps_m, converge_m=c.converge_m),
            odometry,
        )
        if result_estimate.converged and not reseeded:
            self._was_converged = True
            self._converged_costs.append(mean_cost)
        ess = particles.ess()
        if ess < c.resample_threshold * len(particles):
            particles = self._resample(particles, result_estimate.converged)
        if c.explore_share > 0 and not result_estimate.converged:
            particles = self._explore(particles)
        self.particles = particles
        return StepResult(result_estimate, len(particles), ess, beta, mean_cost, reseeded)

    def _stable(self, current: Estimate, odometry: Odometry | None) -> Estimate:
        """Converged only when the cluster is tight now and was tight one frame ago at the
        place the odometry predicts: a mode found in one frame and lost in the next is not
        a fix."""
        previous, self._previous = self._previous, current
        if not current.converged or previous is None or not previous.converged:
            return replace(current, converged=False) if current.converged else current
        mpp = self.map.meters_per_pixel
        col, row = previous.col, previous.row
        if odometry is not None:
            yaw = math.radians(previous.yaw)
            east = odometry.forward_m * math.sin(yaw) + odometry.right_m * math.cos(yaw)
            north = odometry.forward_m * math.cos(yaw) - odometry.right_m * math.sin(yaw)
            col, row = col + east / mpp, row - north / mpp
        jump_m = math.hypot(current.col - col, current.row - row) * mpp
        return current if jump_m < self.config.converge_m else replace(current, converged=False)

    def _diverged(self, mean_cost: float) -> bool:
        """The view stopped matching: the cost is far above the typical cost of the
        trusted (converged, not diverged) frames. The reference survives re-seeding, so a
        re-convergence onto a wrong place is caught as well."""
        if not self._was_converged or len(self._converged_costs) < 3:
            return False
        typical = sorted(self._converged_costs)[len(self._converged_costs) // 2]
        return mean_cost > self.config.divergence_ratio * max(typical, 0.5)

    def _reseed(self, particles: Particles) -> tuple[Particles, int]:
        """Add ``reseed_share x particles`` uniform particles (kidnapping, divergence).

        The current cloud is kept: if it was right after all, it wins again.
        """
        count = round(self.config.reseed_share * self.config.particles)
        fresh = init.uniform(count, self.map, self.config.altitude_range_m, self.generator)
        self._was_converged = False
        self.count = self.config.particles
        return Particles.concat([particles, fresh]), count

    def _explore(self, particles: Particles) -> Particles:
        """Replace the lightest ``explore_share`` of the particles by uniform ones."""
        count = min(len(particles) // 2, round(self.config.explore_share * self.config.particles))
        if count == 0:
            return particles
        keep = torch.argsort(particles.log_w, descending=True)[: len(particles) - count]
        fresh = init.uniform(count, self.map, self.config.altitude_range_m, self.generator)
        fresh = fresh.replace(
            log_w=torch.full((count,), float(particles.log_w[keep].min()), device=self.device)
        )
        return Particles.concat([particles.take_weighted(keep), fresh])

    def _resample(self, particles: Particles, converged: bool) -> Particles:
        c = self.config
        if c.adaptive == "shrink" and (converged or not c.shrink_after_convergence):
            self.count = adaptive.shrink(self.count, c.shrink_factor, c.min_particles)
        elif c.adaptive == "kld":
            self.count = adaptive.kld_count(
                particles, self.map.meters_per_pixel, floor=c.min_particles, ceiling=c.particles
            )
        index = RESAMPLERS[c.resampler](particles.normalised_weights(), self.count, self.generator)
        resampled = particles.take(index)
        return roughen(
            resampled,
            c.roughening,
            self.map.meters_per_pixel,
            (c.roughen_min_m, c.roughen_min_alt_m, c.roughen_min_yaw_deg),
            self.generator,
        )


def spread_m(particles: Particles, meters_per_pixel: float) -> float:
    """RMS horizontal distance of all particles from their weighted mean, metres."""
    w = particles.normalised_weights()
    col = torch.sum(w * particles.col)
    row = torch.sum(w * particles.row)
    var = torch.sum(w * ((particles.col - col) ** 2 + (particles.row - row) ** 2))
    return math.sqrt(float(var)) * meters_per_pixel
