"""A whole route localised: frames per second of the filter with 20,000 particles.

    python benchmarks/route_speed.py [--device cpu|cuda] [--frames 400] [--particles 20000]

A ``--frames``-frame paper-preset flight at 200 m over the Helsinki zoom-19 map (320 px
wide frames; the simulated masks are the observations), localised from a uniform
initialisation with a fixed ``--particles`` count. Reports the filter's frames/s (the
sum of the per-frame step times) and the end-to-end frames/s (reading masks included),
with and without the global search's cost function (issue 12: its share of the work),
and with the coarse-to-fine weighing (issue 24: ``filter.likelihood.coarse_keep`` at its
default; the other two weigh densely, ``coarse_keep`` 1).

Target (issue 13): >= 50 frames/s on an H100-class GPU with 20,000 particles; issue 24:
<= 20 ms per tracked frame on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import time

from _common import HELSINKI, report, work_dir

from localization.run import LocalizeResult
from mafs_tools.dataset import RouteDir


def route(frames: int) -> RouteDir:
    from mafs_tools.cli.main import main

    work = work_dir() / "z19"
    map_dir = work / "map"
    if not (map_dir / "label.png").is_file():
        assert main(["osm", str(HELSINKI), "--map", str(map_dir), "--zoom", "19", "--force"]) == 0
    out = work / f"route_{frames}"
    if not (out / "manifest.json").is_file():
        # 10 m/s, one frame a second: the length sets the frame count.
        args = ["simulate", str(map_dir), "--out", str(out), "--length", str(10 * frames)]
        args += ["--rate", "1", "--frame-width", "320", "--quiet", "--force", "--no-map-image"]
        assert main(args) == 0
    return RouteDir.open(out)


def main() -> None:
    from dataclasses import replace

    import torch

    from localization.config import AdaptiveConfig, AltitudeConfig, FilterConfig, LikelihoodConfig
    from localization.run import localize_route
    from localization.types import LocalizeOptions

    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--frames", type=int, default=400)
    parser.add_argument("--particles", type=int, default=20000)
    args = parser.parse_args()
    flight = route(args.frames)
    config = FilterConfig(
        particles=args.particles,
        adaptive=AdaptiveConfig(scheme="fixed", min_particles=args.particles),
        altitude=AltitudeConfig(range_m=(150.0, 250.0)),
        likelihood=LikelihoodConfig(coarse_keep=1.0),
    )
    c2f = replace(config, likelihood=LikelihoodConfig())
    # Warm-up (numba compilation, CUDA context) on a few frames, not timed.
    localize_route(
        flight, config, LocalizeOptions(device=args.device, max_frames=3), progress=False
    )
    # The global search's share of the work: the same route without a search cost (the
    # filter's searches then draw uniformly), alternated with the default, twice each.
    runs: dict[str, list[dict[str, float]]] = {"search": [], "no_search": [], "c2f": []}
    samples = LocalizeOptions().search_samples
    for _ in range(2):
        for name, search, settings in (
            ("no_search", 0, config),
            ("search", samples, config),
            ("c2f", samples, c2f),
        ):
            options = LocalizeOptions(device=args.device, search_samples=search)
            start = time.perf_counter()
            result = localize_route(flight, settings, options, progress=False)
            runs[name].append(_timings(result, time.perf_counter() - start))
    best = {
        name: min(found, key=lambda t: t["filter_ms_per_frame"]) for name, found in runs.items()
    }
    fields = dict(best["search"])
    report(
        f"route_speed_{args.device.split(':')[0]}",
        {
            "device": torch.cuda.get_device_name(0) if args.device.startswith("cuda") else "CPU",
            "particles": args.particles,
            **fields,
            "without_search": best["no_search"],
            "coarse_to_fine": {
                "coarse_keep": c2f.likelihood.coarse_keep,
                "coarse_min_kept": c2f.likelihood.coarse_min_kept,
                **best["c2f"],
                "median_step_over_dense": round(
                    best["c2f"]["median_step_ms"] / fields["median_step_ms"], 3
                ),
            },
            "search_cost_ratio_mean": round(
                fields["filter_ms_per_frame"] / best["no_search"]["filter_ms_per_frame"], 3
            ),
            "search_cost_ratio_median_step": round(
                fields["median_step_ms"] / best["no_search"]["median_step_ms"], 3
            ),
            "target_gpu_frames_per_s": 50,
        },
    )


def _timings(result: LocalizeResult, wall_s: float) -> dict[str, float]:
    """Frames, frames/s, ms per frame (mean and median step, first frame) and accuracy."""
    import numpy as np

    frames = len(result.estimates)
    cumulative = np.array([e.processing_s for e in result.estimates])
    steps_ms = 1000 * np.diff(cumulative, prepend=0.0)
    filter_s = float(cumulative[-1])
    m = result.metrics
    return {
        "frames": frames,
        "filter_frames_per_s": round(frames / filter_s, 2),
        "end_to_end_frames_per_s": round(frames / wall_s, 2),
        "filter_ms_per_frame": round(1000 * filter_s / frames, 2),
        "median_step_ms": round(float(np.median(steps_ms)), 2),
        "first_step_ms": round(float(steps_ms[0]), 2),
        "rmse_m": float("nan") if m is None else round(m.rmse_m, 1),
        "median_m": float("nan") if m is None else round(m.median_m, 1),
        "recall_at_10": float("nan") if m is None else round(m.recall_at_10, 3),
        "fitting_frame": -1 if m is None else m.fitting_frame,
    }


if __name__ == "__main__":
    main()
