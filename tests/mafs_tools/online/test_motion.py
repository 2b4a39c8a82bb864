"""Odometry between two processed frames: composed over dropped frames, interpolated on a
track; one step is the offline step itself."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from localization.motion import Odometry
from localization.online import CapturedFrame
from mafs_tools.geo import body_to_east_north
from mafs_tools.online.motion import RecordedOdometry, TrackMotion, compose_odometry

IMAGE = np.zeros((2, 2, 3), np.uint8)


def frame(sequence: int, time_s: float = 0.0) -> CapturedFrame:
    return CapturedFrame(sequence, f"{sequence}", time_s, 0.0, IMAGE)


step = st.builds(
    Odometry,
    forward_m=st.floats(-30, 30),
    right_m=st.floats(-30, 30),
    dyaw_deg=st.floats(-40, 40),
    dalt_m=st.floats(-5, 5),
)


@settings(max_examples=60, deadline=None)
@given(steps=st.lists(step, min_size=2, max_size=6), yaw0=st.floats(0, 360))
def test_composed_body_steps_move_a_pose_as_the_steps_in_turn(
    steps: list[Odometry], yaw0: float
) -> None:
    east = north = alt = 0.0
    yaw = yaw0
    for s in steps:
        de, dn = body_to_east_north(s.forward_m, s.right_m, yaw)
        east, north, yaw, alt = (
            east + float(de),
            north + float(dn),
            yaw + s.dyaw_deg,
            alt + s.dalt_m,
        )
    one = compose_odometry(steps)
    de, dn = one.east_north(yaw0)
    assert float(de) == pytest.approx(east, abs=1e-6) and float(dn) == pytest.approx(
        north, abs=1e-6
    )
    assert one.dyaw_deg == pytest.approx(yaw - yaw0) and one.dalt_m == pytest.approx(alt)


def test_one_step_is_the_recorded_step_itself() -> None:
    steps = [None, Odometry(3.0, 1.0, 2.0, 0.5), Odometry(4.0, 0.0, -1.0, 0.0)]
    recorded = RecordedOdometry(steps)
    assert recorded.odometry(None, frame(0)) is None
    assert recorded.odometry(frame(0), frame(1)) is steps[1]
    both = recorded.odometry(frame(0), frame(2))
    assert both is not None and both.dyaw_deg == pytest.approx(1.0)


def test_world_steps_add_up() -> None:
    steps = [Odometry(east_m=1.0, north_m=2.0, dyaw_deg=3.0), Odometry(east_m=-4.0, north_m=1.0)]
    one = compose_odometry(steps)
    assert (one.east_m, one.north_m, one.dyaw_deg) == (-3.0, 3.0, 3.0)
    assert one.step_m == pytest.approx(math.hypot(3.0, 3.0))


def test_a_track_is_interpolated_at_the_frames_times() -> None:
    track = TrackMotion()
    for t in range(5):
        track.add_position(float(t), east_m=2.0 * t, north_m=-1.0 * t, alt_m=100.0 + t)
        track.add_heading(float(t), yaw_deg=(350.0 + 5.0 * t) % 360.0)
    track.add_position(2.0, 99.0, 99.0, 99.0)  # a time already held: ignored
    got = track.odometry(frame(0, 0.5), frame(1, 3.5))
    assert got is not None
    assert (got.east_m, got.north_m, got.dalt_m) == pytest.approx((6.0, -3.0, 3.0))
    assert got.dyaw_deg == pytest.approx(15.0)  # across north: 352.5 -> 7.5
    assert track.odometry(None, frame(1, 1.0)) is None


def test_a_late_sample_takes_its_place_in_time() -> None:
    """A datagram that arrives after later ones (UDP reorders; a replayed track starts over)
    is put where its time says, so the track between the frames is whole."""
    track = TrackMotion()
    for t in (0.0, 1.0, 3.0):
        track.add_position(t, east_m=10.0 * t, north_m=0.0, alt_m=100.0)
    track.add_position(2.0, east_m=50.0, north_m=0.0, alt_m=100.0)  # late
    got = track.odometry(frame(0, 1.0), frame(1, 2.0))
    assert got is not None
    assert got.east_m == pytest.approx(40.0)  # 10 -> 50: the late sample counts


def _track(samples: list[tuple[float, float, float, float]]) -> TrackMotion:
    track = TrackMotion()
    for t, east, alt, yaw in samples:
        track.add_position(t, east_m=east, north_m=-east, alt_m=alt)
        track.add_heading(t, yaw_deg=yaw)
    return track


@settings(max_examples=40, deadline=None)
@given(
    samples=st.lists(
        st.tuples(st.floats(0, 60), st.floats(-500, 500), st.floats(0, 300), st.floats(0, 360)),
        min_size=2,
        max_size=80,
        unique_by=lambda s: s[0],
    ),
    gaps=st.lists(st.floats(0.05, 5.0), min_size=2, max_size=40),
)
def test_forgetting_old_samples_changes_no_step(
    samples: list[tuple[float, float, float, float]], gaps: list[float]
) -> None:
    """A track that forgets what lies more than KEEP_S before each step's end gives every
    step of a flight in time order as a track that kept everything."""
    kept = _track(samples)
    times = np.cumsum(gaps)
    for i, (t0, t1) in enumerate(itertools.pairwise(times)):
        # a fresh track's first step reads every sample: nothing forgotten yet
        assert kept.odometry(frame(i, t0), frame(i + 1, t1)) == _track(samples).odometry(
            frame(i, t0), frame(i + 1, t1)
        )
        assert kept.heading_deg(frame(i + 1, t1)) == _track(samples).heading_deg(frame(i + 1, t1))


def test_a_track_forgets_what_no_step_asks_for_again() -> None:
    track = _track([(float(t), 2.0 * t, 100.0, 10.0) for t in range(100)])
    assert track.samples_held == 300  # east/north, height and heading: 100 each
    got = track.odometry(frame(0, 49.5), frame(1, 50.5))
    assert got is not None and got.east_m == pytest.approx(2.0)
    # kept: the last sample before 50.5 - KEEP_S (48) and everything after it
    assert track.samples_held == 3 * (100 - 48)
    later = track.odometry(frame(1, 50.5), frame(2, 60.0))
    assert later is not None and later.east_m == pytest.approx(19.0)
    assert track.samples_held == 3 * (100 - 57)


def test_steps_add_up_flat_across_a_gap_and_a_late_step_fills_it() -> None:
    from mafs_tools.online.motion import StepSeries

    steps = StepSeries()
    for start, end, east in [(0.0, 1.0, 1.0), (1.0, 2.0, 2.0), (3.0, 4.0, 4.0)]:
        assert steps.add_step(start, end, east, 0.0)
    assert steps.at(0.5) == (0.5, 0.0) and steps.at(2.5) == (3.0, 0.0)  # nothing in the gap
    assert steps.at(3.5) == (5.0, 0.0) and steps.at(9.0) == (7.0, 0.0)
    assert not steps.add_step(1.0, 2.0, 99.0, 0.0)  # a replay: the end is held
    assert steps.add_step(2.0, 3.0, 10.0, -1.0)  # late: fills the gap
    assert steps.at(2.5) == (8.0, -0.5) and steps.at(3.5) == (15.0, -1.0)
    steps.forget_before(3.5)
    assert steps.times == [3.0, 4.0] and steps.at(3.5) == (15.0, -1.0)
    assert not steps.add_step(0.5, 1.5, 5.0, 5.0)  # before what was forgotten: a replay
    assert steps.spans(0.0, 4.0) and not steps.spans(-1.0, 4.0)


@settings(max_examples=60, deadline=None)
@given(
    intervals=st.lists(
        st.tuples(st.floats(0.01, 2.0), st.floats(0.0, 1.5), st.floats(-50, 50)),
        min_size=1,
        max_size=40,
    ),
    order=st.randoms(use_true_random=False),
    asks=st.lists(st.floats(0.0, 100.0), min_size=2, max_size=30),
)
def test_steps_in_any_order_and_forgotten_give_the_same_changes(
    intervals: list[tuple[float, float, float]], order: random.Random, asks: list[float]
) -> None:
    """Intervals that arrive in any order sum as in time order; forgetting what lies more
    than KEEP_S before each ask changes no difference between two asks in time order."""
    from mafs_tools.online.motion import KEEP_S, StepSeries

    spans, t = [], 0.0
    for duration, gap, change in intervals:
        spans.append((t + gap, t + gap + duration, change))
        t += gap + duration

    def truth(time_s: float) -> float:
        return math.fsum(c * min(max((time_s - a) / (b - a), 0.0), 1.0) for a, b, c in spans)

    shuffled = StepSeries()
    for a, b, c in order.sample(spans, len(spans)):
        assert shuffled.add_step(a, b, c)
    kept, times = StepSeries(), sorted(asks)
    for a, b, c in spans:
        kept.add_step(a, b, c)
    previous = None
    for time_s in times:
        assert shuffled.at(time_s)[0] == pytest.approx(truth(time_s), abs=1e-9)
        now = kept.at(time_s)[0]
        if previous is not None:
            want = truth(time_s) - truth(previous[0])
            assert now - previous[1] == pytest.approx(want, abs=1e-9)
        previous = (time_s, now)
        kept.forget_before(time_s - KEEP_S)
        assert kept.at(time_s)[0] == pytest.approx(now, abs=1e-9)  # what a step asks again


def test_a_step_waits_for_the_horizontal_source_not_for_any_sample() -> None:
    """A height (or heading) sample past the frame may arrive before the flow interval
    that covers it: the track's latest time is the horizontal source's, so a MAVLink step
    waits for that interval instead of being taken without it."""
    track = TrackMotion(horizontal=("flow",), height=("baro",), stepped=("flow",))
    assert track.last_time_s is None
    track.add_height(0.5, 100.0, "baro")
    assert track.last_time_s == 0.5  # no horizontal sample yet: the height's
    track.add_horizontal_step(0.0, 1.0, 0.0, 5.0, "flow")
    track.add_height(2.0, 100.0, "baro")
    assert track.last_time_s == 1.0  # the flow covers up to 1 s, whatever the height says
    track.add_horizontal_step(1.0, 2.0, 0.0, 5.0, "flow")
    assert track.last_time_s == 2.0
