"""One SWA measurement update of 20,000 particles, every implementation in the same run.

    python benchmarks/swa_update.py [--particles 20000] [--device cpu|cuda] [--repeats 15]

Measured, as medians of ``--repeats`` (machines are noisy, so compare the ratios):

- ``torch``: the vectorised torch path (:func:`swa_costs_torch`, what CUDA runs);
- ``fused`` (CPU only): the numba kernel :func:`swa_costs_fused`, what CPU maps run;
- ``floor``: a plain gather-and-sum of the same number of precomputed indices (the
  memory traffic any implementation pays; on CPU a numba loop, on CUDA ``torch.take``);
- ``c2f`` (issue 24, :mod:`localization.coarse`): coarse to fine at each ``--keep`` share:
  every particle on ``coarse_samples`` points of the 4x coarser field level, the kept
  share on the full points (the level is built once per map, outside the timing);
- ``full_filter_step``: predict, weigh, estimate, resample with the default backend
  (dense, and coarse to fine at the default ``filter.likelihood.coarse_keep``);
- the paper's per-particle loop, extrapolated from ``--reference-particles``.

Targets (issue 13): <= 25 ms per update and <= 40 ms per filter step on 2 CPU cores; on an
H100-class GPU 1,000,000 particles per update in <= 20 ms. Issue 24: the coarse-to-fine
update <= 15 ms, i.e. <= 0.45x the gather floor.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numba
import numpy as np
from _common import helsinki_route, report, work_dir
from numpy.typing import NDArray


def median_ms(fn: Callable[[], object], repeats: int, sync: Callable[[], None]) -> float:
    fn()  # warm-up (and numba compilation)
    sync()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1000


def main() -> None:
    import torch

    from localization import initial
    from localization.coarse import coarse_to_fine
    from localization.config import AdaptiveConfig, FilterConfig, LikelihoodConfig
    from localization.filter import ParticleFilter
    from localization.maps import SemanticMap
    from localization.measurement.dense import reference_loop_costs
    from localization.measurement.projection import project
    from localization.measurement.swa import (
        FieldLevel,
        level_costs,
        locality_order,
        swa_costs,
        swa_costs_fused,
        swa_costs_torch,
    )
    from localization.motion import Odometry
    from localization.names import LIKELIHOOD_SCALE
    from localization.observation import observation_from_mask
    from localization.state import Measurement, Particles
    from localization.types import LocalizeOptions
    from mafs_tools.dataset import RouteDir

    parser = argparse.ArgumentParser()
    parser.add_argument("--particles", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--reference-particles", type=int, default=10)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--keep", default="0.1,0.15,0.2", help="comma-separated c2f shares")
    args = parser.parse_args()
    keeps = [float(k) for k in args.keep.split(",")]
    cuda = args.device.startswith("cuda")

    def sync() -> None:
        if cuda:
            torch.cuda.synchronize()

    route = RouteDir.open(helsinki_route(work_dir()))
    smap = SemanticMap.build(route.map.read_labels(), route.map.georef, 0.5, device=args.device)
    mask = route.read_frame_labels(0)
    obs = observation_from_mask(mask, route.camera, 1024, device=args.device)
    g = torch.Generator(device=args.device)
    g.manual_seed(0)
    particles = initial.uniform(args.particles, smap, (150.0, 250.0), g)
    points = args.particles * len(obs)

    results: dict[str, object] = {
        "device": torch.cuda.get_device_name(0)
        if cuda
        else f"CPU, {numba.get_num_threads()} threads",
        "particles": args.particles,
        "sample_points": len(obs),
        "map_fields": "x".join(str(s) for s in smap.fields.shape),
    }
    torch_ms = median_ms(lambda: swa_costs_torch(particles, obs, smap), args.repeats, sync)

    # The floor: the same gathers, indices precomputed (in the fused kernel's visiting order).
    cols, rows = project(particles, obs, smap.meters_per_pixel)
    _, height, width = smap.fields.shape
    index = (
        (rows + 1).clamp_(0, height - 1).long() * width
        + (cols + 1).clamp_(0, width - 1).long()
        + obs.channel * (height * width)
    )
    del cols, rows
    flat = smap.fields.reshape(-1)
    if cuda:
        weight = obs.weight

        def floor() -> None:
            torch.take(flat, index).to(torch.float32) @ weight

    else:
        order = torch.from_numpy(locality_order(particles.col.numpy(), particles.row.numpy()))
        index_np = np.ascontiguousarray(index[order].numpy())
        flat_np = flat.numpy()
        weight_np = obs.weight.numpy()
        out = np.empty(args.particles, dtype=np.float32)
        del index

        def floor() -> None:
            _gather_sum(flat_np, index_np, weight_np, out)

    floor_ms = median_ms(floor, args.repeats, sync)
    update_ms = torch_ms  # the dense update the default backend runs (fused on CPU, below)
    results["torch_update_ms_median"] = round(torch_ms, 2)
    results["floor_gather_ms_median"] = round(floor_ms, 2)
    results["floor_ns_per_point"] = round(floor_ms * 1e6 / points, 3)
    if not cuda:
        fused_ms = median_ms(lambda: swa_costs_fused(particles, obs, smap), args.repeats, sync)
        results["fused_update_ms_median"] = round(fused_ms, 2)
        results["fused_speedup_vs_torch"] = round(torch_ms / fused_ms, 2)
        results["fused_over_floor"] = round(fused_ms / floor_ms, 2)
        update_ms = fused_ms
    level = FieldLevel.of(smap)
    coarse_obs = observation_from_mask(
        mask, route.camera, LocalizeOptions().coarse_samples, device=args.device
    )
    coarse_ms = median_ms(lambda: level_costs(particles, coarse_obs, level), args.repeats, sync)
    results["coarse_points"] = len(coarse_obs)
    results["coarse_cost_ms_median"] = round(coarse_ms, 2)
    results["coarse_over_floor"] = round(coarse_ms / floor_ms, 3)
    for keep in keeps:
        c2f_ms = median_ms(
            lambda keep=keep: coarse_to_fine(
                particles,
                lambda p: swa_costs(p, obs, smap),
                lambda p: level_costs(p, coarse_obs, level),
                lambda c: -c / LIKELIHOOD_SCALE["swa"],
                keep,
            ),
            args.repeats,
            sync,
        )
        results[f"c2f_keep_{keep:g}_update_ms_median"] = round(c2f_ms, 2)
        results[f"c2f_keep_{keep:g}_over_floor"] = round(c2f_ms / floor_ms, 3)
        results[f"c2f_keep_{keep:g}_over_dense"] = round(c2f_ms / update_ms, 3)

    def coarse(p: Particles) -> torch.Tensor:
        return level_costs(p, coarse_obs, level)

    step_ms = {}
    default_keep = LikelihoodConfig().coarse_keep
    for name, cost, keep in (
        ("default", swa_costs, 1.0),
        ("torch", swa_costs_torch, 1.0),
        ("c2f", swa_costs, default_keep),
    ):
        config = FilterConfig(
            particles=args.particles,
            adaptive=AdaptiveConfig(scheme="fixed"),
            likelihood=LikelihoodConfig(coarse_keep=keep),
        )
        pf = ParticleFilter(config.with_likelihood_scale("swa"), smap, seed=0)
        pf.initialise()

        def full_step(cost: Callable[..., torch.Tensor] = cost, pf: ParticleFilter = pf) -> None:
            measurement = Measurement(lambda p: cost(p, obs, smap), coarse=coarse)
            pf.step(Odometry(10.0, 0.0, 0.0, 0.0), measurement)

        step_ms[name] = median_ms(full_step, max(5, args.repeats // 2), sync)
    results["full_filter_step_ms_median"] = round(step_ms["default"], 2)
    results["full_filter_step_torch_ms_median"] = round(step_ms["torch"], 2)
    results["full_filter_step_speedup"] = round(step_ms["torch"] / step_ms["default"], 2)
    results["c2f_default_keep"] = default_keep
    results["full_filter_step_c2f_ms_median"] = round(step_ms["c2f"], 2)

    if args.reference_particles > 0:
        cpu_map = smap.to("cpu")
        cpu_generator = torch.Generator()
        cpu_generator.manual_seed(1)
        sample = initial.uniform(args.reference_particles, cpu_map, (150.0, 250.0), cpu_generator)
        start = time.perf_counter()
        reference_loop_costs(sample, mask, route.camera, cpu_map)
        per_particle = (time.perf_counter() - start) * 1000 / args.reference_particles
        results["reference_ms_per_particle"] = round(per_particle, 2)
        results["speedup_vs_reference_here"] = round(per_particle * args.particles / update_ms)
    results["speedup_vs_paper_gpu_4900ms_at_20000"] = round(
        4900.0 / update_ms * args.particles / 20000, 1
    )
    results["targets"] = {
        "cpu_update_ms_20000": 25,
        "cpu_full_filter_step_ms_20000": 40,
        "gpu_update_ms_1000000": 20,
        "cpu_c2f_update_ms_20000": 15,
    }
    suffix = "" if args.particles == 20000 else f"_{args.particles}"
    report(f"swa_update_{args.device.split(':')[0]}{suffix}", results)


@numba.njit(parallel=True, cache=True, boundscheck=False, fastmath={"reassoc", "nsz"})
def _gather_sum(
    flat: NDArray[np.uint8],
    index: NDArray[np.int64],
    weight: NDArray[np.float32],
    out: NDArray[np.float32],
) -> None:
    """``out[i] = sum_j weight[j] flat[index[i, j]]``: the gather alone, indices given."""
    for i in numba.prange(index.shape[0]):
        total = np.float32(0.0)
        for j in range(index.shape[1]):
            total += weight[j] * flat[index[i, j]]
        out[i] = total


if __name__ == "__main__":
    main()
