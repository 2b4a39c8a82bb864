"""A whole route localised: frames per second of the filter with 20,000 particles.

    python benchmarks/route_speed.py [--device cpu|cuda] [--frames 400] [--particles 20000]

A ``--frames``-frame paper-preset flight at 200 m over the Helsinki zoom-19 map (320 px
wide frames; the simulated masks are the observations), localised from a uniform
initialisation with a fixed ``--particles`` count. Reports the filter's frames/s (the
sum of the per-frame step times) and the end-to-end frames/s (reading masks included).

Target (issue 13): >= 50 frames/s on an H100-class GPU with 20,000 particles.
"""

from __future__ import annotations

import argparse
import time

from _common import HELSINKI, report, work_dir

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
    import torch

    from localization.filter import FilterConfig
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
        min_particles=args.particles,
        adaptive="fixed",
        altitude_range_m=(150.0, 250.0),
    )
    options = LocalizeOptions(device=args.device)
    # Warm-up (numba compilation, CUDA context) on a few frames, not timed.
    warm_up = LocalizeOptions(device=args.device, max_frames=3)
    localize_route(flight, config, warm_up, progress=False)
    start = time.perf_counter()
    result = localize_route(flight, config, options, progress=False)
    wall = time.perf_counter() - start
    frames = len(result.estimates)
    filter_s = result.estimates[-1].processing_s
    m = result.metrics
    report(
        f"route_speed_{args.device.split(':')[0]}",
        {
            "device": torch.cuda.get_device_name(0) if args.device.startswith("cuda") else "CPU",
            "frames": frames,
            "particles": args.particles,
            "filter_frames_per_s": round(frames / filter_s, 2),
            "end_to_end_frames_per_s": round(frames / wall, 2),
            "filter_ms_per_frame": round(1000 * filter_s / frames, 2),
            "rmse_m": None if m is None else round(m.rmse_m, 1),
            "median_m": None if m is None else round(m.median_m, 1),
            "recall_at_10": None if m is None else round(m.recall_at_10, 3),
            "target_gpu_frames_per_s": 50,
        },
    )


if __name__ == "__main__":
    main()
