"""Every setting of the filter, nested by concern: the keys ``filter.<concern>.<name>``.

:class:`FilterConfig` holds one frozen part per concern of the loop (the start, the
altitude prior, the motion noise, the likelihood, resampling and roughening, the
particle count, the modes and convergence, recovery, the global search) and the two
settings every part shares (``particles``, ``cost_floor``). Each part checks its own
values; ``mafs localize --show-config`` lists every key.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Annotated

from localization.names import (
    LIKELIHOOD_NAMES,
    LIKELIHOOD_SCALE,
    RESAMPLER_NAMES,
    AdaptiveScheme,
    InitMethod,
    LikelihoodName,
    Method,
    ResamplerName,
)
from mafs_tools.config import Range, check_ranges
from mafs_tools.dataset.plausible import MAX_ALTITUDE_M
from mafs_tools.errors import ConfigError


def _not_negative(value: int, name: str) -> None:
    if value < 0:
        raise ConfigError(f"{name} must be 0 or more, got {value}")


@dataclass(frozen=True)
class InitConfig:
    """How the first particles are drawn (``filter.init.*``)."""

    method: InitMethod = "uniform"
    """uniform over the map, ``layered`` altitudes, ``semantic`` (on the class seen at
    the view centre) or ``prior`` (around a given pose). A uniform start is replaced by
    the global search's best poses when the measurement has a search cost (see
    :attr:`SearchConfig.candidates`)."""
    layers: int = 4
    """Altitude layers of the layered start."""


@dataclass(frozen=True)
class AltitudeConfig:
    """What the filter knows of the height above ground (``filter.altitude.*``), metres."""

    range_m: Annotated[tuple[float, float], Range(0.0, MAX_ALTITUDE_M, low_open=True, unit="m")] = (
        100.0,
        500.0,
    )
    """Altitudes the UAV may fly at on the first frame (low, high), above ground."""
    noise_m: float | None = 1.0
    """Altitude follows the odometry's height deltas (a barometer): this is their assumed
    1-sigma error per frame, used as the altitude noise of the prediction and as the cap
    of the altitude roughening, so a particle cannot drift to whatever height makes a
    wrong place fit. None: the motion noise and free roughening (the paper's way)."""
    bounded: bool = True
    """Keep every particle inside ``range_m`` shifted by the odometry's measured climb
    (and widened by its accumulated error): the range is a prior on the whole flight,
    not only on the first frame."""

    def __post_init__(self) -> None:
        low, high = self.range_m
        if not 0 < low <= high:
            raise ConfigError(
                f"altitude.range_m must satisfy 0 < low <= high, got {list(self.range_m)}"
            )


@dataclass(frozen=True)
class MotionNoise:
    """1-sigma noise added per prediction step (``filter.motion.*``). ``position_m`` 4 m
    is the paper's 15 px at 0.26 m/px."""

    position_m: Annotated[float, Range(0.0, 1_000.0, unit="m")] = 4.0
    relative: Annotated[float, Range(0.0, 10.0)] = 0.05
    """Extra position noise as a share of the step length."""
    altitude_m: Annotated[float, Range(0.0, 1_000.0, unit="m")] = 2.0
    """Altitude noise when ``altitude.noise_m`` is None (else that value is used)."""
    yaw_deg: Annotated[float, Range(0.0, 180.0, unit="deg")] = 2.0
    min_alt_m: Annotated[float, Range(0.0, 20_000.0, unit="m")] = 10.0
    """No particle is predicted below this height."""

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class LikelihoodConfig:
    """Costs -> weights (``filter.likelihood.*``, :mod:`localization.likelihood`)."""

    function: LikelihoodName = "exponential"
    """``exponential``: ``exp(-cost / scale)``; ``inverse_square``: the paper's
    ``(1 / (cost + gamma))^2``."""
    gamma: float = 1.0
    """Normalisation constant of the inverse-square likelihood (working pixels)."""
    scale: float | None = None
    """Cost per e-fold of the exponential likelihood (the measurement model's cost units);
    None: the model's own scale, :data:`localization.names.LIKELIHOOD_SCALE`."""
    ess_share: float = 0.3
    """Tempering keeps the effective sample size above this share of the particles."""
    coarse_keep: Annotated[float, Range(0.0, 1.0, low_open=True)] = 0.15
    """Coarse-to-fine weighing (:mod:`localization.coarse`): every particle is scored on
    the measurement's coarse cost (SWA: ``localize.coarse_samples`` points on a coarser
    level of the fields) and only this share, the best by that coarse weight, on the full
    cost; the others get their coarse cost shifted onto the full cost's scale. 1: every
    particle on the full cost (also whenever the measurement has no coarse cost)."""
    coarse_min_kept: Annotated[int, Range(1, 10_000_000)] = 2000
    """The coarse-to-fine weighing keeps at least this many particles on the full cost
    (a cloud of at most this many is weighed densely): tempering spreads the weight over
    about half the particles on every frame, so a small kept set would leave most of a
    small cloud's weight on coarse costs, and below a few thousand particles the full
    update costs a few ms anyway."""

    def scale_for(self, method: Method) -> float:
        """``scale``, or ``method``'s scale when it is unset."""
        return LIKELIHOOD_SCALE[method] if self.scale is None else self.scale

    def __post_init__(self) -> None:
        if self.function not in LIKELIHOOD_NAMES:
            raise ConfigError(
                f"unknown likelihood {self.function!r}: use {', '.join(LIKELIHOOD_NAMES)}"
            )
        if self.scale is not None and not self.scale > 0:
            raise ConfigError(f"likelihood.scale must be positive, got {self.scale}")
        check_ranges(self)


@dataclass(frozen=True)
class ResamplingConfig:
    """When and how the particles are resampled (``filter.resampling.*``)."""

    threshold: float = 0.6
    """Resample when the effective sample size falls below this share of the particles."""
    scheme: ResamplerName = "systematic"

    def __post_init__(self) -> None:
        if self.scheme not in RESAMPLER_NAMES:
            raise ConfigError(
                f"unknown resampler {self.scheme!r}: use {', '.join(RESAMPLER_NAMES)}"
            )


@dataclass(frozen=True)
class RougheningConfig:
    """Jitter after resampling (``filter.roughening.*``, :mod:`localization.roughening`)."""

    constant: float = 0.15
    """Gordon's roughening constant K: jitter sigma = K * spread * N^(-1/4)."""
    min_m: float = 0.5
    """Least horizontal jitter, metres."""
    min_alt_m: float = 0.5
    """Least altitude jitter, metres (at most ``altitude.noise_m`` when that is set)."""
    min_yaw_deg: float = 0.3
    """Least yaw jitter, degrees."""


@dataclass(frozen=True)
class AdaptiveConfig:
    """How many particles the next step gets (``filter.adaptive.*``,
    :mod:`localization.adaptive`)."""

    scheme: AdaptiveScheme = "shrink"
    """``shrink``: the paper's schedule; ``kld``: KLD-sampling; ``fixed``: never changes."""
    min_particles: int = 1000
    """Fewest particles the schedule goes down to."""
    shrink_factor: float = 0.8
    """The shrinking schedule's factor per resampling."""
    shrink_after_convergence: bool = True
    """Apply the shrinking schedule only once the estimate has converged (the paper shrinks
    from the first step, which can starve the search of the right mode)."""

    def __post_init__(self) -> None:
        if self.min_particles < 10:
            raise ConfigError("the filter needs at least 10 particles")


@dataclass(frozen=True)
class ModeConfig:
    """Modes and convergence (``filter.modes.*``, :mod:`localization.estimate`,
    :mod:`localization.convergence`)."""

    eps_m: float = 12.0
    """DBSCAN radius of the clustering of the cloud into modes, metres."""
    converge_m: float = 15.0
    """A mode is tight when its spread is under this, metres; a locked mode may move at
    most this far from where the odometry predicts it."""
    rival_share: float = 0.05
    """A second DBSCAN cluster holding this share of the mass is a competing mode: no
    convergence is declared while one exists."""
    converge_frames: Annotated[int, Range(1, 1_000)] = 3
    """Convergence is declared once a single tight mode has held this many consecutive
    frames, each where the odometry predicts it, with a view that fits it in most of them
    (or twice as many whatever the views cost; :mod:`localization.convergence`)."""
    floor_share: float = 0.1
    """While modes compete, every mode that still explains the view (see
    ``rival_cost_ratio``) holds at least this share of the mass, and resampling is done
    mode by mode with at least this share of the particles each: a look-alike place is
    not dropped on the luck of a few frames."""
    rival_cost_ratio: float = 1.5
    """A mode explains the view while the cost at its centre is within this multiple of
    the best mode's."""

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class RecoveryConfig:
    """Wrong-mode detection and recovery (``filter.recovery.*``,
    :mod:`localization.consistency`)."""

    enabled: bool = True
    divergence_ratio: float = 2.5
    """A frame whose cost at the estimate is over this multiple of the running reference
    (median of the recent consistent locked frames) is inconsistent."""
    divergence_frames: int = 2
    """Consecutive inconsistent frames that start a recovery (2: the kidnap suite
    re-converged 4-6 frames after the jump, against 5-11 with 3; a false alarm costs one
    re-seed and a lock that confirms it)."""
    cooldown: int = 6
    """Frames after a recovery before the next may start (the search needs them)."""
    reseed_share: float = 0.5
    """A recovery adds this share of ``particles`` as fresh particles."""
    reseed_candidates: int = 4
    """Without a search cost, a recovery draws this many uniform candidates per fresh
    particle and keeps the best-fitting ones."""
    altitude_ratio: float = 1.25
    """After a recovery, a lock whose altitude is off the altitude the filter last held
    (moved by the odometry's climb since) by more than this ratio either way is no fix:
    the odometry rules it out, and the SWA cost of a noisy mask falls with the footprint
    (a low altitude fits look-alikes), so a weak segmenter's wrong places sit low."""

    def __post_init__(self) -> None:
        if not self.altitude_ratio >= 1:
            raise ConfigError(
                f"recovery.altitude_ratio must be at least 1, got {self.altitude_ratio}"
            )


@dataclass(frozen=True)
class ExploreConfig:
    """Fresh particles every frame while not converged (``filter.search.explore.*``)."""

    share: float = 0.05
    """This share of the configured particles is drawn afresh every frame (see
    ``candidates``), so a wrong early mode cannot lock the search."""
    candidates: int = 20_000
    """The explored particles are the best of this many uniform poses under the search
    cost (0: uniform draws)."""
    weight: float = 0.1
    """Searched explored particles start at this multiple of the lightest kept particle's
    weight: they were chosen for fitting this frame's view, and the next view, which
    overlaps it, would otherwise count that fit a second time, so one blurred or
    mis-segmented frame would hand the mass to look-alikes."""

    def __post_init__(self) -> None:
        _not_negative(self.candidates, "search.explore.candidates")
        if not 0 < self.weight <= 1:
            raise ConfigError(f"search.explore.weight must be in (0, 1], got {self.weight}")


@dataclass(frozen=True)
class RecheckConfig:
    """Periodic global rechecks for a far look-alike (``filter.search.recheck.*``)."""

    frames: int = 10
    """Every this many frames (counted from the first declaration while converged) a
    global search asks whether a place far from every mode fits the recent views as well
    as the estimate; one that does is added as a rival mode (0: never)."""
    candidates: int = 50_000
    """Uniform poses a recheck scores under the search cost."""
    keep: int = 32
    """Best candidates of a recheck that are refined and compared with the estimate."""
    history: int = 5
    """Frames a recheck compares over (:func:`localization.search.sequence_cost`): a
    look-alike that fits one view rarely fits several in a row."""
    ratio: float = 1.1
    """A far place is a rival when its cost over the recent frames is at most this
    multiple of the estimate's: one within 10 % is a look-alike that the views have not
    ruled out yet (a street of identical houses), so no convergence is declared while it
    lives."""

    def __post_init__(self) -> None:
        _not_negative(self.frames, "search.recheck.frames")
        _not_negative(self.candidates, "search.recheck.candidates")
        if self.keep < 1 or self.history < 1:
            raise ConfigError(
                "search.recheck.keep and search.recheck.history must be at least 1, got "
                f"{self.keep} and {self.history}"
            )
        if not self.ratio > 0:
            raise ConfigError(f"search.recheck.ratio must be positive, got {self.ratio}")


@dataclass(frozen=True)
class GridConfig:
    """The structured global search (``filter.search.grid.*``, :mod:`localization.correlation`):
    the view correlated with the map at every translation of a coarse grid, for a grid of
    yaws x altitudes; its lowest peaks refined at full resolution. Used whenever the
    measurement carries its view's sample points (SWA); otherwise the uniform ranking."""

    enabled: bool = True
    cell_m: Annotated[float, Range(0.1, 1_000.0, unit="m")] = 8.0
    """Side of a coarse cell (the translation step of the correlation), metres."""
    yaw_step_deg: Annotated[float, Range(0.1, 180.0, unit="deg")] = 10.0
    """Yaw step of the coarse grid, degrees."""
    alt_ratio: Annotated[float, Range(1.001, 2.0)] = 1.08
    """Altitude step of the coarse grid as a factor (the footprint's relative change)."""
    peaks: Annotated[int, Range(1, 100_000)] = 1024
    """Coarse local minima kept and refined."""
    fine_xy_m: Annotated[float, Range(0.05, 100.0, unit="m")] = 3.0
    """Translation step of the full-resolution lattice around each peak, metres."""
    fine_yaw_deg: Annotated[float, Range(0.1, 90.0, unit="deg")] = 3.6
    """Yaw step of that lattice (the paper's step), degrees."""
    spread_m: Annotated[float, Range(0.0, 100.0, unit="m")] = 2.0
    """Particles drawn around a refined peak scatter by this (1 sigma, horizontal
    metres; altitude 1.5x, yaw this many degrees)."""
    explore_frames: Annotated[int, Range(0, 10_000)] = 0
    """While not converged, every this many frames the exploration draws from the
    structured search (the frames between use the uniform ranking; 0: never, the
    default: on the look-alike suburb, route 2, every 5 frames cost 2.5x the CPU and its
    look-alike particles let a wrong block be declared at frame 44, while the uniform
    ranking's exploration found and held the true block from frame 34)."""
    recheck_yaw_deg: Annotated[float, Range(0.0, 180.0, unit="deg")] = 30.0
    """A recheck looks for a far rival at headings within this of the estimate's (it
    tracks the heading through the odometry) and altitudes within one coarse step."""

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class SequenceConfig:
    """Sequence matching for the first fix (``filter.search.sequence.*``,
    :mod:`localization.sequence`): the structured search's peaks of the first frame (and
    of a recovery) followed through the odometry, each under its own running cost; when
    the sequence agrees on one place, the particles are seeded there."""

    enabled: bool = True
    headed_only: bool = True
    """Match only when the frame carries a compass heading (a yaw prior): without one the
    look-alikes include every rotation of a place, and on the ``repetitive`` suite with the
    yaw prior off (8 routes x 1) the 2 % margin declared a wrong block on one route for 19
    frames, where the filter alone says "not converged"; false: match without a heading."""
    frames: Annotated[int, Range(1, 10_000)] = 5
    """Frames (the first included) before the sequence may agree."""
    steady_frames: Annotated[int, Range(1, 10_000)] = 3
    """The leading place must have led by ``margin`` this many frames in a row."""
    margin: Annotated[float, Range(0.0, 10.0)] = 0.02
    """In each of those frames, the leading track's mean cost must be this much lower
    (relative) than that of the best track more than ``apart_m`` from it."""
    lead_z: Annotated[float, Range(0.0, 100.0)] = 4.0
    """... and by this many standard errors of the per-frame cost differences from the
    best track elsewhere (a paired t statistic over the frames followed: a lead that noisy
    masks give one frame and take the next is no agreement; 0: the margin alone). On the
    suburb at 10 routes x 3, the margin alone declared wrong blocks on 9.1 % of the frames
    at the hard preset (2, 3, 4, 5 standard errors: 2.4, 0.58, 0, 0 %) and 0.08 % at the
    paper preset (Recall@10 87.3 %; with 4: 73.3 %, no false lock)."""
    apart_m: Annotated[float, Range(0.0, 10_000.0, unit="m")] = 30.0
    """A rival place lies this far from the leading track (the suite's look-alike blocks
    are 64-92 m apart; the true block's own tracks lie within a few metres)."""
    frames_max: Annotated[int, Range(1, 10_000)] = 40
    """Tracks followed this many frames without agreeing are begun again from the frame's
    structured search (the true place may not have been among the first peaks), and the
    place is undecided from then on: until the matching agrees or a recovery begins it
    again, the filter's own lock is not declared converged."""
    spread_m: Annotated[float, Range(0.0, 100.0, unit="m")] = 2.0
    """The seeded particles scatter by this around the agreed place (1 sigma,
    horizontal metres; altitude 1.5x, yaw this many degrees)."""
    backtrack_frames: Annotated[int, Range(0, 1_000)] = 0
    """0: off (the default). Else, once a place is held (the sequence agreed, or the
    filter converged while tracks were followed), a far place that a recheck finds to fit
    the recent views as well as the estimate, but no better, is followed back through this
    many frames (:func:`localization.sequence.backtrack`) and ruled out when it trails the
    estimate, followed back the same way, by ``margin``. On the ``repetitive`` suite (8
    routes x 1, 20 frames) the filter then declares the fix on 78.5 % of the frames instead
    of 10.5 %, but at 10 routes x 3 it held a wrong block the sequence had agreed on for 19
    frames instead of 2 (docs/benchmarks.md, issue 22): off until a fairer comparison."""

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class SearchConfig:
    """The global search over the whole map (``filter.search.*``, :mod:`localization.search`
    for the ranking, :mod:`localization.moves` for the moves that use it)."""

    candidates: int = 400_000
    """A uniform start (``init.method`` uniform; the layered, semantic and prior starts
    are kept as chosen) and a recovery's re-seeding draw their particles as the best of
    this many uniform poses under the frame's search cost (a cheap version of the
    measurement); 0, or a measurement without a search cost: uniform."""
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    recheck: RecheckConfig = field(default_factory=RecheckConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    sequence: SequenceConfig = field(default_factory=SequenceConfig)

    def __post_init__(self) -> None:
        _not_negative(self.candidates, "search.candidates")


@dataclass(frozen=True)
class FilterConfig:
    """Every setting of the filter. Defaults are what ``mafs localize`` uses."""

    particles: int = 5000
    """Particles at the start (and after a recovery)."""
    init: InitConfig = field(default_factory=InitConfig)
    altitude: AltitudeConfig = field(default_factory=AltitudeConfig)
    motion: MotionNoise = field(default_factory=MotionNoise)
    likelihood: LikelihoodConfig = field(default_factory=LikelihoodConfig)
    resampling: ResamplingConfig = field(default_factory=ResamplingConfig)
    roughening: RougheningConfig = field(default_factory=RougheningConfig)
    adaptive: AdaptiveConfig = field(default_factory=AdaptiveConfig)
    modes: ModeConfig = field(default_factory=ModeConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    cost_floor: float = 0.1
    """Every comparison of costs by ratio (a frame's divergence, a rival's plausibility, a
    recheck) takes a cost as at least this (working px): a near-perfect match must not
    make an ordinary one look wrong."""

    def __post_init__(self) -> None:
        if self.particles < 10:
            raise ConfigError("the filter needs at least 10 particles")

    def prediction_noise(self) -> MotionNoise:
        """The motion noise of a prediction: ``motion`` with ``altitude.noise_m`` as its
        altitude noise when that is set."""
        if self.altitude.noise_m is None:
            return self.motion
        return replace(self.motion, altitude_m=self.altitude.noise_m)

    def with_likelihood_scale(self, method: Method) -> FilterConfig:
        """This config with ``likelihood.scale`` resolved for ``method``."""
        scale = self.likelihood.scale_for(method)
        return replace(self, likelihood=replace(self.likelihood, scale=scale))
