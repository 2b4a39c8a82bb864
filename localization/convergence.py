"""Whether the filter has converged: one place locked over several frames, a view that
stays consistent with it, and, after a recovery, the lock that confirms it.

A single tight mode in one frame is not a fix: :class:`Convergence` declares a *lock*
once one mode has held ``modes.converge_frames`` frames in a row, each found where the
odometry predicted the previous one, with a view that fits it in most of them (a view
fits when its cost is not inconsistent with the recent locked frames' or, while a
recovery is pending, when it fits far better than the frames that started it), or twice
as many frames whatever the views cost (terrain or masks that stay poor). The
consistency monitor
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
from collections import deque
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
    """A recovery's global re-seeding not yet confirmed by a lock: pending since frame
    ``frame`` (the first of the recoveries made while one was pending), the last made
    while the lock that began at ``held_start`` held (None: none held)."""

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
        self.view_fits: deque[bool] = deque(maxlen=self.modes.converge_frames)
        """Whether the view fitted the mode, in each of the streak's last frames."""
        self.in_lock = False
        """Whether the current streak holds a lock."""
        self.lock_start = 0
        """The first frame of the current lock (before it holds: of the streak)."""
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
        asked: list[float] = []

        def cost_once() -> float:
            if not asked:
                asked.append(cost_at_estimate())
            return asked[0]

        locked = self._follow(current, odometry, fits=self._fits(cost_once))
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
            cost = cost_once()
            inconsistent, recover = self.monitor.update(cost, locked and not astray)
        recover = recover and self.recovery_enabled
        if recover:
            since = self.frame if self.pending is None else self.pending.frame
            self.pending = PendingRecovery(since, self.lock_start if locked else None)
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

    def _fits(self, cost: Callable[[], float]) -> bool:
        """Whether the view fits the estimate well enough for the frame to count toward
        a lock: its ``cost`` at the estimate consistent with the monitor's reference (or
        no reference yet); or, while a recovery is pending, so far below the frames that
        started it that they would be inconsistent with it (a kidnap into terrain whose
        views cost more than the old reference's: the new place fits far better than the
        lost one did; a look-alike that fits only somewhat better does not count)."""
        monitor = self.monitor
        if not monitor.judging() or not monitor.inconsistent(cost()):
            return True
        return self.pending is not None and monitor.beats_alarm(cost())

    def _follow(self, current: Estimate, odometry: Odometry | None, fits: bool) -> bool:
        """Whether one mode is locked: a single tight mode (``current.converged``) for
        ``modes.converge_frames`` frames in a row, each found where the odometry predicted
        the previous one, and the view fitting it (``fits``, :meth:`_fits`) in most of the
        last ``modes.converge_frames``; or for twice as many frames in a row, whatever the
        views cost (a place whose views stay costly: poor masks, new terrain). A mode
        found in one frame and lost in the next is no fix, nor a look-alike that leads a
        recovery's re-seed for a few frames while the views fit it no better than the
        lost place; with 3 frames or more, one bad view does not veto a lock. A lock held
        keeps through frames that do not fit (the consistency monitor judges those)."""
        previous, self.previous = self.previous, current
        if not current.converged or not self._continues(previous, current, odometry):
            self.streak = 0
            self.view_fits.clear()
            self.in_lock = False
            if not current.converged:
                return False
        if self.streak == 0:
            self.lock_start = self.frame
        self.streak += 1
        self.view_fits.append(fits)
        n = self.modes.converge_frames
        fitted = self.streak >= n and 2 * sum(self.view_fits) > n
        if not self.in_lock and (fitted or self.streak >= 2 * n):
            self.in_lock = True
            self.lock_start = self.frame - n + 1
        return self.in_lock

    def _continues(
        self, previous: Estimate | None, current: Estimate, odometry: Odometry | None
    ) -> bool:
        """Whether ``current``'s mode is where the odometry moved ``previous``'s (within
        ``modes.converge_m``), both single tight modes."""
        if previous is None or not previous.converged:
            return False
        mpp = self.meters_per_pixel
        col, row = previous.mode.col, previous.mode.row
        if odometry is not None:
            east, north = odometry.east_north(previous.mode.yaw)
            col, row = col + east / mpp, row - north / mpp
        jump_m = math.hypot(current.mode.col - col, current.mode.row - row) * mpp
        return jump_m < self.modes.converge_m

    def _confirm(self, locked: bool) -> None:
        """After a recovery, the first lock that holds ``modes.converge_frames`` frames
        against the global re-seed is the best place there is: the one that held through
        the recovery (the re-seed found nothing better) or one the re-seed found (its mode
        held since the recovery). The view's cost level has changed (new
        terrain), so the monitor restarts its reference from it; until then the old
        reference keeps judging, and the estimate is not declared converged."""
        pending = self.pending
        if pending is None or not locked:
            return
        held = pending.held_start is not None and self.lock_start == pending.held_start
        found = self.frame - self.streak + 1 >= pending.frame  # the streak began since
        if (held or found) and self.frame - pending.frame >= self.modes.converge_frames:
            self.monitor.restart()
            self.pending = None
