"""Sequence matching for the first fix: on a map of identical blocks where only the
flight's own block row has a few small trees, the first frame ties between the blocks
and the sequence of views picks the true one; the lead's bookkeeping; the filter seeds
its particles at the agreed place."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from numpy.typing import NDArray

from localization.config import (
    AdaptiveConfig,
    AltitudeConfig,
    FilterConfig,
    GridConfig,
    MotionNoise,
    SearchConfig,
    SequenceConfig,
)
from localization.correlation import MapCorrelator
from localization.filter import ParticleFilter
from localization.maps import SemanticMap
from localization.measurement.swa import swa_costs
from localization.motion import Odometry
from localization.observation import Observation, frame_offsets, observation_from_mask
from localization.search import Ranked, retrace
from localization.sequence import (
    Lead,
    Tracks,
    advance,
    agreed,
    backtrack,
    follow,
    lead,
    lead_z,
    margin,
)
from localization.state import CostFunction, Measurement, Particles, YawPrior
from mafs_tools.camera import Camera
from mafs_tools.errors import ConfigError
from mafs_tools.geo import Bounds, MapGeoref

CAMERA = Camera("test", 1600, 900, 73.7)
VIEW = (160, 90)
BLOCK = 48
ALT = 45.0
STEP_M = 12.0
SETTINGS = SequenceConfig(frames=3, steady_frames=2, margin=0.02, apart_m=20.0, lead_z=0.0)
"""The synthetic suburb's views are noise-free: the margin alone decides (the lead's
statistic is tested on its own below)."""
HEADING = YawPrior(90.0, 5.0)
"""The compass heading of the flight (east), which the matching needs by default."""
FLOOR = 0.1


def _map(labels: NDArray[np.uint8]) -> SemanticMap:
    height, width = labels.shape
    georef = MapGeoref(
        width, height, Bounds(24.94, 60.17, 24.94 + width / 60_000, 60.17 + height / 120_000)
    )
    return SemanticMap.build(labels, georef, resolution_m=georef.meters_per_pixel, clip_m=30)


def _suburb() -> SemanticMap:
    """12 x 6 identical 48-px blocks (about 0.93 m/px: 45 m blocks) of a street grid with
    houses; small trees (3 x 3 px vegetation) only in block row 3 from just beyond the
    first frame's view on (``_flight``), the stretch the flight reaches after it."""
    block = np.zeros((BLOCK, BLOCK), dtype=np.uint8)
    block[:, :4] = 3  # a street (road) on the west and the north of each block
    block[:4, :] = 3
    for r, c in ((10, 10), (10, 30), (30, 10), (30, 30)):
        block[r : r + 9, c : c + 11] = 1  # houses
    labels = np.tile(block, (6, 12))
    rng = np.random.default_rng(7)
    for _ in range(14):
        r = 3 * BLOCK + int(rng.integers(4, BLOCK - 4))
        c = int(rng.integers(5 * BLOCK + 46, 10 * BLOCK))
        labels[r : r + 3, c : c + 3] = 2
    return _map(labels)


def _render(smap: SemanticMap, col: float, row: float, yaw_deg: float) -> NDArray[np.uint8]:
    width, height = VIEW
    x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    right, forward = frame_offsets(x, y, width, height, CAMERA.hfov_deg)
    yaw = math.radians(yaw_deg)
    east = (forward * math.sin(yaw) + right * math.cos(yaw)) * ALT
    north = (forward * math.cos(yaw) - right * math.sin(yaw)) * ALT
    c = np.floor(col + east / smap.meters_per_pixel).astype(int)
    r = np.floor(row - north / smap.meters_per_pixel).astype(int)
    inside = (c >= 0) & (r >= 0) & (c < smap.labels.shape[1]) & (r < smap.labels.shape[0])
    view = np.full((height, width), 255, dtype=np.uint8)
    view[inside] = smap.labels[r[inside], c[inside]]
    return view


def _flight(smap: SemanticMap, frames: int) -> list[tuple[float, float]]:
    """The true (col, row) of each frame: heading east (yaw 90) along block row 3 from
    block column 5, 12 m a frame."""
    step = STEP_M / smap.meters_per_pixel
    return [(5 * BLOCK + 24.0 + i * step, 3 * BLOCK + 24.0) for i in range(frames)]


def _cost(
    smap: SemanticMap, col: float, row: float, samples: int = 512
) -> tuple[Observation, CostFunction]:
    """The view from (``col``, ``row``) heading east: its sample points and SWA cost."""
    obs = observation_from_mask(_render(smap, col, row, 90.0), CAMERA, samples=samples)
    return obs, lambda p: swa_costs(p, obs, smap)


def _peaks(smap: SemanticMap) -> Ranked:
    """The structured search's peaks of the first frame (heading known to +-5 deg)."""
    col, row = _flight(smap, 1)[0]
    view, search_cost = _cost(smap, col, row, samples=128)
    _, cost = _cost(smap, col, row)
    correlator = MapCorrelator(smap, GridConfig(cell_m=3.0, peaks=96))
    generator = torch.Generator().manual_seed(0)
    return correlator.search(view, (search_cost, cost), (40.0, 50.0), generator, (85.0, 10.0))


def test_advance_undoes_retrace() -> None:
    poses = Particles(
        torch.tensor([100.0, 40.0]),
        torch.tensor([50.0, 70.0]),
        torch.tensor([120.0, 200.0]),
        torch.tensor([10.0, 350.0]),
        torch.zeros(2),
    )
    odometry = Odometry(forward_m=30.0, right_m=-2.0, dyaw_deg=15.0, dalt_m=3.0)
    back = advance(retrace(poses, odometry, 0.5), odometry, 0.5)
    for got, want in zip(
        (back.col, back.row, back.alt, back.yaw),
        (poses.col, poses.row, poses.alt, poses.yaw),
        strict=True,
    ):
        assert torch.allclose(got, want, atol=1e-3)
    # the step is taken in the heading before the turn (motion.predict), 0.5 m per pixel
    moved = advance(poses.take(torch.tensor([0])), Odometry(forward_m=30.0), 0.5)
    assert float(moved.col[0]) == pytest.approx(100.0 + 60.0 * math.sin(math.radians(10.0)))
    assert float(moved.row[0]) == pytest.approx(50.0 - 60.0 * math.cos(math.radians(10.0)))


def test_the_first_frame_ties_and_the_sequence_picks_the_true_block() -> None:
    smap = _suburb()
    mpp = smap.meters_per_pixel
    flight = _flight(smap, 6)
    peaks = _peaks(smap)
    col0, row0 = flight[0]
    gap0 = torch.hypot(peaks.particles.col - col0, peaks.particles.row - row0) * mpp
    true_cost = float(peaks.costs[gap0 < 3.0].min())
    lookalike = float(peaks.costs[gap0 > 30.0].min())
    # one view cannot tell: the true block fits (near zero cost) and a look-alike as well
    assert true_cost < 0.1 and lookalike <= true_cost
    tracks = Tracks.start(peaks)
    generator = torch.Generator().manual_seed(1)
    state = lead(Lead(), tracks, SETTINGS, mpp, FLOOR)
    assert not agreed(state, tracks, SETTINGS)
    for col, row in flight[1:]:
        _, cost = _cost(smap, col, row)
        tracks = follow(tracks, Odometry(forward_m=STEP_M), cost, mpp, (40.0, 50.0), generator)
        state = lead(state, tracks, SETTINGS, mpp, FLOOR)
    assert tracks.frames == 6
    assert agreed(state, tracks, SETTINGS)
    col, row = flight[-1]
    leader = tracks.poses.take(torch.tensor([state.track]))
    assert math.hypot(float(leader.col[0]) - col, float(leader.row[0]) - row) * mpp < 3.0
    assert margin(tracks, state.track, SETTINGS.apart_m / mpp, FLOOR) > 0.05


def _tracks(cols: list[float], totals: list[float], frames: int) -> Tracks:
    n = len(cols)
    poses = Particles(
        torch.tensor(cols), torch.zeros(n), torch.full((n,), 100.0), torch.zeros(n), torch.zeros(n)
    )
    # every frame the same cost: the differences do not vary (a lead is sure)
    return Tracks(poses, (torch.tensor(totals) / frames)[:, None].repeat(1, frames))


def _costs(cols: list[float], costs: list[list[float]]) -> Tracks:
    return replace(_tracks(cols, [0.0] * len(cols), 1), costs=torch.tensor(costs))


def test_a_lead_that_noisy_views_give_and_take_is_no_lead() -> None:
    settings = SequenceConfig(frames=3, steady_frames=1, margin=0.02, apart_m=30.0, lead_z=3.0)
    leader = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    steady = [1.12, 1.08, 1.11, 1.09, 1.1, 1.1]  # 10 % behind in every frame
    noisy = [1.5, 0.8, 1.4, 0.9, 1.3, 0.7]  # 10 % behind on average, ahead in three frames
    tracks = _costs([0.0, 100.0], [leader, steady])
    assert lead_z(tracks, 0, 1) > 10.0
    assert lead(Lead(), tracks, settings, 1.0, FLOOR) == Lead(0, 1)
    tracks = _costs([0.0, 100.0], [leader, noisy])
    assert margin(tracks, 0, 30.0, FLOOR) == pytest.approx(0.1)  # the margin alone agrees
    assert lead_z(tracks, 0, 1) == pytest.approx(0.1 / (0.34059 / 6**0.5), rel=1e-3)
    assert lead(Lead(), tracks, settings, 1.0, FLOOR) == Lead()
    assert lead(Lead(), tracks, replace(settings, lead_z=0.0), 1.0, FLOOR) == Lead(0, 1)


def test_the_lead_counts_frames_in_a_row_of_one_place_by_the_margin() -> None:
    settings = SequenceConfig(frames=3, steady_frames=3, margin=0.02, apart_m=30.0)
    mpp = 1.0
    # track 0 at 0 m, track 1 at 10 m (the same place), track 2 at 100 m (a rival)
    first = lead(Lead(), _tracks([0.0, 10.0, 100.0], [1.0, 1.01, 1.05], 1), settings, mpp, FLOOR)
    assert first == Lead(0, 1)  # 5 % better than the rival
    second = lead(first, _tracks([0.0, 10.0, 100.0], [2.02, 2.0, 2.1], 2), settings, mpp, FLOOR)
    assert second == Lead(1, 2)  # a track of the same place: the run goes on
    assert not agreed(second, _tracks([0.0], [2.0], 2), settings)
    third = lead(second, _tracks([0.0, 10.0, 100.0], [3.1, 3.0, 3.03], 3), settings, mpp, FLOOR)
    assert third == Lead()  # 1 % ahead only: the run is broken
    far = lead(Lead(2, 5), _tracks([0.0, 10.0, 100.0], [3.0, 3.1, 3.3], 3), settings, mpp, FLOOR)
    assert far == Lead(0, 1)  # another place took the lead: a new run
    assert agreed(Lead(0, 3), _tracks([0.0], [3.0], 3), settings)
    assert margin(_tracks([0.0, 10.0], [1.0, 2.0], 1), 0, 30.0, FLOOR) == math.inf  # no rival


def _config(sequence: SequenceConfig) -> FilterConfig:
    return FilterConfig(
        particles=2000,
        adaptive=AdaptiveConfig(min_particles=1000),
        altitude=AltitudeConfig(range_m=(40.0, 50.0)),
        motion=MotionNoise(position_m=1.0, altitude_m=0.5, yaw_deg=1.0),
        search=SearchConfig(grid=GridConfig(cell_m=3.0, peaks=96), sequence=sequence),
    ).with_likelihood_scale("swa")


def test_the_filter_seeds_its_particles_where_the_sequence_agrees() -> None:
    smap = _suburb()
    mpp = smap.meters_per_pixel
    flight = _flight(smap, 8)
    pf = ParticleFilter(_config(replace(SETTINGS, backtrack_frames=20)), smap, seed=0)
    pf.initialise()
    errors, converged = [], []
    for frame, (col, row) in enumerate(flight):
        view, search_cost = _cost(smap, col, row, samples=128)
        _, cost = _cost(smap, col, row)
        odometry = None if frame == 0 else Odometry(forward_m=STEP_M)
        result = pf.step(odometry, Measurement(cost, search_cost, view, heading=HEADING))
        e = result.estimate.mode
        errors.append(math.hypot(e.col - col, e.row - row) * mpp)
        converged.append(result.estimate.converged)
        if frame == 0:
            assert pf.sequence.tracks is not None and pf.sequence.tracks.frames == 1
    assert pf.sequence.held and pf.sequence.tracks is None  # agreed: the place is held
    # a recheck's far place one block north (no trees) is ruled out by the last frames;
    # the truth, asked about while the estimate were on that block, is not
    col, row = flight[-1]
    truth, north = (
        Particles(
            torch.tensor([col]),
            torch.tensor([r]),
            torch.tensor([ALT]),
            torch.tensor([90.0]),
            torch.zeros(1),
        )
        for r in (row, row - BLOCK)
    )
    window = (40.0, 50.0)
    assert pf.sequence.ruled_out(result.estimate, window, north).tolist() == [True]
    wrong = replace(result.estimate, mode=replace(result.estimate.mode, row=row - BLOCK))
    assert pf.sequence.ruled_out(wrong, window, truth).tolist() == [False]
    fresh = ParticleFilter(_config(SETTINGS), smap, seed=0).sequence
    assert not fresh.ruled_out(result.estimate, window, north).any()  # nothing held
    pf.sequence.settings = SETTINGS  # backtrack_frames 0, the default: nothing asked
    assert not pf.sequence.ruled_out(result.estimate, window, north).any()
    assert converged[-1] and errors[-1] < 3.0
    assert not any(
        c and e > 10.0 for c, e in zip(converged, errors, strict=True)
    )  # never a wrong fix


def test_backtrack_tells_the_true_block_from_its_look_alike_over_the_frames() -> None:
    """The true pose at the last of 6 frames and the same pose one block north (a block
    without the flight's trees), followed back through the frames: the true one fits
    every view, its look-alike is worse on average; one frame back is the frame's cost
    after a descent, never above it."""
    smap = _suburb()
    mpp = smap.meters_per_pixel
    flight = _flight(smap, 6)
    frames = [
        (_cost(smap, col, row)[1], None if i == 0 else Odometry(forward_m=STEP_M))
        for i, (col, row) in enumerate(flight)
    ]
    col, row = flight[-1]
    poses = Particles(
        torch.tensor([col, col]),
        torch.tensor([row, row - BLOCK]),  # the true pose and one block north
        torch.full((2,), ALT),
        torch.full((2,), 90.0),
        torch.zeros(2),
    )
    generator = torch.Generator().manual_seed(0)
    newest = backtrack(poses, frames[-1:], mpp, (40.0, 50.0), generator)
    assert bool((newest <= frames[-1][0](poses) + 1e-6).all())
    means = backtrack(poses, frames, mpp, (40.0, 50.0), generator)
    assert float(means[0]) < 0.05 and float(means[1]) > float(means[0]) + 0.05
    with pytest.raises(ValueError, match="at least one frame"):
        backtrack(poses, [], mpp, (40.0, 50.0), generator)


@pytest.mark.parametrize(
    ("settings", "heading", "follows"),
    [
        (SequenceConfig(enabled=False), HEADING, False),
        (SETTINGS, None, False),  # no compass heading: no matching (headed_only)
        (replace(SETTINGS, headed_only=False), None, True),
        (SETTINGS, HEADING, True),
    ],
)
def test_sequence_matching_begins_only_when_enabled_and_headed(
    settings: SequenceConfig, heading: YawPrior | None, follows: bool
) -> None:
    smap = _suburb()
    pf = ParticleFilter(_config(settings), smap, seed=0)
    pf.initialise()
    col, row = _flight(smap, 1)[0]
    view, search_cost = _cost(smap, col, row, samples=128)
    _, cost = _cost(smap, col, row)
    pf.step(None, Measurement(cost, search_cost, view, heading=heading))
    assert (pf.sequence.tracks is not None) == follows


def test_the_sequence_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="margin"):
        SequenceConfig(margin=-0.1)
    with pytest.raises(ConfigError, match="steady_frames"):
        SequenceConfig(steady_frames=0)


def _town() -> SemanticMap:
    """The suburb's street grid with houses scattered at random: every place differs."""
    rng = np.random.default_rng(3)
    labels = _suburb().labels.copy()
    for _ in range(400):
        r, c = int(rng.integers(0, labels.shape[0] - 9)), int(rng.integers(0, labels.shape[1] - 9))
        h, w = (int(v) for v in rng.integers(4, 9, 2))
        labels[r : r + h, c : c + w] = rng.choice([1, 2, 3])
    return _map(labels)


def _fly_converged(settings: SequenceConfig, frames: int) -> tuple[list[bool], ParticleFilter]:
    """The converged flag of each frame of the flight over :func:`_town`, and the filter."""
    smap = _town()
    pf = ParticleFilter(_config(settings), smap, seed=0)
    pf.initialise()
    converged = []
    for frame, (col, row) in enumerate(_flight(smap, frames)):
        view, search_cost = _cost(smap, col, row, samples=128)
        _, cost = _cost(smap, col, row)
        odometry = None if frame == 0 else Odometry(forward_m=STEP_M)
        result = pf.step(odometry, Measurement(cost, search_cost, view, heading=HEADING))
        converged.append(result.estimate.converged)
    return converged, pf


def test_after_frames_max_without_agreement_only_the_matching_declares_a_place() -> None:
    # lead_z so high that the sequence never agrees: the filter's own lock declares...
    never = replace(SETTINGS, lead_z=100.0, frames_max=40)
    alone, _ = _fly_converged(never, 6)
    assert alone[3:] == [True] * 3, alone
    # ...unless the tracks ran frames_max frames undecided: look-alikes fit as well
    undecided, pf = _fly_converged(replace(never, frames_max=1), 6)
    assert pf.sequence.undecided and not any(undecided), undecided
    pf.sequence.begin(True)  # a recovery begins the matching again
    assert not pf.sequence.undecided
