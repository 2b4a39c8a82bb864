"""Convergence over the frames: a lock needs one mode held where the odometry predicts it,
rechecks come on schedule, and a recovery is confirmed by the first lock that holds."""

from __future__ import annotations

import math

from localization.config import FilterConfig, ModeConfig, RecheckConfig, SearchConfig
from localization.convergence import Convergence
from localization.estimate import Estimate, Mode
from localization.motion import Odometry


def _at(col: float, row: float = 500.0, tight: bool = True) -> Estimate:
    mode = Mode(col=col, row=row, alt=100.0, yaw=90.0, spread_m=2.0, mass=1.0)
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


def test_a_recovery_waits_for_a_lock_that_holds_then_the_reference_restarts() -> None:
    convergence = Convergence(FilterConfig(modes=ModeConfig(converge_frames=3)), 1.0)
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
