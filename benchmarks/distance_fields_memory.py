"""Memory and build time of the distance fields, and localising on big maps.

    python benchmarks/distance_fields_memory.py                 # the 2 km zoom-19 map
    python benchmarks/distance_fields_memory.py --big 2 5 10    # squares at 0.5 m/px

Default: the Helsinki zoom-19 map tiled (mirrored) to 7,600 x 7,600 px, with the
georeference of a 2 km square at 30.3 N (MAFS, Hangzhou: 0.258 m/px), fields in RAM.
Target (issue 4): <= 100 MB resident (the reference code keeps ~4 GB of padded float maps).

``--big KM...``: for each size, in its own process, a KM x KM label map at 0.5 m/px (the
working grid itself; the Helsinki working grid mirrored to size) gets its fields built
tile by tile into a memory-mapped file; then ``--steps`` filter steps of 20,000 particles
run on it, first spread uniformly over the whole map (global search: every step reads
the whole file), then from a prior (the converged case). Peak memory is the process's
high-water mark (``VmHWM``: anonymous plus file pages resident) and, separately, its
anonymous peak, sampled every 20 ms (file pages are clean and the kernel drops them
under pressure; anonymous memory is what must fit). Target (issue 13): the 10 km map
localises within 2 GB of RAM.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

from _common import helsinki_route, report, work_dir


def status_mb(key: str) -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith(f"{key}:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def rss_mb() -> float:
    return status_mb("VmRSS")


class AnonPeak:
    """Samples ``RssAnon`` every 20 ms in a thread; ``peak`` in MB."""

    def __init__(self) -> None:
        self.peak = status_mb("RssAnon")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            self.peak = max(self.peak, status_mb("RssAnon"))

    def stop(self) -> float:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, status_mb("RssAnon"))
        return self.peak


def zoom19_square() -> None:
    import numpy as np

    from localization.maps import SemanticMap
    from mafs_tools.dataset import RouteDir
    from mafs_tools.geo import Bounds, MapGeoref, Tile, tile_bounds, tile_of

    route = RouteDir.open(helsinki_route(work_dir()))
    source = route.map.read_labels()
    size = 7600
    reps = (size // source.shape[0] + 1, size // source.shape[1] + 2)
    tiled = np.tile(np.concatenate([source, source[:, ::-1]], axis=1), (reps[0], reps[1] // 2 + 1))
    labels = np.ascontiguousarray(tiled[:size, :size])
    del tiled, source
    nw = tile_of(120.33, 30.32, 19)
    se = Tile(nw.x + size // 256 - 1, nw.y + size // 256 - 1, 19)
    b0, b1 = tile_bounds(nw), tile_bounds(se)
    georef = MapGeoref(size, size, Bounds(b0.west, b1.south, b1.east, b0.north), zoom=19)
    before_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    before = rss_mb()
    start = time.perf_counter()
    smap = SemanticMap.build(labels, georef, resolution_m=0.5)
    seconds = time.perf_counter() - start
    del labels
    after = rss_mb()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    report(
        "distance_fields_memory",
        {
            "map_px": f"{georef.width}x{georef.height}",
            "map_meters_per_pixel": round(georef.meters_per_pixel, 4),
            "working_grid": f"{smap.georef.width}x{smap.georef.height} at {smap.meters_per_pixel:.3f} m/px",
            "classes": int(smap.fields.shape[0]),
            "fields_and_labels_mb": round(smap.nbytes / 2**20, 1),
            "rss_growth_after_build_mb": round(after - before, 1),
            "peak_rss_during_build_mb": round(max(peak - before_peak, 0.0), 1),
            "build_seconds": round(seconds, 2),
            "target_resident_mb": 100,
        },
    )


def square_georef(km: float, meters_per_pixel: float = 0.5):  # type: ignore[no-untyped-def]
    """A km x km grid at ``meters_per_pixel`` centred on Helsinki (Web Mercator bounds)."""
    import math

    from mafs_tools.geo import Bounds, MapGeoref

    size = round(km * 1000 / meters_per_pixel)
    lat0, lon0 = 60.17, 24.94
    # Ground metres per degree at lat0 (spherical); the georeference measures its own m/px.
    dlat = km * 1000 / 111_320.0
    dlon = dlat / math.cos(math.radians(lat0))
    return MapGeoref(size, size, Bounds(lon0, lat0, lon0 + dlon, lat0 + dlat))


def big_labels_path(km: float) -> Path:
    return work_dir() / "bigmap" / f"labels_{km:g}km.npy"


def write_big_labels(km: float) -> None:
    """The Helsinki working grid (0.45 m/px), mirrored to a km x km square at 0.5 m/px."""
    import numpy as np

    from localization.maps import SemanticMap
    from mafs_tools.dataset import RouteDir

    path = big_labels_path(km)
    if path.is_file():
        return
    route = RouteDir.open(helsinki_route(work_dir()))
    source = SemanticMap.build(route.map.read_labels(), route.map.georef, 0.5).labels
    block = np.block([[source, source[:, ::-1]], [source[::-1], source[::-1, ::-1]]])
    size = square_georef(km).width
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial")
    labels = np.lib.format.open_memmap(partial, mode="w+", dtype=np.uint8, shape=(size, size))
    for top in range(0, size, block.shape[0]):
        for left in range(0, size, block.shape[1]):
            part = labels[top : top + block.shape[0], left : left + block.shape[1]]
            part[...] = block[: part.shape[0], : part.shape[1]]
    labels.flush()
    del labels
    partial.replace(path)


def big_square(km: float, steps: int, particles: int) -> dict[str, object]:
    """Build and localise on one km x km square (run in a fresh process)."""
    import numpy as np
    import torch

    from localization import init
    from localization.filter import FilterConfig, ParticleFilter
    from localization.maps import SemanticMap
    from localization.models.measurement.swa import swa_costs
    from localization.models.motion import Odometry
    from localization.observation import observation_from_mask
    from mafs_tools.dataset import RouteDir

    route = RouteDir.open(helsinki_route(work_dir()))
    obs = observation_from_mask(route.read_frame_labels(0), route.camera, 1024)
    georef = square_georef(km)
    labels = np.load(big_labels_path(km))  # in RAM, as a decoded label.png would be
    baseline_anon = status_mb("RssAnon")
    before_rss = rss_mb()
    out = work_dir() / "bigmap"
    fields_path = out / f"fields_{km:g}km.npy"
    anon = AnonPeak()
    start = time.perf_counter()
    smap = SemanticMap.build(labels, georef, resolution_m=0.5, fields_path=fields_path)
    build_s = time.perf_counter() - start
    del labels
    build = {
        "build_seconds": round(build_s, 1),
        "peak_rss_mb_build": round(status_mb("VmHWM"), 0),
        "peak_anon_mb_build": round(anon.stop(), 0),
        "anon_mb_before_build_incl_input_labels": round(baseline_anon, 0),
        "rss_mb_before_build": round(before_rss, 0),
    }
    results: dict[str, object] = {
        "working_grid": f"{smap.georef.width}x{smap.georef.height} at {smap.meters_per_pixel:.3f} m/px",
        "fields_file_mb": round(fields_path.stat().st_size / 2**20, 0),
        **build,
    }
    g = torch.Generator()
    g.manual_seed(0)
    for phase in ("global", "prior"):
        anon = AnonPeak()
        config = FilterConfig(particles=particles, adaptive="fixed", explore_share=0.0)
        pf = ParticleFilter(config, smap, seed=0)
        if phase == "global":
            pf.particles = init.uniform(particles, smap, (150.0, 250.0), g)
        else:
            centre = smap.georef.width / 2
            pf.particles = init.prior(
                particles,
                smap,
                (150.0, 250.0),
                g,
                pose=init.PriorPose(col=centre, row=centre, alt=200.0, yaw=0.0),
            )
        times = []
        pf.step(Odometry(10.0, 0.0, 0.0, 0.0), lambda p: swa_costs(p, obs, smap))  # warm-up
        for _ in range(steps):
            begin = time.perf_counter()
            pf.step(Odometry(10.0, 0.0, 0.0, 0.0), lambda p: swa_costs(p, obs, smap))
            times.append(time.perf_counter() - begin)
        results[f"{phase}_step_ms_median"] = round(1000 * float(np.median(times)), 0)
        results[f"{phase}_peak_anon_mb"] = round(anon.stop(), 0)
        results[f"{phase}_rss_file_mb_after"] = round(status_mb("RssFile"), 0)
    fields_path.unlink()
    fields_path.with_name(f"{fields_path.stem}.labels.npy").unlink()
    results["peak_rss_mb_whole_run"] = round(status_mb("VmHWM"), 0)
    return results


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--big", type=float, nargs="*", help="square sizes in km (0.5 m/px)")
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--particles", type=int, default=20000)
    parser.add_argument("--one", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(big_square(args.one, args.steps, args.particles)))
        return
    if not args.big:
        zoom19_square()
        return
    rows = {}
    for km in args.big:
        write_big_labels(km)
        command = [sys.executable, __file__, "--one", str(km), "--steps", str(args.steps)]
        command += ["--particles", str(args.particles)]
        done = subprocess.run(command, check=True, capture_output=True, text=True)
        rows[f"{km:g}km"] = json.loads(done.stdout.strip().splitlines()[-1])
        print(km, rows[f"{km:g}km"], flush=True)
    report(
        "big_maps",
        {
            "particles": args.particles,
            "steps_per_phase": args.steps,
            "squares": rows,
            "target_10km_ram_gb": 2,
        },
    )


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    main()
