"""`mafs tiles` stitching: 1,000 local 256-px PNG tiles into one map, against just decoding them.

    python benchmarks/tiles_stitch.py [--cols 40 --rows 25] [--repeats 3] [--doc docs/benchmarks.md]

A 40 x 25 block of PNG tiles (10,240 x 6,400 px, the size of a 2.6 km x 1.6 km map at zoom
19) is generated once from a smooth random image. Each variant runs in its own subprocess so
that its peak resident memory (VmHWM) is its own:

* ``decode``: read and fully decode every tile (``mafs_tools.tiles.stitch.decode_tile``),
  keeping nothing: the physical floor of any stitcher.
* ``stitch``: ``stitch_to_geotiff`` from the folder into a tiled DEFLATE GeoTIFF
  (what ``mafs tiles`` does before it writes ``img.png``), cropped by half a tile on
  every side so the output is not aligned with the tiles.
* ``png``: converting that GeoTIFF to ``img.png`` (GDAL's streaming PNG driver).

Both the decoder and the stitcher run with 1 and with 4 worker threads. The median of
``--repeats`` runs is reported, with the largest peak memory.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _common import REPO, report, work_dir

SECTION = "tiles_stitch"


def make_tiles(root: Path, cols: int, rows: int) -> Path:
    import cv2
    import numpy as np

    from mafs_tools.dataset.atomic import atomic_write_image

    folder = root / f"tiles_{cols}x{rows}"
    done = folder / "complete"
    if done.is_file():
        return folder
    rng = np.random.default_rng(0)
    for j in range(rows):
        coarse = rng.integers(0, 256, (17, cols * 16 + 1, 3), dtype=np.uint8)
        strip = cv2.resize(coarse, (cols * 256, 256), interpolation=cv2.INTER_CUBIC)
        noise = rng.integers(0, 16, strip.shape, dtype=np.uint8)
        strip = np.clip(strip.astype(np.int16) + noise - 8, 0, 255).astype(np.uint8)
        for i in range(cols):
            x, y = 296_000 + i, 148_000 + j
            atomic_write_image(
                folder / "19" / str(x) / f"{y}.png", strip[:, i * 256 : (i + 1) * 256]
            )
    done.write_text("ok\n")
    return folder


def _plan(cols: int, rows: int) -> object:
    from mafs_tools.geo import MapGeoref, Tile
    from mafs_tools.tiles.stitch import MosaicPlan

    full = MapGeoref.from_tiles(
        Tile(296_000, 148_000, 19), Tile(296_000 + cols - 1, 148_000 + rows - 1, 19)
    )
    west, north = full.pixel_to_lonlat(128, 128)
    east, south = full.pixel_to_lonlat(full.width - 128, full.height - 128)
    from mafs_tools.geo import Bounds

    bounds = Bounds(
        float(west) + 1e-9, float(south) + 1e-9, float(east) - 1e-9, float(north) - 1e-9
    )
    return MosaicPlan.for_georef(MapGeoref.from_bounds_at_zoom(bounds, 19))


def run_variant(
    variant: str, folder: Path, cols: int, rows: int, workers: int, out: Path
) -> dict[str, float]:
    """Runs inside the subprocess."""
    from concurrent.futures import ThreadPoolExecutor

    from mafs_tools.tiles.geotiff import geotiff_to_png
    from mafs_tools.tiles.sources import FolderSource
    from mafs_tools.tiles.stitch import decode_tile, stitch_to_geotiff

    source = FolderSource(folder)
    plan = _plan(cols, rows)
    tiles = plan.tiles  # type: ignore[attr-defined]
    start = time.perf_counter()
    if variant == "decode":

        def load(tile: object) -> int:
            data = source.read(tile)  # type: ignore[arg-type]
            assert data is not None
            pixels = decode_tile(data)
            assert pixels is not None
            return int(pixels[0, 0, 0])

        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(load, tiles))
    elif variant == "stitch":
        result = stitch_to_geotiff(
            plan, source.read, out / "img.tif", workers=workers, progress=False
        )  # type: ignore[arg-type]
        assert not result.missing
    elif variant == "png":
        geotiff_to_png(out / "img.tif", out / "img.png")
    seconds = time.perf_counter() - start
    g = plan.georef  # type: ignore[attr-defined]
    return {"seconds": seconds, "tiles": len(tiles), "width": g.width, "height": g.height,
            "peak_rss_mb": peak_rss_mb()}  # fmt: skip


def peak_rss_mb() -> float:
    """This process's own peak resident memory (VmHWM: unlike ru_maxrss of a child, it
    does not inherit the parent's size through fork and exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM in /proc/self/status (Linux only)")


def measure(
    variant: str, folder: Path, cols: int, rows: int, workers: int, out: Path
) -> dict[str, float]:
    """Run a variant in a subprocess; its own time and peak RSS."""
    command = [sys.executable, __file__, "--child", variant, "--cols", str(cols), "--rows", str(rows),
               "--workers", str(workers), "--folder", str(folder), "--out", str(out)]  # fmt: skip
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(REPO)}
    )
    assert process.stdout is not None
    stdout = process.stdout.read()
    if process.wait() != 0:
        raise SystemExit(f"{variant} failed ({process.returncode})")
    return json.loads(stdout.decode().strip().splitlines()[-1])


def idle_rss_mb() -> float:
    """Peak RSS of a subprocess that only imports what the variants import."""
    code = "import numpy, PIL.Image, rasterio, tqdm; import mafs_tools.tiles.stitch"
    process = subprocess.Popen(
        [sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(REPO)}
    )
    _, _, usage = os.wait4(process.pid, 0)
    return usage.ru_maxrss / 1024


def write_doc(doc: Path, rows: list[dict[str, object]], meta: dict[str, object]) -> None:
    lines = [
        f"<!-- bench:{SECTION}:begin -->",
        f"### `{SECTION}`: stitching {meta['tiles']} local 256-px PNG tiles into a "
        f"{meta['width']} x {meta['height']} px map",
        "",
        f"`python benchmarks/tiles_stitch.py --repeats {meta['repeats']}` on {meta['machine']}; "
        f"median of {meta['repeats']} runs, each in its own process; peak RSS is the process's "
        "own high-water mark (VmHWM), interpreter and libraries included (rasterio/GDAL are "
        f"loaded only by stitch and png). The output image is {meta['image_mb']:.0f} MB of RGB.",
        "",
        "| variant | workers | time (s) | tiles/s | vs decoding alone | peak RSS (MB) |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['variant']} | {row['workers']} | {row['seconds']:.2f} | {row['tiles_per_s']:.0f} | "
            f"{row['vs_decode']} | {row['peak_rss_mb']:.0f} |"
        )
    lines += [
        "",
        "`decode`: read and fully decode every tile, keep nothing (the floor). `stitch`: "
        "`stitch_to_geotiff` into `img.tif` (tiled, DEFLATE). `png`: `img.tif` -> `img.png`.",
        f"<!-- bench:{SECTION}:end -->",
    ]
    block = "\n".join(lines)
    text = doc.read_text(encoding="utf-8") if doc.is_file() else ""
    begin, end = f"<!-- bench:{SECTION}:begin -->", f"<!-- bench:{SECTION}:end -->"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        text = head + block + rest.split(end, 1)[1]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    doc.write_text(text, encoding="utf-8")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cols", type=int, default=40)
    parser.add_argument("--rows", type=int, default=25)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--doc", type=Path, help="Update this Markdown file's tiles_stitch section."
    )
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--workers", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--folder", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(
            json.dumps(
                run_variant(args.child, args.folder, args.cols, args.rows, args.workers, args.out)
            )
        )
        return
    import platform

    work = work_dir() / "tiles"
    folder = make_tiles(work, args.cols, args.rows)
    out = work / "out"
    out.mkdir(parents=True, exist_ok=True)
    results: dict[tuple[str, int], list[dict[str, float]]] = {}
    order = [("decode", 1), ("stitch", 1), ("decode", 4), ("stitch", 4), ("png", 1)]
    for _ in range(args.repeats):
        for variant, workers in order:  # interleaved, so drifting load hits all alike
            results.setdefault((variant, workers), []).append(
                measure(variant, folder, args.cols, args.rows, workers, out)
            )
    rows: list[dict[str, object]] = []
    for variant, workers in order:
        runs = results[(variant, workers)]
        seconds = statistics.median(r["seconds"] for r in runs)
        floor = statistics.median(
            r["seconds"] for r in results[("decode", workers if variant != "png" else 1)]
        )
        tiles = runs[0]["tiles"]
        rows.append({
            "variant": variant, "workers": workers, "seconds": seconds,
            "tiles_per_s": tiles / seconds, "vs_decode": "1.00x" if variant == "decode" else f"{seconds / floor:.2f}x",
            "peak_rss_mb": max(r["peak_rss_mb"] for r in runs), "runs_s": [r["seconds"] for r in runs],
        })  # fmt: skip
    first = results[("stitch", 1)][0]
    meta: dict[str, object] = {
        "tiles": int(first["tiles"]),
        "width": int(first["width"]),
        "height": int(first["height"]),
        "image_mb": first["width"] * first["height"] * 3 / 2**20,
        "idle_rss_mb": idle_rss_mb(),
        "repeats": args.repeats,
        "machine": f"{platform.machine()} ({os.cpu_count()} CPUs visible, shared)",
    }
    report(SECTION, {**meta, "rows": rows})
    if args.doc:
        write_doc(args.doc, rows, meta)


if __name__ == "__main__":
    main()
