"""Whether the filter has converged: one place locked over several frames, a view that
stays consistent with it, and, after a recovery, the lock that confirms it.

A single tight mode in one frame is not a fix: :class:`Convergence` declares a *lock*
once one mode has held ``modes.converge_frames`` frames in a row, each found where the
odometry predicted the previous one. The consistency monitor
(:mod:`localization.consistency`) then compares the cost at the estimate with the
recent locked frames and asks for a recovery after a sustained run of inconsistent ones.
The filter reports a frame as converged when it is locked and consistent. After a
recovery, a lock at an altitude the odometry rules out (off the altitude last held, moved
by the climb since, by more than ``recovery.altitude_ratio``) is refused: not converged,
and not confirmed; so until the recovery is confirmed its re-seed and the exploration
search only the altitudes such a lock may hold (:meth:`Convergence.reachable`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from localization.config import FilterConfig
from localization.consistency import ConsistencyMonitor
from localization.estimate import Estimate
from localization.motion import Odometry


@dataclass(frozen=True)
class Verdict:
    """One frame judged: ``locked``: one mode held long enough; ``cost``: the observation
    cost at the estimate (NaN before the first lock); ``inconsistent``: that cost was far
    above the recent locked frames'; ``recover``: start a recovery now; ``astray``: a
    lock after a recovery at an altitude the odometry rules out."""

    locked: bool
    cost: float
    inconsistent: bool
    recover: bool
    astray: bool = False

    @property
    def converged(self) -> bool:
        """Locked on one place, the view consistent with it, at a possible altitude."""
        return self.locked and not self.inconsistent and not self.astray


@dataclass(frozen=True)
class PendingRecovery:
    """A recovery's global re-seeding not yet confirmed by a lock: made at frame
    ``frame``, while the lock that began at ``held_start`` held (None: none held)."""

    frame: int
    held_start: int | None


def altitude_astray(alt_m: float, held_alt_m: float | None, ratio: float) -> bool:
    """Whether ``alt_m`` is off ``held_alt_m`` (both metres above the ground; None:
    unknown, never astray) by more than ``ratio`` (>= 1) either way."""
    if held_alt_m is None:
        return False
    low, high = sorted((max(alt_m, 1e-6), max(held_alt_m, 1e-6)))
    return high > ratio * low


class Convergence:
    """Convergence over the frames of one flight (see the module docstring)."""

    def __init__(self, config: FilterConfig, meters_per_pixel: float) -> None:
        self.modes = config.modes
        self.recovery_enabled = config.recovery.enabled
        self.altitude_ratio = config.recovery.altitude_ratio
        self.recheck = config.search.recheck
        self.meters_per_pixel = meters_per_pixel
        self.monitor = ConsistencyMonitor(
            ratio=config.recovery.divergence_ratio,
            floor=config.cost_floor,
            frames=config.recovery.divergence_frames,
            cooldown=config.recovery.cooldown,
        )
        self.frame = 0
        """Frames judged so far."""
        self.streak = 0
        """Consecutive frames the current mode has held."""
        self.lock_start = 0
        """The frame where the current streak began."""
        self.previous: Estimate | None = None
        self.pending: PendingRecovery | None = None
        self.held_alt_m: float | None = None
        """The altitude of the last converged frame, moved by the odometry's climb since
        (metres; None before the first)."""

    def judge(
        self, current: Estimate, odometry: Odometry | None, cost_at_estimate: Callable[[], float]
    ) -> Verdict:
        """Judge one frame's estimate; ``odometry``: the motion into this frame;
        ``cost_at_estimate``: the view's cost at the estimate (asked only when the
        monitor needs it). A recovery is recorded here when recovery is enabled."""
        locked = self._follow(current, odometry)
        if odometry is not None and self.held_alt_m is not None:
            self.held_alt_m += odometry.dalt_m
        astray = (
            locked
            and self.pending is not None
            and altitude_astray(current.mode.alt, self.held_alt_m, self.altitude_ratio)
        )
        self._confirm(locked and not astray)
        cost = float("nan")
        inconsistent = recover = False
        if locked or self.monitor.reference() is not None:
            cost = cost_at_estimate()
            inconsistent, recover = self.monitor.update(cost, locked and not astray)
        recover = recover and self.recovery_enabled
        if recover:
            self.pending = PendingRecovery(self.frame, self.lock_start if locked else None)
        self.frame += 1
        verdict = Verdict(locked, cost, inconsistent, recover, astray)
        if verdict.converged:
            self.held_alt_m = current.mode.alt
        return verdict

    def reachable(self, window: tuple[float, float]) -> tuple[float, float]:
        """The altitudes (low, high) metres of ``window`` where a lock could be
        confirmed: while a recovery is pending, those within ``recovery.altitude_ratio``
        of the altitude last held (a recovery's searches look nowhere else); otherwise,
        or when the two do not overlap, ``window`` itself."""
        if self.pending is None or self.held_alt_m is None:
            return window
        held = max(self.held_alt_m, 1e-6)
        low = max(window[0], held / self.altitude_ratio)
        high = min(window[1], held * self.altitude_ratio)
        return (low, high) if low < high else window

    def recheck_due(self, converged: bool, reseeded: bool) -> bool:
        """Whether a recheck for a far rival runs after the frame just judged. Converged:
        at the first declaration and every ``search.recheck.frames`` locked frames after;
        otherwise every ``search.recheck.frames`` frames once ``search.recheck.history``
        frames have been seen. Never in a recovery's frame."""
        every = self.recheck.frames
        if reseeded or every <= 0:
            return False
        if converged:
            locked = self.frame - 1 - self.lock_start
            return locked % every == (self.modes.converge_frames - 1) % every
        return self.frame >= self.recheck.history and self.frame % every == 0

    def _follow(self, current: Estimate, odometry: Odometry | None) -> bool:
        """Whether one mode is locked: a single tight mode (``current.converged``) for
        ``modes.converge_frames`` frames in a row, each found where the odometry predicted
        the previous one. A mode found in one frame and lost in the next is not a fix."""
        previous, self.previous = self.previous, current
        if not current.converged:
            self.streak = 0
            return False
        if previous is None or not previous.converged:
            self.streak = 1
            self.lock_start = self.frame
            return self.streak >= self.modes.converge_frames
        mpp = self.meters_per_pixel
        col, row = previous.mode.col, previous.mode.row
        if odometry is not None:
            east, north = odometry.east_north(previous.mode.yaw)
            col, row = col + east / mpp, row - north / mpp
        jump_m = math.hypot(current.mode.col - col, current.mode.row - row) * mpp
        if jump_m < self.modes.converge_m:
            self.streak += 1
        else:
            self.streak = 1
            self.lock_start = self.frame
        return self.streak >= self.modes.converge_frames

    def _confirm(self, locked: bool) -> None:
        """After a recovery, the first lock that holds ``modes.converge_frames`` frames
        against the global re-seed is the best place there is: the one that held through
        the recovery (the re-seed found nothing better) or one the re-seed found (a lock
        started at or after the recovery). The view's cost level has changed (new
        terrain), so the monitor restarts its reference from it; until then the old
        reference keeps judging, and the estimate is not declared converged."""
        pending = self.pending
        if pending is None or not locked:
            return
        held = pending.held_start is not None and self.lock_start == pending.held_start
        found = self.lock_start >= pending.frame
        if (held or found) and self.frame - pending.frame >= self.modes.converge_frames:
            self.monitor.restart()
            self.pending = None
