"""Does the fast SWA measurement agree with the dense formulation (warp the fields into a
400-px-wide view and sum over every pixel) on the same particles?

    python benchmarks/agreement.py [--particles 400] [--c2f-particles 20000] [--keep 0.15]

Half the particles are uniform over the map, half within 60 m / 25 deg / 40 m of the true
pose. Target (issue 4): Spearman rank correlation of costs >= 0.99.

Coarse to fine (issue 24, :mod:`localization.coarse`; the coarse cost: the default
``coarse_samples`` points on the 4x coarser field level): on ``--c2f-particles``
particles drawn the same way, the filter's weights (exponential likelihood, tempered to an ESS share
of 0.3) from coarse-to-fine costs at each ``--keep`` share against the weights from every
particle on every point (the full evaluation), and against the dense formulation on the
``--particles`` set. Targets: Spearman of the weights >= 0.99 over all particles and
>= 0.98 among the best 10 % (by the full evaluation's weight).
"""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

from _common import helsinki_route, report, work_dir

if TYPE_CHECKING:
    import torch

    from localization.coarse import CoarseToFine


def main() -> None:
    import numpy as np
    import torch
    from scipy.stats import spearmanr

    from localization import initial
    from localization.coarse import CoarseToFine, coarse_to_fine
    from localization.maps import SemanticMap
    from localization.measurement.dense import dense_swa_costs
    from localization.measurement.swa import FieldLevel, level_costs, swa_costs
    from localization.names import LIKELIHOOD_SCALE
    from localization.observation import Observation, observation_from_mask
    from localization.state import Particles
    from localization.types import LocalizeOptions
    from mafs_tools.dataset import RouteDir
    from mafs_tools.geo import Pose

    parser = argparse.ArgumentParser()
    parser.add_argument("--particles", type=int, default=400)
    parser.add_argument("--samples", type=int, default=1024)
    parser.add_argument("--c2f-particles", type=int, default=20000)
    parser.add_argument("--keep", default="0.1,0.15,0.2,0.3", help="comma-separated shares")
    args = parser.parse_args()
    keeps = [float(k) for k in args.keep.split(",")]
    route = RouteDir.open(helsinki_route(work_dir()))
    smap = SemanticMap.build(route.map.read_labels(), route.map.georef, 0.5)
    level = FieldLevel.of(smap)
    rng = np.random.default_rng(0)
    g = torch.Generator()
    g.manual_seed(0)

    def draw(count: int, pose: Pose, rng: np.random.Generator, g: torch.Generator) -> Particles:
        col, row = smap.georef.lonlat_to_pixel(lon=pose.lon, lat=pose.lat)
        half = count // 2
        far = initial.uniform(half, smap, (150.0, 250.0), g)
        t = lambda a: torch.tensor(a, dtype=torch.float32)  # noqa: E731
        near = Particles(
            t(col + rng.uniform(-60, 60, half) / smap.meters_per_pixel),
            t(row + rng.uniform(-60, 60, half) / smap.meters_per_pixel),
            t(pose.alt_m + rng.uniform(-40, 40, half)),
            t((pose.yaw_deg + rng.uniform(-25, 25, half)) % 360),
            torch.zeros(half),
        )
        return Particles.concat([far, near])

    many_rng = np.random.default_rng(1)  # the --particles set stays the one of issue 4
    many_g = torch.Generator()
    many_g.manual_seed(1)
    rows = {}
    for index in range(min(3, len(route.frames))):
        mask = route.read_frame_labels(index)
        pose = route.frames.pose(index)
        half = args.particles // 2
        particles = draw(args.particles, pose, rng, g)
        obs = observation_from_mask(mask, route.camera, args.samples)
        fast = swa_costs(particles, obs, smap).numpy()
        dense = dense_swa_costs(particles, mask, route.camera, smap)
        coarse_obs = observation_from_mask(mask, route.camera, LocalizeOptions().coarse_samples)

        def c2f(
            p: Particles, keep: float, o: Observation = obs, co: Observation = coarse_obs
        ) -> CoarseToFine:
            return coarse_to_fine(
                p,
                lambda q: swa_costs(q, o, smap),
                lambda q: level_costs(q, co, level),
                lambda c: -c / LIKELIHOOD_SCALE["swa"],
                keep,
            )

        many = draw(args.c2f_particles, pose, many_rng, many_g)
        full = swa_costs(many, obs, smap)
        rows[f"frame_{index}"] = {
            "spearman_all": round(float(spearmanr(fast, dense).statistic), 4),
            "spearman_near_truth": round(float(spearmanr(fast[half:], dense[half:]).statistic), 4),
            "mean_abs_difference_px": round(float(np.mean(np.abs(fast - dense))), 3),
            "full_vs_dense_formulation": weight_agreement(
                CoarseToFine(torch.from_numpy(fast), torch.arange(len(fast)), torch.empty(0), 0),
                torch.from_numpy(dense).float(),
            ),
            "coarse_points": len(coarse_obs),
            "coarse_factor": level.factor,
            "coarse_to_fine": {
                f"keep_{keep:g}": {
                    **weight_agreement(c2f(many, keep), full),
                    "vs_dense_formulation": weight_agreement(
                        c2f(particles, keep), torch.from_numpy(dense).float()
                    ),
                }
                for keep in keeps
            },
        }
    report(
        "agreement",
        {
            "particles": args.particles,
            "c2f_particles": args.c2f_particles,
            "sample_points": args.samples,
            "frames": rows,
            "target_spearman": 0.99,
            "target_c2f_weights_spearman": {"all": 0.99, "best_10_percent": 0.98},
        },
    )


def weights(costs: torch.Tensor) -> torch.Tensor:
    """(N,) normalised weights the filter gives equally weighted particles of ``costs``:
    the SWA exponential likelihood, tempered to keep an ESS share of 0.3."""
    import torch

    from localization.likelihood import temper
    from localization.names import LIKELIHOOD_SCALE

    log_lik = -costs.double() / LIKELIHOOD_SCALE["swa"]
    prior = torch.full_like(log_lik, -math.log(len(costs)))
    beta = temper(prior, log_lik, 0.3)
    return torch.softmax(beta * log_lik, dim=0)


def weight_agreement(scored: CoarseToFine, reference: torch.Tensor) -> dict[str, float]:
    """Spearman of the weights from coarse-to-fine costs against those from the
    ``reference`` costs, over all particles and over the best 10 % of the reference; the
    share of those best 10 % that were kept, and the weight mass the dropped particles
    hold."""
    import numpy as np
    from scipy.stats import spearmanr

    ours = weights(scored.costs).numpy()
    theirs = weights(reference).numpy()
    best = np.argsort(-theirs, kind="stable")[: max(2, len(theirs) // 10)]
    dropped = np.ones(len(ours), dtype=bool)
    dropped[scored.kept.numpy()] = False
    return {
        "spearman_all": round(float(spearmanr(ours, theirs).statistic), 4),
        "spearman_best_10_percent": round(float(spearmanr(ours[best], theirs[best]).statistic), 4),
        "best_10_percent_kept": round(float(np.mean(~dropped[best])), 4),
        "dropped_weight_share": float(f"{ours[dropped].sum():.3g}"),
    }


if __name__ == "__main__":
    main()
