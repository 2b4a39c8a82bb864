"""The SWA-PF loop: one frame is predict -> weigh -> find the modes -> judge ->
recover -> resample -> explore -> recheck (:meth:`ParticleFilter.step`).

The loop holds no model code: it is given each frame's measurement (a cost function of
any model of :mod:`localization.measurement`, and optionally its cheap search
cost) and odometry, and composes the other modules: the motion model, the likelihood,
:mod:`localization.estimate` and :mod:`localization.modes` (the modes),
:mod:`localization.convergence` (locks, consistency, recovery), :mod:`localization.moves`
(the global moves), :mod:`localization.adaptive` and :mod:`localization.roughening`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import partial

import torch

from localization import adaptive, initial
from localization.coarse import coarse_to_fine
from localization.config import FilterConfig, LikelihoodConfig
from localization.convergence import Convergence, Verdict
from localization.estimate import Estimate, estimate
from localization.likelihood import LIKELIHOODS, LikelihoodParams, temper
from localization.maps import SemanticMap
from localization.modes import keep_rivals, pose_particles, resample
from localization.motion import (
    Climb,
    Odometry,
    altitude_window,
    clamp_altitude,
    clamp_yaw,
    predict,
)
from localization.moves import AltitudeWindow, SearchMoves
from localization.resampling import RESAMPLERS
from localization.roughening import roughen
from localization.sequence import SequenceMatcher
from localization.state import CostFunction, Measurement, Particles
from mafs_tools.errors import ConfigError

_log = logging.getLogger(__name__)

FILTER_THREADS = 1
"""Torch threads for the filter's own arithmetic. Its sums over all particles (weights,
log-sum-exp, spreads) are split across threads above 32,768 elements, so their float
results, and from them the whole run, would depend on the thread count: a serial run
and a ``--jobs`` worker (which gets a share of the cores) would differ. On one thread
they are the same everywhere; the measurement runs with the caller's threads (its
per-particle sums do not depend on them), and below 32,768 particles torch used one
thread for these sums anyway."""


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


def on_threads(function: CostFunction, count: int) -> CostFunction:
    """``function`` run with ``count`` torch threads whatever the caller's setting."""

    def measure(particles: Particles) -> torch.Tensor:
        with torch_threads(count):
            return function(particles)

    return measure


@dataclass(frozen=True)
class StepResult:
    """One frame's outcome: the ``estimate``, ``particle_count`` after the step, the
    effective sample size ``ess`` before resampling, the tempering exponent ``beta``,
    the weighted ``mean_cost`` of the view, and ``reseeded``: particles added by a
    recovery this frame."""

    estimate: Estimate
    particle_count: int
    ess: float
    beta: float
    mean_cost: float
    reseeded: int
    estimate_cost: float = float("nan")
    """Observation cost at the estimate (NaN before the filter first locked on a mode)."""
    inconsistent: bool = False
    """The cost at the estimate was far above the running reference."""
    rival: int = 0
    """Particles added this frame around a far place that a recheck found to fit the view
    as well as the estimate."""


@dataclass(frozen=True)
class Weighed:
    """Particles weighed by one view: ``particles`` with log weights shifted to a maximum
    of 0, ``log_w`` (N,) the same log weights unshifted, ``beta`` the tempering exponent
    and ``mean_cost`` the weighted mean cost of the view."""

    particles: Particles
    log_w: torch.Tensor
    beta: float
    mean_cost: float

    def with_log_w(self, log_w: torch.Tensor) -> Weighed:
        """The same weighing with new unshifted log weights."""
        return replace(
            self, particles=self.particles.replace(log_w=log_w - log_w.max()), log_w=log_w
        )


class ParticleFilter:
    """SWA-PF over a prepared semantic map. Reproducible from ``seed``. State between
    frames: the ``particles``, the particle ``count`` the next resampling draws, the
    odometry's ``climb``, the ``convergence`` over the frames and the global ``moves``
    (which remember the recent views) and the first fix's ``sequence`` matching."""

    def __init__(self, config: FilterConfig, semantic_map: SemanticMap, seed: int = 0) -> None:
        if config.likelihood.scale is None:
            raise ConfigError(
                "filter.likelihood.scale is unset: resolve it for the measurement model "
                "(config.with_likelihood_scale(method), as localize_route does)"
            )
        self.config = config
        self.map = semantic_map
        self.generator = torch.Generator(device=semantic_map.fields.device)
        self.generator.manual_seed(seed)
        self.likelihood_params = LikelihoodParams(
            gamma=config.likelihood.gamma, scale=config.likelihood.scale
        )
        self.particles: Particles | None = None
        self.count = config.particles
        self.climb = Climb()
        self.convergence = Convergence(config, semantic_map.meters_per_pixel)
        self.moves = SearchMoves(config, semantic_map, self.generator)
        self.sequence = SequenceMatcher(config.search.sequence, self.moves)

    def initialise(
        self, centre_class: int | None = None, prior: initial.PriorPose | None = None
    ) -> Particles:
        """Draw the first particles (:func:`localization.initial.start`)."""
        c = self.config
        self.particles = initial.start(
            c.init,
            c.particles,
            self.map,
            c.altitude.range_m,
            self.generator,
            centre_class=centre_class,
            prior_pose=prior,
        )
        self.count = len(self.particles)
        return self.particles

    def step(self, odometry: Odometry | None, measurement: Measurement) -> StepResult:
        """Process one frame: ``odometry`` since the previous frame (None on the first),
        ``measurement`` the frame's cost and, when the model has one, its cheap search
        cost for the global moves (None: they draw uniform particles instead).

        The filter's arithmetic runs on :data:`FILTER_THREADS` torch threads, the cost
        functions on the caller's, so the result does not depend on the thread count."""
        wrapped = _on_threads(measurement, torch.get_num_threads())
        with torch_threads(FILTER_THREADS):
            return self._step(odometry, wrapped)

    def _step(self, odometry: Odometry | None, measurement: Measurement) -> StepResult:
        if self.particles is None:
            raise RuntimeError("call initialise() before step()")
        cost = measurement.cost
        particles = self._start(self.particles, measurement)
        self.moves.remember(cost, odometry)
        particles = self._predict(particles, odometry, measurement.yaw_range())
        particles = self.sequence.frame(particles, odometry, measurement, self.altitude_window())
        weighed = self._weigh(particles, measurement)
        weighed, current, mode_costs = self._find_modes(weighed, cost)
        cost_at_estimate = partial(
            _cost_at_estimate, current, mode_costs, cost, self.map.fields.device
        )
        verdict = self.convergence.judge(current, odometry, cost_at_estimate)
        current = replace(current, converged=verdict.converged and not self.sequence.undecided)
        self.sequence.settle(current.converged)
        particles, reseeded = self._recover(weighed, verdict, measurement)
        particles, ess = self._resample(particles, current, reseeded)
        particles = self._explore(particles, current, measurement)
        particles, rival = self._recheck(particles, current, reseeded, measurement)
        self.particles = _keep_heading(particles, measurement.yaw_range())
        result = StepResult(
            estimate=current,
            particle_count=len(particles),
            ess=ess,
            beta=weighed.beta,
            mean_cost=weighed.mean_cost,
            reseeded=reseeded,
            estimate_cost=verdict.cost,
            inconsistent=verdict.inconsistent,
            rival=rival,
        )
        _log_step(self.convergence.frame - 1, result)
        return result

    def altitude_window(self) -> AltitudeWindow:
        """Altitudes (m) a particle may hold now: the configured range moved by the
        odometry's climb so far (the range itself when the range is no flight-long bound)."""
        c = self.config
        if not c.altitude.bounded:
            return c.altitude.range_m
        noise = c.altitude.noise_m if c.altitude.noise_m is not None else c.motion.altitude_m
        return altitude_window(c.altitude.range_m, self.climb, noise)

    # -- the named steps of one frame, in order

    def _start(self, particles: Particles, measurement: Measurement) -> Particles:
        """On the first frame, a uniform start becomes the best poses of a global search
        (when the measurement has a search cost; structured peaks begin the sequence
        matching) or uniform draws in the compass heading; else ``particles`` as they are."""
        c = self.config
        first = self.convergence.frame == 0
        known = measurement.search is not None or measurement.heading is not None
        if first and c.init.method == "uniform" and known:
            window = self.altitude_window()
            particles = self.moves.draw(len(particles), measurement, c.search.candidates, window)
            self.sequence.begin(measurement.heading is not None)
        return particles

    def _predict(
        self, particles: Particles, odometry: Odometry | None, yaw_range: tuple[float, float] | None
    ) -> Particles:
        """Move the particles by the odometry (with noise), then keep their altitudes in
        the flight-long window and their yaws in the compass heading's ``yaw_range``
        ((start, width) degrees; None: no heading)."""
        c = self.config
        if odometry is not None:
            particles = predict(
                particles, odometry, c.prediction_noise(), self.map.meters_per_pixel, self.generator
            )
            self.climb = self.climb.after(odometry)
        if c.altitude.bounded:
            particles = clamp_altitude(particles, self.altitude_window())
        if yaw_range is not None:
            particles = clamp_yaw(particles, yaw_range)
        return particles

    def _weigh(self, particles: Particles, measurement: Measurement) -> Weighed:
        """Multiply the normalised weights by the view's likelihood, tempered so the
        effective sample size stays above ``likelihood.ess_share`` of the particles. The
        costs are the full cost's, or coarse to fine (``likelihood.coarse_keep`` below 1
        and a coarse cost: :mod:`localization.coarse`)."""
        prior_log_w = particles.log_w - torch.logsumexp(particles.log_w, dim=0)
        costs = _view_costs(
            particles, measurement, self.config.likelihood, prior_log_w, self._log_likelihood
        )
        log_lik = self._log_likelihood(costs)
        beta = temper(prior_log_w, log_lik, self.config.likelihood.ess_share)
        log_w = prior_log_w + beta * log_lik
        particles = particles.replace(log_w=log_w - log_w.max())
        mean_cost = float(torch.sum(particles.normalised_weights() * costs))
        return Weighed(particles, log_w, beta, mean_cost)

    def _find_modes(
        self, weighed: Weighed, cost: CostFunction
    ) -> tuple[Weighed, Estimate, list[float]]:
        """Cluster the cloud into modes (:func:`localization.estimate.estimate`); with
        several, lift those that still explain the view to the mass floor
        (:func:`localization.modes.keep_rivals`). Returns the weighing, the estimate and
        the cost at each mode's centre (empty for fewer than two modes)."""
        c = self.config
        mpp = self.map.meters_per_pixel
        current = estimate(
            weighed.particles,
            mpp,
            self.generator,
            eps_m=c.modes.eps_m,
            converge_m=c.modes.converge_m,
            rival_share=c.modes.rival_share,
        )
        if len(current.modes) < 2:
            return weighed, current, []
        centres = pose_particles(current.modes, weighed.particles.device)
        costs = [float(v) for v in cost(centres)]
        log_w, current, mode_costs = keep_rivals(
            weighed.particles, weighed.log_w, current, costs, c.modes, c.cost_floor, mpp
        )
        return weighed.with_log_w(log_w), current, mode_costs

    def _recover(
        self, weighed: Weighed, verdict: Verdict, measurement: Measurement
    ) -> tuple[Particles, int]:
        """When the verdict asks for it, add a recovery's fresh particles
        (:meth:`localization.moves.SearchMoves.reseed`) at the altitudes a lock could be
        confirmed at; returns the particles and the count added."""
        if not verdict.recover:
            return weighed.particles, 0
        particles, reseeded = self.moves.reseed(
            weighed.particles,
            weighed.log_w,
            lambda costs: weighed.beta * self._log_likelihood(costs),
            measurement,
            self.convergence.reachable(self.altitude_window()),
        )
        self.sequence.begin(measurement.heading is not None)
        self.count = self.config.particles
        return particles, reseeded

    def _resample(
        self, particles: Particles, current: Estimate, reseeded: int
    ) -> tuple[Particles, float]:
        """After a recovery, or when the effective sample size is below
        ``resampling.threshold`` of the particles, draw the next particle count
        (:func:`localization.adaptive.next_count`) from the whole cloud, or mode by mode
        while modes compete (:func:`localization.modes.resample`), and roughen. Returns
        the particles and the effective sample size before."""
        c = self.config
        ess = particles.ess()
        if not reseeded and ess >= c.resampling.threshold * len(particles):
            return particles, ess
        mpp = self.map.meters_per_pixel
        self.count = adaptive.next_count(
            self.count, particles, current.converged, c.adaptive, c.particles, mpp
        )
        resampler = RESAMPLERS[c.resampling.scheme]
        drawn = resample(
            particles,
            current.modes,
            self.count,
            resampler,
            c.modes,
            mpp,
            self.generator,
            self._roughen,
        )
        return drawn, ess

    def _explore(
        self, particles: Particles, current: Estimate, measurement: Measurement
    ) -> Particles:
        """While not converged, fresh particles (:meth:`localization.moves.SearchMoves.explore`)
        at the altitudes a lock could be confirmed at (``Convergence.reachable``)."""
        window = self.convergence.reachable(self.altitude_window())
        explore = not current.converged and self.config.search.explore.share > 0
        return self.moves.explore(particles, measurement, window) if explore else particles

    def _recheck(
        self, particles: Particles, current: Estimate, reseeded: int, measurement: Measurement
    ) -> tuple[Particles, int]:
        """When one is due, the recheck for a far rival (:meth:`SearchMoves.recheck`), never
        where the sequence matching ruled a place out; returns the particles and the count."""
        due = self.convergence.recheck_due(current.converged, bool(reseeded))
        if measurement.search is None or not due:
            return particles, 0
        window = self.altitude_window()
        ruled_out = partial(self.sequence.ruled_out, current, window)
        return self.moves.recheck(particles, current, measurement, window, ruled_out)

    def _roughen(self, particles: Particles) -> Particles:
        c = self.config
        return roughen(
            particles, c.roughening, self.map.meters_per_pixel, self.generator, c.altitude.noise_m
        )

    def _log_likelihood(self, costs: torch.Tensor) -> torch.Tensor:
        return LIKELIHOODS[self.config.likelihood.function](costs, self.likelihood_params)


def _on_threads(measurement: Measurement, count: int) -> Measurement:
    """``measurement`` with every cost function run on ``count`` torch threads."""
    search, coarse = (
        None if f is None else on_threads(f, count)
        for f in (measurement.search, measurement.coarse)
    )
    cost = on_threads(measurement.cost, count)
    return replace(measurement, cost=cost, search=search, coarse=coarse)


def _view_costs(
    particles: Particles,
    measurement: Measurement,
    settings: LikelihoodConfig,
    prior_log_w: torch.Tensor,
    log_likelihood: Callable[[torch.Tensor], torch.Tensor],
) -> torch.Tensor:
    """(N,) costs of the view at ``particles``: coarse to fine (``settings.coarse_keep``
    below 1, more than ``settings.coarse_min_kept`` particles and a coarse cost; the kept
    set ranked by ``prior_log_w`` plus the coarse ``log_likelihood``), else the full
    cost of every particle."""
    keep, least = settings.coarse_keep, settings.coarse_min_kept
    if keep >= 1 or len(particles) <= least or measurement.coarse is None:
        return measurement.cost(particles)
    posterior = lambda coarse: prior_log_w + log_likelihood(coarse)  # noqa: E731
    scored = coarse_to_fine(particles, measurement.cost, measurement.coarse, posterior, keep, least)
    return scored.costs


def _keep_heading(particles: Particles, yaw_range: tuple[float, float] | None) -> Particles:
    """The particles that the moves and the roughening of a frame added or moved, kept in
    the compass heading's ``yaw_range`` too (None: no heading)."""
    return particles if yaw_range is None else clamp_yaw(particles, yaw_range)


def _log_step(frame: int, result: StepResult) -> None:
    """The frame's outcome on the ``localization.filter`` logger: a recovery and a rival
    found by a recheck at info level, every frame at debug (the library is quiet unless
    the caller configures logging, as ``mafs -v`` does)."""
    if result.reseeded:
        _log.info("frame %d: recovery, %d fresh particles", frame, result.reseeded)
    if result.rival:
        _log.info("frame %d: a recheck found a far rival, %d particles there", frame, result.rival)
    _log.debug(
        "frame %d: %d particles, ESS %.0f, beta %.3f, %d modes, converged %s, cost %.3f",
        frame,
        result.particle_count,
        result.ess,
        result.beta,
        result.estimate.mode_count,
        result.estimate.converged,
        result.estimate_cost,
    )


def _cost_at_estimate(
    current: Estimate, mode_costs: list[float], cost: CostFunction, device: torch.device
) -> float:
    """The view's cost at the estimate: the heaviest mode's, known when several modes
    were weighed, else asked of ``cost`` (a particle on ``device``)."""
    if mode_costs:
        return mode_costs[0]
    return float(cost(pose_particles([current.mode], device))[0])
