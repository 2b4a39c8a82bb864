"""Convergence over the frames: a lock needs one mode held where the odometry predicts it,
rechecks come on schedule, and a recovery is confirmed by the first lock that holds."""

from __future__ import annotations

import math

import pytest

from localization.config import (
    FilterConfig,
    ModeConfig,
    RecheckConfig,
    RecoveryConfig,
    SearchConfig,
)
from localization.convergence import Convergence, altitude_astray
from localization.estimate import Estimate, Mode
from localization.motion import Odometry


def _at(col: float, row: float = 500.0, tight: bool = True, alt: float = 100.0) -> Estimate:
    mode = Mode(col=col, row=row, alt=alt, yaw=90.0, spread_m=2.0, mass=1.0)
    return Estimate(mode, converged=tight, modes=(mode,))


EAST_10_M = Odometry(forward_m=10.0)  # yaw 90: forward is east
"""At yaw 90 degrees the body's forward axis points east: +10 working px at 1 m/px."""


def _judge(convergence: Convergence, estimate: Estimate, cost: float = 1.0) -> tuple[bool, bool]:
    verdict = convergence.judge(estimate, EAST_10_M, lambda: cost)
    return verdict.locked, verdict.converged


def test_a_lock_needs_converge_frames_where_the_odometry_predicts() -> None:
    convergence = Convergence(FilterConfig(modes=ModeConfig(converge_frames=3)), 1.0)
    assert [_judge(convergence, _at(100.0 + 10 * k))[0] for k in range(4)] == [
        False, False, True, True,
    ]  # fmt: skip
    assert convergence.lock_start == 0
    # a jump of 50 m against the odometry's 10 m east starts a new streak at frame 4
    assert _judge(convergence, _at(190.0)) == (False, False)
    assert convergence.lock_start == 4
    assert [_judge(convergence, _at(200.0 + 10 * k))[0] for k in range(2)] == [False, True]
    assert _judge(convergence, _at(230.0, tight=False)) == (False, False)  # a loose cloud
    assert convergence.streak == 0 and convergence.frame == 8


def test_the_cost_at_the_estimate_is_asked_only_once_the_monitor_needs_it() -> None:
    convergence = Convergence(FilterConfig(), 1.0)
    asked: list[int] = []

    def cost() -> float:
        asked.append(convergence.frame)
        return 1.0

    for k in range(4):
        verdict = convergence.judge(_at(100.0 + 10 * k), EAST_10_M, cost)
    assert asked == [2, 3]  # from the first locked frame on
    assert verdict.cost == 1.0 and not verdict.inconsistent
    assert math.isnan(Convergence(FilterConfig(), 1.0).judge(_at(0.0), None, cost).cost)


def test_rechecks_come_at_the_first_lock_and_every_recheck_frames_after() -> None:
    config = FilterConfig(search=SearchConfig(recheck=RecheckConfig(frames=4, history=2)))
    locked = Convergence(config, 1.0)
    due = []
    for k in range(12):
        _judge(locked, _at(100.0 + 10 * k))
        due.append(locked.recheck_due(converged=k >= 2, reseeded=False))
    assert [k for k, d in enumerate(due) if d] == [2, 6, 10]
    assert not locked.recheck_due(converged=True, reseeded=True)  # never beside a recovery
    searching = Convergence(config, 1.0)
    due = []
    for _ in range(9):
        searching.judge(_at(0.0, tight=False), None, lambda: 1.0)
        due.append(searching.recheck_due(converged=False, reseeded=False))
    assert [k + 1 for k, d in enumerate(due) if d] == [4, 8]  # frames seen: every 4th
    never = Convergence(FilterConfig(search=SearchConfig(recheck=RecheckConfig(frames=0))), 1.0)
    assert not never.recheck_due(converged=True, reseeded=False)


THREE_FRAMES = RecoveryConfig(divergence_frames=3)
"""A recovery after three inconsistent frames in a row (the default asks for two)."""


def test_a_recovery_waits_for_a_lock_that_holds_then_the_reference_restarts() -> None:
    config = FilterConfig(modes=ModeConfig(converge_frames=3), recovery=THREE_FRAMES)
    convergence = Convergence(config, 1.0)
    for k in range(6):  # locked from frame 2; the reference fills with cost 1
        _judge(convergence, _at(100.0 + 10 * k))
    recovered = [convergence.judge(_at(160.0 + 10 * k), EAST_10_M, lambda: 9.0) for k in range(3)]
    assert [v.inconsistent for v in recovered] == [True, True, True]
    assert [v.recover for v in recovered] == [False, False, True]
    assert convergence.pending is not None and convergence.pending.frame == 8
    assert convergence.pending.held_start == 0  # the lock held through the alarm
    assert convergence.monitor.reference() == 1.0
    # the held lock keeps going; three frames after the recovery it is confirmed
    for k in range(3):
        _judge(convergence, _at(190.0 + 10 * k), cost=9.0)
    assert convergence.pending is None
    assert convergence.monitor.reference() == 9.0  # the new terrain's level


def test_a_disabled_recovery_never_asks_for_one() -> None:
    from localization.config import RecoveryConfig

    convergence = Convergence(FilterConfig(recovery=RecoveryConfig(enabled=False)), 1.0)
    for k in range(6):
        _judge(convergence, _at(100.0 + 10 * k))
    verdicts = [convergence.judge(_at(160.0 + 10 * k), EAST_10_M, lambda: 9.0) for k in range(3)]
    assert [v.inconsistent for v in verdicts] == [True, True, True]
    assert not any(v.recover for v in verdicts) and convergence.pending is None


def _relock_after_a_recovery(alt_m: float, climb_m: float = 0.0) -> list[bool]:
    """The run that false-locked on a real SegFormer's masks (s101, issue 20), at small
    size: locked at 195 m with a cost of ~1; the masks worsen, so the cost at the right
    pose rises ninefold and a recovery starts; the re-seed then locks 500 m away at
    ``alt_m`` with a cost of 2, under the old reference's alarm (2.5 x 1). The odometry
    climbs ``climb_m`` a frame. Returns the converged flag of the new lock's frames."""
    config = FilterConfig(modes=ModeConfig(converge_frames=3), recovery=THREE_FRAMES)
    convergence = Convergence(config, 1.0)
    climb = Odometry(forward_m=10.0, dalt_m=climb_m)
    alt = 195.0
    for k in range(6):
        convergence.judge(_at(100.0 + 10 * k, alt=alt), climb, lambda: 1.0)
        alt += climb_m
    for k in range(3):
        convergence.judge(_at(160.0 + 10 * k, alt=alt), climb, lambda: 9.0)
        alt += climb_m
    assert convergence.pending is not None  # the recovery started
    converged = []
    for k in range(8):
        estimate = _at(700.0 + 10 * k, alt=alt_m + k * climb_m)
        converged.append(convergence.judge(estimate, climb, lambda: 2.0).converged)
    return converged


def test_a_lock_after_a_recovery_at_an_altitude_the_odometry_rules_out_is_no_fix() -> None:
    # the real run's wrong place at 83 m (a small footprint fits a noisy mask's look-alikes)
    assert _relock_after_a_recovery(83.0) == [False] * 8
    # a kidnap: the same altitude elsewhere is confirmed once locked
    assert _relock_after_a_recovery(190.0) == [False, False, True, True, True, True, True, True]
    # the altitude held is moved by the odometry's climb: 195 m + 9 x 10 m climbed = 285 m
    assert _relock_after_a_recovery(280.0, climb_m=10.0)[2:] == [True] * 6
    assert _relock_after_a_recovery(190.0, climb_m=10.0) == [False] * 8


def test_an_altitude_is_astray_beyond_the_ratio_either_way() -> None:
    assert not altitude_astray(83.0, None, 1.25)  # nothing held yet
    assert not altitude_astray(240.0, 200.0, 1.25) and not altitude_astray(160.0, 200.0, 1.25)
    assert altitude_astray(251.0, 200.0, 1.25) and altitude_astray(159.0, 200.0, 1.25)


def test_the_default_recovery_starts_after_two_inconsistent_frames() -> None:
    convergence = Convergence(FilterConfig(modes=ModeConfig(converge_frames=3)), 1.0)
    for k in range(6):
        _judge(convergence, _at(100.0 + 10 * k))
    verdicts = [convergence.judge(_at(160.0 + 10 * k), EAST_10_M, lambda: 9.0) for k in range(3)]
    assert [v.recover for v in verdicts] == [False, True, False]  # then the cooldown


def test_a_pending_recovery_searches_only_the_altitudes_a_lock_may_be_confirmed_at() -> None:
    convergence = Convergence(FilterConfig(modes=ModeConfig(converge_frames=3)), 1.0)
    window = (100.0, 300.0)
    assert convergence.reachable(window) == window  # nothing held yet
    climb = Odometry(forward_m=10.0, dalt_m=2.0)
    for k in range(6):  # locked at 200 m, climbing 2 m a frame
        convergence.judge(_at(100.0 + 10 * k, alt=200.0 + 2 * k), climb, lambda: 1.0)
    assert convergence.reachable(window) == window  # locked, no recovery pending
    while convergence.pending is None:  # a kidnap: the view no longer fits
        convergence.judge(_at(700.0, alt=150.0), climb, lambda: 9.0)
    held = 210.0 + 2 * 2  # the last lock's 210 m, moved by the two frames' climb
    assert convergence.reachable(window) == pytest.approx((held / 1.25, held * 1.25))
    assert convergence.reachable((100.0, 200.0)) == pytest.approx((held / 1.25, 200.0))
    assert convergence.reachable((280.0, 300.0)) == (280.0, 300.0)  # no overlap: as it is
    for k in range(3):  # a lock at the held altitude confirms the recovery
        convergence.judge(_at(800.0 + 10 * k, alt=held), climb, lambda: 2.0)
    assert convergence.pending is None and convergence.reachable(window) == window


def test_only_frames_whose_view_fits_build_a_lock() -> None:
    """The model suite's single-frame false locks (issue 22): a recovery re-seeds, a
    look-alike leads for two frames whose view does not fit it (cost 9 against the
    reference's 1) and a third that fits by chance; the three do not make a lock, nor
    the next three (one fits); two of three do."""
    convergence = Convergence(FilterConfig(modes=ModeConfig(converge_frames=3)), 1.0)
    for k in range(6):
        _judge(convergence, _at(100.0 + 10 * k))
    alarm = [convergence.judge(_at(160.0 + 10 * k), EAST_10_M, lambda: 9.0) for k in range(2)]
    assert [v.recover for v in alarm] == [False, True]
    costs = [9.0, 9.0, 2.0, 9.0, 2.0, 2.0, 2.0]
    verdicts = [
        convergence.judge(_at(700.0 + 10 * k), EAST_10_M, lambda c=c: c)
        for k, c in enumerate(costs)
    ]
    assert [v.locked for v in verdicts] == [False, False, False, False, True, True, True]
    assert verdicts[4].converged and convergence.pending is None
    assert convergence.lock_start == 10  # the first of the three frames of the lock
    # a lock already held keeps through a frame that does not fit (not converged there)
    held = convergence.judge(_at(770.0), EAST_10_M, lambda: 9.0)
    assert held.locked and held.inconsistent and not held.converged


def test_after_a_kidnap_a_place_that_fits_far_better_than_the_lost_one_builds_a_lock() -> None:
    """New terrain whose views cost 4 against the old reference's 1 (inconsistent), where
    the lost place cost 20: the place found fits far better than the one lost (20 > 2.5
    x 4), so its frames count; one that fits only somewhat better (cost 9: the model
    suite's look-alike at 7-8 against 15-22) does not."""

    def relock(cost: float) -> list[bool]:
        convergence = Convergence(FilterConfig(modes=ModeConfig(converge_frames=3)), 1.0)
        for k in range(6):
            _judge(convergence, _at(100.0 + 10 * k))
        for k in range(2):
            convergence.judge(_at(160.0 + 10 * k), EAST_10_M, lambda: 20.0)
        assert convergence.monitor.alarm_cost == 20.0 and convergence.pending is not None
        return [_judge(convergence, _at(700.0 + 10 * k), cost=cost)[0] for k in range(4)]

    assert relock(4.0) == [False, False, True, True]
    assert relock(9.0) == [False] * 4


def test_one_view_that_does_not_fit_does_not_veto_a_lock() -> None:
    """The kidnap suite's route 13: after the recovery the true place is found and fits
    two frames; the third's view is a bad one (cost 4.1 against the reference's 1.6)."""
    convergence = Convergence(FilterConfig(modes=ModeConfig(converge_frames=3)), 1.0)
    for k in range(6):
        _judge(convergence, _at(100.0 + 10 * k), cost=1.6)
    for k in range(2):
        convergence.judge(_at(160.0 + 10 * k), EAST_10_M, lambda: 7.0)
    assert convergence.pending is not None
    relock = [
        _judge(convergence, _at(700.0 + 10 * k), cost=c) for k, c in enumerate((2.0, 1.8, 4.1))
    ]
    assert [locked for locked, _ in relock] == [False, False, True]
    assert convergence.pending is None  # confirmed: the reference restarts from here


def test_a_place_whose_views_stay_costly_locks_after_twice_the_frames() -> None:
    """The masks worsen for good at the right place (cost 9 against the reference's 1):
    the recovery fires, the re-seed's cloud breaks the lock for a frame, and the place's
    views never fit the old reference, nor beat the alarm (their own cost). The mode held
    for 2 x ``converge_frames`` frames locks and confirms the recovery all the same (a
    second reader's case: without it the recovery never ended)."""
    convergence = Convergence(FilterConfig(modes=ModeConfig(converge_frames=3)), 1.0)
    for k in range(6):
        _judge(convergence, _at(100.0 + 10 * k))
    alarm = [convergence.judge(_at(160.0 + 10 * k), EAST_10_M, lambda: 9.0) for k in range(2)]
    assert alarm[-1].recover
    assert _judge(convergence, _at(180.0, tight=False), cost=9.0) == (False, False)
    relock = [_judge(convergence, _at(190.0 + 10 * k), cost=9.0) for k in range(8)]
    assert [locked for locked, _ in relock] == [False] * 5 + [True] * 3
    assert [converged for _, converged in relock] == [False] * 5 + [True] * 3
    assert convergence.pending is None and convergence.monitor.reference() == 9.0
