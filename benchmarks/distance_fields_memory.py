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

``--cli KM...``: the same through the command line, under a hard memory limit. For each
size a route directory is made once: the 5-frame Helsinki flight with its map replaced
by a KM x KM ``label.png`` at 0.5 m/px whose north-west corner is the Helsinki map
(resampled to 0.5 m/px, at its true place, so the flight lies on it) and the rest its
mirror images. ``mafs localize ROUTE --masks --particles 20000`` then runs three times,
each in a fresh child cgroup of this process's memory cgroup limited to
``--memory-limit`` (RAM and page cache together; v1 ``memory.limit_in_bytes`` or v2
``memory.max``): fields in RAM (the baseline), ``--fields-cache DIR`` with the folder
empty (the fields are built), and again (they are mapped). Reported per run: wall
seconds, exit code, the cgroup's peak charge, its limit-hit and OOM-kill counts, the
child's peak RSS and peak anonymous memory (sampled every 50 ms).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

from _common import REPO, helsinki_route, report, work_dir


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

    from localization import initial
    from localization.config import AdaptiveConfig, ExploreConfig, FilterConfig, SearchConfig
    from localization.filter import ParticleFilter
    from localization.maps import SemanticMap
    from localization.measurement.swa import swa_costs
    from localization.motion import Odometry
    from localization.observation import observation_from_mask
    from localization.state import Measurement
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
        config = FilterConfig(
            particles=particles,
            adaptive=AdaptiveConfig(scheme="fixed"),
            search=SearchConfig(explore=ExploreConfig(share=0.0)),
        )
        pf = ParticleFilter(config.with_likelihood_scale("swa"), smap, seed=0)
        if phase == "global":
            pf.particles = initial.uniform(particles, smap, (150.0, 250.0), g)
        else:
            centre = smap.georef.width / 2
            pf.particles = initial.prior(
                particles,
                smap,
                (150.0, 250.0),
                g,
                pose=initial.PriorPose(col=centre, row=centre, alt=200.0, yaw=0.0),
            )
        times = []
        pf.step(
            Odometry(10.0, 0.0, 0.0, 0.0), Measurement(lambda p: swa_costs(p, obs, smap))
        )  # warm-up
        for _ in range(steps):
            begin = time.perf_counter()
            pf.step(Odometry(10.0, 0.0, 0.0, 0.0), Measurement(lambda p: swa_costs(p, obs, smap)))
            times.append(time.perf_counter() - begin)
        results[f"{phase}_step_ms_median"] = round(1000 * float(np.median(times)), 0)
        results[f"{phase}_peak_anon_mb"] = round(anon.stop(), 0)
        results[f"{phase}_rss_file_mb_after"] = round(status_mb("RssFile"), 0)
    fields_path.unlink()
    fields_path.with_name(f"{fields_path.stem}.labels.npy").unlink()
    results["peak_rss_mb_whole_run"] = round(status_mb("VmHWM"), 0)
    return results


def big_route(km: float) -> Path:
    """A route directory: the Helsinki flight on a km x km map at 0.5 m/px (made once)."""
    import cv2
    import numpy as np

    from mafs_tools.dataset import MapInfo, RouteDir, write_map_dir
    from mafs_tools.geo import Bounds, MapGeoref

    root = work_dir() / "bigmap" / f"route_{km:g}km"
    if (root / "map" / "map.json").is_file():
        return root
    source = RouteDir.open(helsinki_route(work_dir()))
    size = round(km * 1000 / 0.5)
    g = source.map.georef
    west, north = (float(v) for v in g.pixel_to_lonlat(0, 0))
    big = square_georef(km)  # its extent in degrees, moved to the Helsinki corner
    b = big.bounds
    georef = MapGeoref(
        size,
        size,
        Bounds(west, north - (b.north - b.south), west + (b.east - b.west), north),
        g.crs,
    )
    east, south = (float(v) for v in g.pixel_to_lonlat(g.width, g.height))
    cols, rows = (round(float(v)) for v in georef.lonlat_to_pixel(east, south))
    block = cv2.resize(source.map.read_labels(), (cols, rows), interpolation=cv2.INTER_NEAREST)
    tile = np.block([[block, block[:, ::-1]], [block[::-1], block[::-1, ::-1]]])
    labels = np.empty((size, size), dtype=np.uint8)
    for top in range(0, size, tile.shape[0]):
        for left in range(0, size, tile.shape[1]):
            part = labels[top : top + tile.shape[0], left : left + tile.shape[1]]
            part[...] = tile[: part.shape[0], : part.shape[1]]
    partial = root.with_name(f".{root.name}.partial")
    shutil.rmtree(partial, ignore_errors=True)
    shutil.copytree(source.route_path, partial / "route")
    write_map_dir(partial / "map", MapInfo(georef), labels=labels)
    partial.replace(root)
    return root


def _memory_cgroup(limit_bytes: int) -> tuple[Path, str, tuple[str, ...]]:
    """A new child of this process's memory cgroup limited to ``limit_bytes``: (folder,
    peak file, event files: limit hits and OOM kills). Raises OSError where cgroups
    cannot be written."""
    lines = Path("/proc/self/cgroup").read_text().splitlines()
    v1 = next((ln.split(":", 2)[2] for ln in lines if ln.split(":")[1] == "memory"), None)
    if v1 is not None:
        base = Path("/sys/fs/cgroup/memory") / v1.lstrip("/")
        group = base / f"mafs-bench-{os.getpid()}"
        group.mkdir()
        (group / "memory.limit_in_bytes").write_text(str(limit_bytes))
        memsw = group / "memory.memsw.limit_in_bytes"
        if memsw.exists():
            memsw.write_text(str(limit_bytes))  # no swapping past the limit either
        events = ("memory.failcnt", "memory.memsw.failcnt", "memory.oom_control")
        return group, "memory.max_usage_in_bytes", events
    unified = next(ln.split(":", 2)[2] for ln in lines if ln.startswith("0::"))
    group = Path("/sys/fs/cgroup") / unified.lstrip("/") / f"mafs-bench-{os.getpid()}"
    group.mkdir()
    (group / "memory.max").write_text(str(limit_bytes))
    (group / "memory.swap.max").write_text("0")
    return group, "memory.peak", ("memory.events",)


class ChildPeak:
    """Samples a child's ``RssAnon`` every 50 ms; ``peak`` in MB."""

    def __init__(self, pid: int) -> None:
        self.peak = 0.0
        self._path = Path(f"/proc/{pid}/status")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            try:
                text = self._path.read_text()
            except OSError:
                return
            for line in text.splitlines():
                if line.startswith("RssAnon:"):
                    self.peak = max(self.peak, int(line.split()[1]) / 1024)

    def stop(self) -> float:
        self._stop.set()
        self._thread.join()
        return self.peak


def cli_run(
    route: Path, cache: Path | None, out: Path, limit_bytes: int, particles: int
) -> dict[str, object]:
    """One ``mafs localize`` (``--fields-cache`` unless ``cache`` is None: fields in RAM)
    in a fresh memory-limited cgroup."""
    group, peak_file, event_files = _memory_cgroup(limit_bytes)
    command = [sys.executable, "-m", "mafs_tools.cli.main", "localize", str(route), "--masks"]
    command += ["--out", str(out), "--particles", str(particles)]
    command += ["--fields-cache", str(cache)] if cache is not None else []
    command += ["--device", "cpu", "--no-plots", "--quiet", "--json"]
    env = {**os.environ, "MAFS_MAX_IMAGE_PIXELS": str(10**9), "PYTHONPATH": str(REPO)}

    def enter() -> None:
        (group / "cgroup.procs").write_text(str(os.getpid()))

    logs = out.with_name(f"{out.name}.log")
    try:
        with open(logs, "w+b") as log, open(logs.with_suffix(".json"), "w+b") as printed:
            start = time.perf_counter()
            child = subprocess.Popen(command, env=env, preexec_fn=enter, stdout=printed, stderr=log)
            sampler = ChildPeak(child.pid)
            _, status, usage = os.wait4(child.pid, 0)  # this child's own rusage
            seconds = time.perf_counter() - start
            child.returncode = os.waitstatus_to_exitcode(status)
            anon = sampler.stop()
            printed.seek(0)
            stdout = printed.read()
            log.seek(0)
            stderr = log.read()
        peak = int((group / peak_file).read_text().split()[0])
        events = {
            name: (group / name).read_text().strip().replace("\n", ", ")
            for name in event_files
            if (group / name).exists()
        }
    finally:
        group.rmdir()
    result = {
        "exit_code": child.returncode,
        "seconds": round(seconds, 1),
        "cgroup_limit_mb": limit_bytes // 2**20,
        "cgroup_peak_mb_ram_and_page_cache": round(peak / 2**20),
        "cgroup_events": events,
        "child_max_rss_mb": round(usage.ru_maxrss / 1024),
        "peak_anon_mb": round(anon),
    }
    if child.returncode == 0:
        summary = json.loads(stdout.decode().strip().splitlines()[-1])
        result |= {k: summary[k] for k in ("rmse_all_m", "finish_time_s") if k in summary}
    else:
        result["stderr_tail"] = stderr.decode()[-400:]
    return result


def cli_squares(sizes: list[float], limit: str, particles: int) -> None:
    units = {"G": 2**30, "M": 2**20}
    limit_bytes = int(float(limit[:-1]) * units[limit[-1].upper()])
    rows: dict[str, object] = {}
    for km in sizes:
        start = time.perf_counter()
        route = big_route(km)
        prepare_s = time.perf_counter() - start
        cache = work_dir() / "bigmap" / f"cache_{km:g}km"
        shutil.rmtree(cache, ignore_errors=True)
        runs = {}
        for name in ("in_ram", "cold_cache", "warm_cache"):
            out = work_dir() / "bigmap" / f"out_{km:g}km_{name}"
            shutil.rmtree(out, ignore_errors=True)
            runs[name] = cli_run(
                route, cache if name != "in_ram" else None, out, limit_bytes, particles
            )
            print(km, name, runs[name], flush=True)
        written = [
            work_dir() / "bigmap" / f"out_{km:g}km_{n}" / "trajectory.csv"
            for n in runs
            if runs[n]["exit_code"] == 0
        ]
        same = len({path.read_bytes() for path in written}) == 1
        rows[f"{km:g}km"] = {
            "map_px": f"{round(km * 2000)}^2 at 0.5 m/px",
            "cache_mb": round(sum(f.stat().st_size for f in cache.iterdir()) / 2**20),
            "route_prepared_s": round(prepare_s, 1),
            "trajectories_equal": same,
            "trajectories_compared": len(written),
            **runs,
        }
        shutil.rmtree(cache, ignore_errors=True)
    report(
        "big_maps_cli",
        {"particles": particles, "memory_limit": limit, "squares": rows},
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--big", type=float, nargs="*", help="square sizes in km (0.5 m/px)")
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--particles", type=int, default=20000)
    parser.add_argument("--one", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--cli", type=float, nargs="*", help="mafs localize on km squares")
    parser.add_argument("--memory-limit", default="2G", help="cgroup limit for --cli (2G)")
    args = parser.parse_args()
    if args.cli:
        cli_squares(args.cli, args.memory_limit, args.particles)
        return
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
