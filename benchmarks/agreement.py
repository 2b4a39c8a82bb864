"""Does the fast SWA measurement agree with the dense formulation (warp the fields into a
400-px-wide view and sum over every pixel) on the same particles?

    python benchmarks/agreement.py [--particles 400]

Half the particles are uniform over the map, half within 60 m / 25 deg / 40 m of the true
pose. Target (issue 4): Spearman rank correlation of costs >= 0.99.
"""

from __future__ import annotations

import argparse

from _common import helsinki_route, report, work_dir


def main() -> None:
    import numpy as np
    import torch
    from scipy.stats import spearmanr

    from localization import initial
    from localization.maps import SemanticMap
    from localization.measurement.dense import dense_swa_costs
    from localization.measurement.swa import swa_costs
    from localization.observation import observation_from_mask
    from localization.state import Particles
    from mafs_tools.dataset import RouteDir

    parser = argparse.ArgumentParser()
    parser.add_argument("--particles", type=int, default=400)
    parser.add_argument("--samples", type=int, default=1024)
    args = parser.parse_args()
    route = RouteDir.open(helsinki_route(work_dir()))
    smap = SemanticMap.build(route.map.read_labels(), route.map.georef, 0.5)
    rng = np.random.default_rng(0)
    g = torch.Generator()
    g.manual_seed(0)
    rows = {}
    for index in range(min(3, len(route.frames))):
        mask = route.read_frame_labels(index)
        pose = route.frames.pose(index)
        col, row = smap.georef.lonlat_to_pixel(lon=pose.lon, lat=pose.lat)
        half = args.particles // 2
        far = initial.uniform(half, smap, (150.0, 250.0), g)
        t = lambda a: torch.tensor(a, dtype=torch.float32)  # noqa: E731
        near = Particles(
            t(col + rng.uniform(-60, 60, half) / smap.meters_per_pixel),
            t(row + rng.uniform(-60, 60, half) / smap.meters_per_pixel),
            t(pose.alt_m + rng.uniform(-40, 40, half)),
            t((pose.yaw_deg + rng.uniform(-25, 25, half)) % 360),
            torch.zeros(half),
        )
        particles = Particles.concat([far, near])
        obs = observation_from_mask(mask, route.camera, args.samples)
        fast = swa_costs(particles, obs, smap).numpy()
        dense = dense_swa_costs(particles, mask, route.camera, smap)
        rows[f"frame_{index}"] = {
            "spearman_all": round(float(spearmanr(fast, dense).statistic), 4),
            "spearman_near_truth": round(float(spearmanr(fast[half:], dense[half:]).statistic), 4),
            "mean_abs_difference_px": round(float(np.mean(np.abs(fast - dense))), 3),
        }
    report(
        "agreement",
        {
            "particles": args.particles,
            "sample_points": args.samples,
            "frames": rows,
            "target_spearman": 0.99,
        },
    )


if __name__ == "__main__":
    main()
