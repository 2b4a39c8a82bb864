"""Sequence matching for the first fix (issue 22 item 3): the structured search's peaks
followed through the odometry, a place declared when the sequence agrees.

On a map of look-alike places (a suburb of near-identical blocks) one view fits several
places equally well: on the ``repetitive`` suite the true block's peak ranks 10th-46th
of 1,024 on the first frame, 6-19 % worse than the best look-alike. The particle filter
weighs one frame at a time, and its resampling starves a peak that starts behind. Here
every peak is a *track* that is kept whatever its cost: each frame it moves by the
odometry (no noise), descends under the frame's full cost (a small local search, so the
odometry's drift does not pull it off its place) and adds that cost to its sum. A wrong
block fits the first views but not the sequence: after 5-12 frames the true track leads
the best track elsewhere (``benchmarks/sequence_separation.py``, docs/benchmarks.md).

Optionally (``backtrack_frames``, off by default), once a place is held (the sequence
agreed, or the filter converged while the tracks were followed), the filter's periodic
recheck for a far rival does not bring back a look-alike that a longer sequence rules out
(:meth:`SequenceMatcher.ruled_out`): the rival and the estimate are both followed back
through the last frames (:func:`backtrack`), where the recheck's own few views cannot tell
a suburb's look-alikes apart (they fit them within 2-8 %).

Pure functions of tracks, a cost function and a generator; :class:`SequenceMatcher` holds
one flight's tracks, says when the sequence agrees and seeds the filter's particles there.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from localization.config import SequenceConfig
from localization.estimate import Estimate
from localization.modes import pose_particles
from localization.motion import Odometry
from localization.moves import SearchMoves
from localization.search import Ranked, RefineSteps, descend, retrace, scatter
from localization.state import CostFunction, Measurement, Particles

FOLLOW_STEPS = RefineSteps(rounds=3, spawn=8, xy_m=2.0, alt_m=2.0, yaw_deg=1.0)
"""Each frame's descent of a track: the odometry's error over one frame (3 % of a 50 m
step plus 0.5 m, 0.5 deg of yaw on the ``paper`` preset) is well inside its reach."""


def advance(particles: Particles, odometry: Odometry, meters_per_pixel: float) -> Particles:
    """The poses one frame later, moved by ``odometry`` exactly (no noise): the
    arithmetic of :func:`localization.motion.predict` without its noise, the inverse of
    :func:`localization.search.retrace`."""
    east, north = odometry.east_north(particles.yaw)
    return particles.replace(
        col=particles.col + east / meters_per_pixel,
        row=particles.row - north / meters_per_pixel,
        alt=particles.alt + odometry.dalt_m,
        yaw=torch.remainder(particles.yaw + odometry.dyaw_deg, 360.0),
    )


@dataclass(frozen=True)
class Tracks:
    """M place hypotheses followed frame by frame: ``poses`` (M,) at the newest frame,
    ``costs`` (M, F) float32 each one's cost in each of the F frames followed, oldest
    first (the cost function's units)."""

    poses: Particles
    costs: torch.Tensor

    @classmethod
    def start(cls, ranked: Ranked) -> Tracks:
        """One track per pose of ``ranked`` (a search's peaks with their costs)."""
        if len(ranked) == 0:
            raise ValueError("sequence matching needs at least one peak")
        return cls(ranked.particles, ranked.costs.clone()[:, None])

    @property
    def frames(self) -> int:
        """Frames followed."""
        return int(self.costs.shape[1])

    @property
    def total(self) -> torch.Tensor:
        """(M,) the sum of every track's costs."""
        return self.costs.sum(dim=1)

    def mean(self) -> torch.Tensor:
        """(M,) mean cost per frame of every track."""
        return self.costs.mean(dim=1)

    def gaps_px(self, track: int) -> torch.Tensor:
        """(M,) horizontal distance (working pixels) of every track from ``track``."""
        poses = self.poses
        return torch.hypot(poses.col - poses.col[track], poses.row - poses.row[track])


def follow(
    tracks: Tracks,
    odometry: Odometry,
    cost: CostFunction,
    meters_per_pixel: float,
    window: tuple[float, float],
    generator: torch.Generator,
) -> Tracks:
    """``tracks`` one frame on: moved by ``odometry`` (:func:`advance`), each descended
    under ``cost`` (:data:`FOLLOW_STEPS`; altitudes in ``window``, metres) and its cost
    there added to its sum."""
    moved = advance(tracks.poses, odometry, meters_per_pixel)
    moved = moved.replace(alt=moved.alt.clamp(*window))
    ranked = descend(
        Ranked(moved, cost(moved)), cost, meters_per_pixel, window, generator, FOLLOW_STEPS
    )
    return Tracks(ranked.particles, torch.cat([tracks.costs, ranked.costs[:, None]], dim=1))


def backtrack(
    poses: Particles,
    frames: list[tuple[CostFunction, Odometry | None]],
    meters_per_pixel: float,
    window: tuple[float, float],
    generator: torch.Generator,
) -> torch.Tensor:
    """(M,) mean cost per frame of ``poses`` (M,) of the newest of ``frames`` followed
    back through them: :func:`follow` run backwards, each older pose the newer one with
    the odometry into it undone (:func:`localization.search.retrace`), descended under
    that frame's cost (:data:`FOLLOW_STEPS`; altitudes in ``window``, metres).
    ``frames``: oldest first, each frame's cost function and the odometry into it (None:
    the flight's first frame, where the trace stops)."""
    if not frames:
        raise ValueError("a backtrack needs at least one frame")
    total = torch.zeros(len(poses), device=poses.device)
    used = 0
    newer: Odometry | None = None
    for cost, odometry in reversed(frames):
        if newer is not None:
            poses = retrace(poses, newer, meters_per_pixel)
            poses = poses.replace(alt=poses.alt.clamp(*window))
        ranked = descend(
            Ranked(poses, cost(poses)), cost, meters_per_pixel, window, generator, FOLLOW_STEPS
        )
        poses, total, used = ranked.particles, total + ranked.costs, used + 1
        if odometry is None:
            break
        newer = odometry
    return total / used


def rival(tracks: Tracks, leader: int, apart_px: float) -> int:
    """The track of the lowest mean cost more than ``apart_px`` working pixels from the
    ``leader`` track (-1: none that far)."""
    apart = tracks.gaps_px(leader) > apart_px
    if not bool(apart.any()):
        return -1
    return int(torch.argmin(torch.where(apart, tracks.mean(), torch.inf)))


def margin(tracks: Tracks, leader: int, apart_px: float, floor: float) -> float:
    """How much better the ``leader`` track fits the sequence than the best track more
    than ``apart_px`` working pixels from it (:func:`rival`): (rival - leader) / leader
    of their mean costs, the leader's taken as at least ``floor`` (the filter's
    ``cost_floor``: two near-perfect fits do not differ by a ratio); inf: no track that
    far."""
    return _gap(tracks, leader, rival(tracks, leader, apart_px), floor)


def _gap(tracks: Tracks, leader: int, other: int, floor: float) -> float:
    """:func:`margin` against the track ``other`` (-1: none, inf)."""
    if other < 0:
        return float("inf")
    mean = tracks.mean()
    best = float(mean[leader])
    return (float(mean[other]) - best) / max(best, floor, 1e-9)


def lead_z(tracks: Tracks, leader: int, other: int) -> float:
    """How sure the ``leader`` track's lead over the ``other`` is: the paired t statistic
    of their per-frame cost differences (other - leader), mean over standard error
    (inf: fewer than two frames, or the same difference every frame)."""
    difference = (tracks.costs[other] - tracks.costs[leader]).double()
    if len(difference) < 2:
        return float("inf")
    spread = float(difference.std())
    mean = float(difference.mean())
    if spread == 0.0:
        return float("inf") if mean > 0 else 0.0
    return mean / (spread / len(difference) ** 0.5)


@dataclass(frozen=True)
class Lead:
    """The place that leads the sequence by ``settings.margin``: ``track``, the leading
    track's index (-1: none does), and ``frames``, in how many frames in a row it (or a
    track within ``settings.apart_m`` of it: the same place) has led so."""

    track: int = -1
    frames: int = 0


def lead(
    previous: Lead, tracks: Tracks, settings: SequenceConfig, meters_per_pixel: float, floor: float
) -> Lead:
    """This frame's :class:`Lead` after ``previous``: the track of the lowest mean cost,
    when it beats every track more than ``settings.apart_m`` from it by
    ``settings.margin`` (:func:`margin`, costs taken as at least ``floor``) and the best
    of them by ``settings.lead_z`` standard errors (:func:`lead_z`)."""
    apart_px = settings.apart_m / meters_per_pixel
    leader = int(torch.argmin(tracks.total))
    other = rival(tracks, leader, apart_px)
    if _gap(tracks, leader, other, floor) < settings.margin:
        return Lead()
    if other >= 0 and lead_z(tracks, leader, other) < settings.lead_z:
        return Lead()
    same = previous.track >= 0 and float(tracks.gaps_px(leader)[previous.track]) <= apart_px
    return Lead(leader, previous.frames + 1 if same else 1)


def agreed(lead: Lead, tracks: Tracks, settings: SequenceConfig) -> bool:
    """Whether the sequence agrees on ``lead``'s place: it has led by the margin for
    ``settings.steady_frames`` frames in a row, and ``settings.frames`` frames have been
    followed."""
    return tracks.frames >= settings.frames and lead.frames >= settings.steady_frames


class SequenceMatcher:
    """One flight's sequence matching: tracks begun from the structured peaks of the
    global ``moves``' latest draw (the first frame's, a recovery's), followed each frame
    until the sequence agrees on a place or the filter converges (then the place is
    ``held`` until the next recovery), or ``settings.frames_max`` frames pass (then begun
    again from a fresh structured search)."""

    def __init__(self, settings: SequenceConfig, moves: SearchMoves) -> None:
        self.settings = settings
        self.moves = moves
        self.tracks: Tracks | None = None
        self.lead = Lead()
        self.held = False
        """A place was found by the matching (or while it ran) since it last began."""
        self.undecided = False
        """The tracks ran ``settings.frames_max`` frames without agreeing since the matching
        last began: look-alikes fit as well, so only the matching may declare a place."""

    def begin(self, headed: bool) -> None:
        """Follow the peaks of the moves' latest draw from now on (none, matching disabled,
        or no compass heading on the frame (``headed`` false) while ``settings.headed_only``:
        stop)."""
        peaks = self.moves.peaks
        allowed = self.settings.enabled and (headed or not self.settings.headed_only)
        usable = allowed and peaks is not None and len(peaks) > 0
        self._start(peaks if usable else None)
        self.held = self.undecided = False

    def _start(self, peaks: Ranked | None) -> None:
        self.tracks = None if peaks is None else Tracks.start(peaks)
        self.lead = Lead() if self.tracks is None else self._lead(Lead(), self.tracks)

    def _lead(self, previous: Lead, tracks: Tracks) -> Lead:
        mpp, floor = self.moves.map.meters_per_pixel, self.moves.config.cost_floor
        return lead(previous, tracks, self.settings, mpp, floor)

    def settle(self, converged: bool) -> None:
        """Once the filter has ``converged`` while tracks are followed, the place is held
        and the tracks are dropped."""
        if converged and self.tracks is not None:
            self._start(None)
            self.held = True

    def ruled_out(
        self, current: Estimate, window: tuple[float, float], poses: Particles
    ) -> torch.Tensor:
        """(M,) bool: which of ``poses`` (far places at the newest frame) a longer
        sequence rules out while a place is held: followed back through the last
        ``settings.backtrack_frames`` frames (:func:`backtrack`; altitudes in ``window``,
        metres), their mean cost per frame trails that of the estimate ``current``
        followed back the same way by ``settings.margin`` (relative, the estimate's
        taken as at least the filter's ``cost_floor``). None ruled out otherwise, and
        none while ``backtrack_frames`` is 0 (the default)."""
        if not self.held or len(poses) == 0 or self.settings.backtrack_frames == 0:
            return torch.zeros(len(poses), dtype=torch.bool, device=poses.device)
        moves = self.moves
        frames = list(moves.recent)[-self.settings.backtrack_frames :]
        held = pose_particles([current.mode], poses.device)
        mpp = moves.map.meters_per_pixel
        means = backtrack(Particles.concat([held, poses]), frames, mpp, window, moves.generator)
        floor = max(float(means[0]), moves.config.cost_floor, 1e-9)
        return (means[1:] - means[0]) / floor >= self.settings.margin

    def frame(
        self,
        particles: Particles,
        odometry: Odometry | None,
        measurement: Measurement,
        window: tuple[float, float],
    ) -> Particles:
        """Follow the tracks into this frame (``odometry`` into it; its full cost;
        altitudes in ``window``, metres): when the sequence agrees (:func:`agreed`),
        ``particles`` are replaced by as many equally weighted ones around the agreed
        place (``settings.spread_m`` horizontally, 1.5x that in metres of altitude, that
        many degrees of yaw), the tracks stop and the place is held; otherwise
        ``particles`` as they are."""
        if self.tracks is None or odometry is None:
            return particles
        mpp = self.moves.map.meters_per_pixel
        generator = self.moves.generator
        tracks = follow(self.tracks, odometry, measurement.cost, mpp, window, generator)
        self.tracks, self.lead = tracks, self._lead(self.lead, tracks)
        if not agreed(self.lead, tracks, self.settings):
            if tracks.frames >= self.settings.frames_max and self.moves.structured(measurement):
                self._start(self.moves.correlate(measurement, window))
                self.undecided = True
            return particles
        place = tracks.poses.take(torch.tensor([self.lead.track], device=tracks.poses.device))
        self._start(None)
        self.held, self.undecided = True, False
        spread = self.settings.spread_m
        sigma = (spread, 1.5 * spread, spread)
        cloud = scatter(place, len(particles), sigma, mpp, window, generator)
        return cloud.replace(log_w=torch.zeros(len(particles), device=cloud.device))
