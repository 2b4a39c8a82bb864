"""The first frame's cost: the global start's structured search at 20,000 particles on a
2 km x 2 km map (issue 22: target <= 1 s on 2 cores), with and without the compass prior.

    python benchmarks/search_cost.py [--size-m 2000] [--zoom 18] [--particles 20000]
        [--repeats 5] [--frames 3]

The map is the generated suburb of ``mafs bench repetitive`` (look-alike blocks: the case
the search is for), square ``--size-m`` metres at XYZ ``--zoom``; over it a paper-preset
flight at 200 m of ``--frames`` + 1 frames (``mafs simulate``, 320 px frames, compass
column included). Each repeat localises it from a global start (altitude window 150-250 m,
``--particles`` fixed) three ways, alternated: the structured search with the compass prior
(the default for a route with a compass), without it (``yaw_prior_deg`` None: every yaw),
and the uniform start of the search cost alone (``search_samples`` 0: no structured
search), and reports per way the median over repeats of the first step's wall time (its
``processing_s``: the search, the start's weighing and one filter step; the map's coarse
fields are built on that first use and counted), of the tracked steps after it, and the
first frame's estimate error. Wall time on an otherwise idle machine: quote it only from
such a run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from _common import report, work_dir

from mafs_tools.dataset import RouteDir


def flight(size_m: float, zoom: int, frames: int) -> RouteDir:
    """The suburb map and a flight over it, made once in the work folder."""
    from mafs_tools.cli.main import main
    from mafs_tools.dataset import MapInfo, write_map_dir
    from mafs_tools.dataset.layout import MapLayout
    from mafs_tools.simulate.town import TownLayout, generate_town, town_georef

    work = work_dir() / f"search_cost_{size_m:g}m_z{zoom}"
    map_dir = work / "map"
    if not MapLayout(map_dir).map_json.is_file():
        layout = TownLayout(size_m=size_m)
        georef = town_georef(size_m, zoom)
        labels = generate_town(georef, layout, np.random.default_rng(0))
        info = MapInfo(georef, extra={"label_source": "generated town (benchmarks)"})
        write_map_dir(map_dir, info, labels=labels)
    out = work / f"route_{frames}"
    if not (out / "manifest.json").is_file():
        args = ["simulate", str(map_dir), "--out", str(out), "--length", str(10 * frames)]
        args += ["--rate", "1", "--frame-width", "320", "--preset", "paper"]
        args += ["--quiet", "--force", "--no-map-image"]
        if main(args) != 0:
            raise SystemExit(f"mafs simulate failed for {out}")
    return RouteDir.open(out)


def main() -> None:
    from localization.config import AdaptiveConfig, AltitudeConfig, FilterConfig
    from localization.run import localize_route
    from localization.types import LocalizeOptions

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size-m", type=float, default=2000.0)
    parser.add_argument("--zoom", type=int, default=18)
    parser.add_argument("--particles", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--frames", type=int, default=3)
    args = parser.parse_args()
    if not 200 <= args.size_m <= 10_000 or args.repeats < 1 or args.frames < 2:
        parser.error("--size-m must be 200..10000 m, --repeats >= 1, --frames >= 2")
    route = flight(args.size_m, args.zoom, args.frames)
    config = FilterConfig(
        particles=args.particles,
        adaptive=AdaptiveConfig(scheme="fixed", min_particles=args.particles),
        altitude=AltitudeConfig(range_m=(150.0, 250.0)),
    )
    ways = {
        "search_compass": LocalizeOptions(),
        "search_every_yaw": LocalizeOptions(yaw_prior_deg=None),
        "uniform_start": LocalizeOptions(yaw_prior_deg=None, search_samples=0),
    }
    warm = LocalizeOptions(max_frames=2)  # numba compilation and caches, not timed
    localize_route(route, config, warm, progress=False)
    samples: dict[str, list[dict[str, float]]] = {name: [] for name in ways}
    for _ in range(args.repeats):
        for name, options in ways.items():
            start = time.perf_counter()
            result = localize_route(route, config, options, progress=False)
            wall_s = time.perf_counter() - start
            cumulative = np.array([e.processing_s for e in result.estimates])
            steps = np.diff(cumulative, prepend=0.0)
            if result.scored is None:
                raise SystemExit(f"{route.root}: no telemetry to score the runs against")
            samples[name].append(
                {
                    "first_step_s": float(steps[0]),
                    "tracked_step_ms": 1000 * float(np.median(steps[1:])),
                    "run_wall_s": wall_s,
                    "first_error_m": float(result.scored.error_m[0]),
                }
            )
    rows = {
        name: {key: round(statistics.median(s[key] for s in found), 3) for key in found[0]}
        for name, found in samples.items()
    }
    base = rows["uniform_start"]["first_step_s"]
    for name, row in rows.items():
        row["first_step_over_uniform"] = round(row["first_step_s"] / base, 2)
        print(f"{name:18s} " + "  ".join(f"{k} {v}" for k, v in row.items()), flush=True)
    report(
        "search_cost",
        {
            "map": f"generated suburb {args.size_m:g} m square, zoom {args.zoom}",
            "route": route.root.name,
            "particles": args.particles,
            "repeats": args.repeats,
            "target_first_step_s": 1.0,
            **rows,
        },
    )


if __name__ == "__main__":
    main()
