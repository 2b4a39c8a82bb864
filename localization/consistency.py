"""Wrong-mode detection: is the view still explained by the pose the filter holds?

While the filter is locked on the right place (:mod:`localization.convergence`), the
observation cost at its estimate stays near a typical level. A wrong place that fitted
for a while (a look-alike patch of houses), or a kidnapping, shows as a cost far above
the level of the recent consistent frames, and it stays there. One bad frame (a blurred
view, a wrong segmentation) must not start a recovery, so the detector asks for several
inconsistent frames in a row.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field


def reference_cost(costs: Sequence[float]) -> float:
    """The running reference: the median of the recent consistent frames' costs."""
    if not costs:
        raise ValueError("no reference costs yet")
    ordered = sorted(costs)
    middle = len(ordered) // 2
    if len(ordered) % 2:
        return float(ordered[middle])
    return float(ordered[middle - 1] + ordered[middle]) / 2


def is_inconsistent(cost: float, reference: float, ratio: float, floor: float) -> bool:
    """The frame's cost at the estimate exceeds ``ratio`` x the reference, where the
    reference is never taken below ``floor`` (a near-perfect match must not make an
    ordinary frame look wrong)."""
    return cost > ratio * max(reference, floor)


def sustained(flags: Sequence[bool], frames: int) -> bool:
    """The last ``frames`` flags are all set."""
    return frames > 0 and len(flags) >= frames and all(list(flags)[-frames:])


@dataclass
class ConsistencyMonitor:
    """Running reference and recent verdicts of the cost at the estimate.

    A recovery should start when the reference has at least ``min_reference`` frames
    (locked, consistent ones) and the last ``frames`` frames were all inconsistent. The
    reference survives recovery (a re-convergence onto a wrong place is caught as well);
    after a recovery the monitor waits ``cooldown`` frames before it may fire again.
    ``alarm_cost``: the lowest cost of the frames that started the last recovery (None
    before one, and after :meth:`restart`).
    """

    ratio: float = 2.5
    floor: float = 0.1
    frames: int = 3
    window: int = 10
    min_reference: int = 3
    cooldown: int = 6
    references: deque[float] = field(default_factory=deque)
    flags: deque[bool] = field(default_factory=deque)
    costs: deque[float] = field(default_factory=deque)
    """The costs of the frames ``flags`` judged."""
    wait: int = 0
    alarm_cost: float | None = None

    def reference(self) -> float | None:
        return reference_cost(self.references) if len(self.references) else None

    def judging(self) -> bool:
        """Whether frames are judged: the reference has ``min_reference`` frames."""
        return len(self.references) >= self.min_reference

    def inconsistent(self, cost: float) -> bool:
        """Whether ``cost`` at the estimate is inconsistent with the reference (False
        while it is not :meth:`judging`); records nothing."""
        return self.judging() and is_inconsistent(
            cost, reference_cost(self.references), self.ratio, self.floor
        )

    def beats_alarm(self, cost: float) -> bool:
        """Whether ``cost`` at the estimate fits far better than the frames that started
        the last recovery: they would be inconsistent with it as the reference (False
        before a recovery and after :meth:`restart`)."""
        alarm = self.alarm_cost
        return alarm is not None and is_inconsistent(alarm, cost, self.ratio, self.floor)

    def update(self, cost: float, locked: bool) -> tuple[bool, bool]:
        """Judge one frame's ``cost`` at the estimate; ``locked``: the filter holds a
        stable single mode. Returns (this frame is inconsistent, start a recovery).

        Before the reference exists (the filter has not locked yet) nothing is judged.
        After it, every frame is: a frame where the lock was lost is judged at the
        heaviest cluster, so a wrong mode that dissolves is caught as well.
        """
        if self.wait > 0:
            self.wait -= 1
        if not self.judging():
            if locked:
                self._trust(cost)
            return False, False
        bad = self.inconsistent(cost)
        self.flags.append(bad)
        self.costs.append(cost)
        while len(self.flags) > self.frames:
            self.flags.popleft()
            self.costs.popleft()
        if not bad:
            if locked:
                self._trust(cost)
            return False, False
        if self.wait == 0 and sustained(self.flags, self.frames):
            self.alarm_cost = min(self.costs)
            self.flags.clear()
            self.costs.clear()
            self.wait = self.cooldown
            return True, True
        return True, False

    def restart(self) -> None:
        """Forget the reference, the verdicts and the alarm: the next locked frames set a
        new level (after a global search confirmed the mode the filter holds)."""
        self.references.clear()
        self.flags.clear()
        self.costs.clear()
        self.alarm_cost = None

    def _trust(self, cost: float) -> None:
        self.references.append(cost)
        while len(self.references) > self.window:
            self.references.popleft()


def plausible(costs: Sequence[float], ratio: float, floor: float) -> list[bool]:
    """Which modes still explain the view: the cost at each mode's centre is within
    ``ratio`` of the best mode's (never taken below ``floor``)."""
    if not costs:
        return []
    best = max(min(costs), floor)
    return [cost <= ratio * best for cost in costs]
