"""One SWA measurement update for 20,000 particles: fast (vectorised) vs the paper's
reference per-particle loop, on this machine, in the same process.

    python benchmarks/swa_update.py [--particles 20000] [--device cpu|cuda]

Target (issue 4): <= 100 ms on 2 CPU cores, >= 2,500 x the reference code here and
>= 49 x the paper's GPU figure (4.9 s for 20,000 particles).
"""

from __future__ import annotations

import argparse
import statistics
import time

from _common import helsinki_route, report, work_dir


def median_ms(fn, repeats: int) -> float:  # type: ignore[no-untyped-def]
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1000


def main() -> None:
    import torch

    from localization import init
    from localization.filter import FilterConfig, ParticleFilter
    from localization.maps import SemanticMap
    from localization.models.measurement.dense import reference_loop_costs
    from localization.models.measurement.swa import swa_costs
    from localization.models.motion import Odometry
    from localization.observation import observation_from_mask
    from mafs_tools.dataset import RouteDir

    parser = argparse.ArgumentParser()
    parser.add_argument("--particles", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--reference-particles", type=int, default=30)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    route = RouteDir.open(helsinki_route(work_dir()))
    smap = SemanticMap.build(route.map.read_labels(), route.map.georef, 0.5, device=args.device)
    mask = route.read_frame_labels(0)
    obs = observation_from_mask(mask, route.camera, 1024, device=args.device)
    g = torch.Generator(device=args.device)
    g.manual_seed(0)
    particles = init.uniform(args.particles, smap, (150.0, 250.0), g)

    def fast() -> None:
        swa_costs(particles, obs, smap)
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()

    fast_ms = median_ms(fast, args.repeats)
    pf = ParticleFilter(FilterConfig(particles=args.particles, adaptive="fixed"), smap, seed=0)
    pf.initialise()

    def full_step() -> None:
        pf.step(Odometry(10.0, 0.0, 0.0, 0.0), lambda p: swa_costs(p, obs, smap))

    step_ms = median_ms(full_step, 5)
    cpu_map = smap.to("cpu")
    cpu_generator = torch.Generator()
    cpu_generator.manual_seed(1)
    sample = init.uniform(args.reference_particles, cpu_map, (150.0, 250.0), cpu_generator)
    start = time.perf_counter()
    reference_loop_costs(sample, mask, route.camera, cpu_map)
    ref_ms_per_particle = (time.perf_counter() - start) * 1000 / args.reference_particles
    ref_total_ms = ref_ms_per_particle * args.particles
    report(
        f"swa_update_{args.device}",
        {
            "particles": args.particles,
            "sample_points": len(obs),
            "fast_update_ms_median": round(fast_ms, 1),
            "full_filter_step_ms_median": round(step_ms, 1),
            "reference_ms_per_particle": round(ref_ms_per_particle, 2),
            "reference_update_ms_extrapolated": round(ref_total_ms, 0),
            "speedup_vs_reference_here": round(ref_total_ms / fast_ms, 0),
            "speedup_vs_paper_gpu_4900ms": round(4900.0 / fast_ms, 1),
            "targets": {
                "fast_update_ms": 100,
                "speedup_vs_reference": 2500,
                "speedup_vs_paper_gpu": 49,
            },
        },
    )


if __name__ == "__main__":
    main()
