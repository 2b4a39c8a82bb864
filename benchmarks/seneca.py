"""Real imagery: the Seneca photo survey localised on its own orthomosaic, every RGB method.

    python benchmarks/seneca.py ../shared/data/real/seneca [--particles 3000] \
        [--methods ncc,mi,hist,orb] [--inits prior,uniform] [--seeds 0,1,2]

The route is built as a user would: ``mafs extract PHOTOS --ground-alt 220.6`` (the data
set's estimate of the ground's altitude), the map with ``mafs tiles --from-geotiff`` (no
``label.png``: 54 % of it is nodata), then ``mafs localize --method M`` with ``--init prior``
(the first photo's EXIF position, height and GPS course) or ``--init uniform`` (a global
start), ``--altitude-range 40-90``. The odometry is the photos' GPS deltas, as for every
route without odometry columns.

Scored against the registered positions of the data set's ``telemetry.csv`` (where the
image centre lies on the map; ``visual_ok`` photos only, 37 of 83), not against the GPS that
``mafs localize``'s own metrics use; the GPS itself is scored the same way for reference.
Writes ``benchmarks/results/seneca.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import time
from pathlib import Path

from _common import report, run_mafs, work_dir

GROUND_ALT_M = 220.6
"""The data set's README: EXIF GPS altitude minus this is the height above the fields."""


def build_route(seneca: Path, work: Path) -> Path:
    """The route directory (photos extracted, map imported), cached in ``work``."""
    root = work / "seneca"
    if not (root / "map" / "map.json").is_file():
        tif = seneca / "map" / "seneca_odm_mosaic_georef.tif"
        run_mafs(["tiles", "--from-geotiff", str(tif), "--out", str(work / "seneca-map")])
        run_mafs(["extract", str(seneca / "images"), "--ground-alt", str(GROUND_ALT_M),
                  "--map", str(work / "seneca-map"), "--out", str(root), "--quiet", "--force"])  # fmt: skip
    return root


def registered_truth(seneca: Path) -> dict[str, tuple[float, float]]:
    """frame -> (lat, lon) of the registered image centre, for the trusted registrations."""
    with (seneca / "telemetry.csv").open(encoding="utf-8") as handle:
        return {
            r["frame"]: (float(r["lat_visual"]), float(r["lon_visual"]))
            for r in csv.DictReader(handle)
            if r["visual_ok"] == "1"
        }


def score(track: dict[str, tuple[float, float]], truth: dict[str, tuple[float, float]]) -> dict:
    """Median, RMSE and Recall@10 of ``track`` against ``truth`` (metres, %)."""
    import numpy as np

    from localization.scored import horizontal_errors_m

    names = [n for n in truth if n in track]
    est = np.array([track[n] for n in names])
    ref = np.array([truth[n] for n in names])
    errors = horizontal_errors_m(
        lat=est[:, 0], lon=est[:, 1], true_lat=ref[:, 0], true_lon=ref[:, 1]
    )
    return {
        "frames": len(names),
        "median_m": round(float(np.median(errors)), 1),
        "rmse_m": round(float(np.sqrt(np.mean(errors**2))), 1),
        "recall10_pct": round(float(np.mean(errors <= 10.0)) * 100, 1),
    }


def read_track(path: Path) -> dict[str, tuple[float, float]]:
    with path.open(encoding="utf-8") as handle:
        return {r["frame"]: (float(r["lat"]), float(r["lon"])) for r in csv.DictReader(handle)}


def localize(route: Path, out: Path, method: str, init: str, seed: int, particles: int) -> float:
    """Run ``mafs localize``; returns the wall seconds."""
    with (route / "route" / "telemetry.csv").open(encoding="utf-8") as handle:
        row = next(csv.DictReader(handle))
    prior = ["--prior", f"{row['lat']},{row['lon']},{row['alt_m']},{row['yaw_deg']}"]
    args = ["localize", str(route), "--method", method, "--init", init, "--seed", str(seed),
            "--particles", str(particles), "--altitude-range", "40-90", "--out", str(out),
            "--quiet", "--device", "cpu"]  # fmt: skip
    start = time.perf_counter()
    run_mafs(args + (prior if init == "prior" else []))
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seneca", type=Path, help="the shared data/real/seneca folder")
    parser.add_argument("--particles", type=int, default=3000)
    parser.add_argument("--methods", default="ncc,mi,hist,orb")
    parser.add_argument("--inits", default="prior,uniform")
    parser.add_argument("--seeds", default="0")
    args = parser.parse_args()
    work = work_dir()
    route = build_route(args.seneca, work)
    truth = registered_truth(args.seneca)
    rows = [{"method": "GPS (EXIF)", "init": "-", "seed": "-",
             **score(read_track(route / "route" / "telemetry.csv"), truth)}]  # fmt: skip
    for method in args.methods.split(","):
        for init in args.inits.split(","):
            for seed in (int(s) for s in args.seeds.split(",")):
                out = work / "seneca-runs" / f"{method}-{init}-{seed}"
                seconds = localize(route, out, method, init, seed, args.particles)
                track = read_track(out / "trajectory.csv")
                rows.append({"method": method, "init": init, "seed": seed,
                             **score(track, truth), "seconds": round(seconds, 1)})  # fmt: skip
                print(rows[-1], flush=True)
    print("\n| method | init | seed | median (m) | RMSE (m) | Recall@10 | s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['method']} | {r['init']} | {r['seed']} | {r['median_m']} | {r['rmse_m']} | "
              f"{r['recall10_pct']} % | {r.get('seconds', '-')} |")  # fmt: skip
    medians = {
        (r["method"], r["init"]): statistics.median(
            x["median_m"] for x in rows if (x["method"], x["init"]) == (r["method"], r["init"])
        )
        for r in rows[1:]
    }
    summary = {f"{method} {init}": value for (method, init), value in medians.items()}
    report(
        "seneca",
        {"particles": args.particles, "truth": "registered positions (visual_ok)",
         "runs": rows, "median_of_seed_medians_m": summary},
    )  # fmt: skip


if __name__ == "__main__":
    main()
