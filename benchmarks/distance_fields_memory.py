"""Resident memory of the distance fields of a 2 km x 2 km zoom-19 map (~7,600 x 7,600 px).

    python benchmarks/distance_fields_memory.py

The label map is the Helsinki zoom-19 map tiled (mirrored) to 7,600 x 7,600 px, with the
georeference of a 2 km square at 30.3 N (MAFS, Hangzhou: 0.258 m/px). Target (issue 4):
<= 100 MB resident (the reference code keeps ~4 GB of padded float maps).
"""

from __future__ import annotations

import resource
import time

from _common import helsinki_route, report, work_dir


def rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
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


if __name__ == "__main__":
    main()
