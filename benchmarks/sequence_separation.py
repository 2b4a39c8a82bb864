"""Issue 22 item 3: does a verification cost tell the true block of the look-alike suburb
from its look-alikes, over K frames chained through the odometry?

    python benchmarks/sequence_separation.py ROUTE_DIR [ROUTE_DIR...] [--frames 40]
        [--track-samples 1024|4096|16384]

ROUTE_DIR: a simulated route of the ``repetitive`` suite (``mafs bench repetitive --work
W`` leaves them under ``W/repetitive/routes-*/seed*``). On each route the structured
search's peaks of the first frame (compass prior on, the filter's defaults) become
tracks (:mod:`localization.sequence`): each frame every track moves by the odometry and
descends under SWA at ``--track-samples`` mask points, and its costs are accumulated
under four verification costs: SWA at 1,024 (the filter's), 4,096 and 16,384 mask
points, and the share of 16,384 points that land off their own class (``agree16384``).
The ground truth only labels the tracks (within ``--true-m`` of the first frame's true
pose: the true track; beyond ``--far-m``: a look-alike); it never moves one.

Prints per K the gap of the best look-alike's mean cost over the true track's (positive:
the truth wins) and the true track's rank, then per frame the leader under SWA-1024
(T: within ``--true-m`` of the truth, F: elsewhere), its index and its margin (%) over
the best track more than ``--far-m`` from it: the statistic
:func:`localization.sequence.lead` declares on. Writes ``results/sequence_separation.json``.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import torch
from _common import report

from localization.config import GridConfig
from localization.correlation import MapCorrelator
from localization.maps import SemanticMap
from localization.measurement.swa import swa_costs
from localization.observation import Observation, observation_from_mask
from localization.odometry import odometry_sequence
from localization.run import _check_route, compass_headings, route_masks, semantic_map_for
from localization.search import Ranked
from localization.sequence import Tracks, follow, margin
from localization.state import CostFunction, Particles
from localization.types import LocalizeOptions
from mafs_tools.dataset import RouteDir

SAMPLES = (1024, 4096, 16384)
COSTS = ("swa1024", "swa4096", "swa16384", "agree16384")
KS = (1, 2, 3, 5, 10, 20, 40)
WINDOW = (100.0, 300.0)


def off_class_share(
    particles: Particles, obs: Observation, semantic_map: SemanticMap
) -> torch.Tensor:
    """(N,) weighted share of ``obs``'s points that land where the map is not their class
    (field distance > 0): 1 - the mask's agreement with the map at each pose."""
    fields = semantic_map.fields
    _, height, width = fields.shape
    scale = particles.alt / semantic_map.meters_per_pixel
    yaw = torch.deg2rad(particles.yaw)
    a, b = scale * torch.cos(yaw), scale * torch.sin(yaw)
    flat = fields.reshape(-1)
    out = []
    for start in range(0, len(particles), 256):
        s = slice(start, start + 256)
        cols = particles.col[s, None] + 1 + a[s, None] * obs.right + b[s, None] * obs.forward
        rows = particles.row[s, None] + 1 + b[s, None] * obs.right - a[s, None] * obs.forward
        cols = cols.nan_to_num(0).clamp(0, width - 1).floor().long()
        rows = rows.nan_to_num(0).clamp(0, height - 1).floor().long()
        index = obs.channel * (height * width) + rows * width + cols
        out.append((flat[index] > 0).float() @ obs.weight)
    return torch.cat(out)


@dataclass(frozen=True)
class Flight:
    """One route prepared: its map, masks' observations and truth."""

    route: RouteDir
    semantic_map: SemanticMap
    options: LocalizeOptions

    def observe(self, index: int, samples: int) -> Observation:
        camera = _check_route(self.route)
        return observation_from_mask(route_masks(self.route)(index), camera, samples)

    def cost(self, obs: Observation) -> CostFunction:
        return lambda p: swa_costs(p, obs, self.semantic_map)

    def truth(self, index: int) -> tuple[float, float]:
        """The true (col, row) of frame ``index`` on the working grid (labels only)."""
        frames = self.route.frames
        col, row = self.semantic_map.georef.lonlat_to_pixel(
            lon=float(frames.lon[index]), lat=float(frames.lat[index])
        )
        return float(col), float(row)

    def first_peaks(self, generator: torch.Generator) -> Ranked:
        view = self.observe(0, self.options.search_samples)
        full = self.observe(0, self.options.samples)
        heading = compass_headings(self.route, self.options.yaw_prior_deg)[0]
        yaws = None if heading is None else heading.yaw_range()
        costs = (self.cost(view), self.cost(full))
        correlator = MapCorrelator(self.semantic_map, GridConfig())
        return correlator.search(view, costs, WINDOW, generator, yaws)


def verification_costs(flight: Flight, index: int, poses: Particles) -> dict[str, torch.Tensor]:
    obs = {n: flight.observe(index, n) for n in SAMPLES}
    values = {f"swa{n}": flight.cost(obs[n])(poses) for n in SAMPLES}
    values["agree16384"] = off_class_share(poses, obs[16384], flight.semantic_map)
    return values


def measure_route(root: str, args: argparse.Namespace) -> dict[str, object]:
    options = LocalizeOptions()
    route = RouteDir.open(root)
    flight = Flight(route, semantic_map_for(route.map, options), options)
    mpp = flight.semantic_map.meters_per_pixel
    odometry, _ = odometry_sequence(route.frames)
    generator = torch.Generator().manual_seed(args.seed)
    started = time.process_time()
    peaks = flight.first_peaks(generator)
    search_s = time.process_time() - started
    col0, row0 = flight.truth(0)
    gap0 = torch.hypot(peaks.particles.col - col0, peaks.particles.row - row0) * mpp
    is_true, is_far = gap0 <= args.true_m, gap0 > args.far_m
    tracks = Tracks.start(peaks)
    totals = {name: torch.zeros(len(tracks.poses)) for name in COSTS}
    rows, decisions = [], []
    for index in range(min(args.frames, len(route.frames))):
        step = odometry[index]
        if index > 0 and step is not None:
            track_cost = flight.cost(flight.observe(index, args.track_samples))
            tracks = follow(tracks, step, track_cost, mpp, WINDOW, generator)
        for name, values in verification_costs(flight, index, tracks.poses).items():
            totals[name] += values
        k = index + 1
        col, row = flight.truth(index)
        mean = totals["swa1024"] / k
        leader = int(torch.argmin(mean))
        poses = tracks.poses
        leader_err = float(torch.hypot(poses.col[leader] - col, poses.row[leader] - row)) * mpp
        ranked = Tracks(poses, totals["swa1024"], k)
        lead_margin = 100 * margin(ranked, leader, args.far_m / mpp, 0.0)
        decisions.append(
            {"K": k, "leader": leader, "leader_error_m": leader_err, "margin_pct": lead_margin}
        )
        if k in KS:
            rows.append(_row(k, totals, is_true, is_far))
            cells = " ".join(
                f"{n}:{rows[-1][n]['gap_pct']:+.2f}%/r{rows[-1][n]['rank']}" for n in COSTS
            )
            print(f"{root} K={k} {cells}", flush=True)
    line = " ".join(
        f"{d['K']}:{'T' if d['leader_error_m'] <= args.true_m else 'F'}"
        f"{d['leader']:03d}{d['margin_pct']:+.1f}"
        for d in decisions
    )
    print(f"{root} leader/margin% per K: {line}", flush=True)
    true_rank = int(torch.nonzero(is_true)[0]) if bool(is_true.any()) else -1
    return {
        "route": root,
        "true_peak_rank": true_rank,
        "search_cpu_s": search_s,
        "rows": rows,
        "decisions": decisions,
    }


def _row(
    k: int, totals: dict[str, torch.Tensor], is_true: torch.Tensor, is_far: torch.Tensor
) -> dict[str, dict[str, float]]:
    """Per cost: the true track's mean over ``k`` frames, the best look-alike's, the gap
    (%) and the true track's rank among all tracks."""
    row = {}
    for name in COSTS:
        mean = totals[name] / k
        true_cost = float(mean[is_true].min()) if bool(is_true.any()) else math.nan
        far_cost = float(mean[is_far].min())
        row[name] = {
            "true": true_cost,
            "lookalike": far_cost,
            "gap_pct": 100 * (far_cost - true_cost) / true_cost,
            "rank": int((mean < true_cost).sum()),
        }
    return row


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("routes", nargs="+")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--true-m", type=float, default=10.0)
    parser.add_argument("--far-m", type=float, default=30.0)
    parser.add_argument("--track-samples", type=int, default=1024, choices=SAMPLES)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    results = [measure_route(root, args) for root in args.routes]
    report("sequence_separation", {"track_samples": args.track_samples, "routes": results})


if __name__ == "__main__":
    main()
