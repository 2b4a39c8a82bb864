"""``mafs bench``: named suites of simulated routes x methods x seeds -> the paper's Table II.

A suite builds one semantic map from the bundled Helsinki OpenStreetMap extract, then
for every seed simulates a flight (``mafs simulate``) and localises it with every method.
Results: one row per run (``runs.csv``), and per method the mean over seeds of fitting
time, finish time, RMSE, Recall@10 and median error (``table.md``, ``table.csv``) in
the layout of the paper's Table II.
"""

from __future__ import annotations

import csv
import io
import math
import platform
import subprocess
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from localization.filter import FilterConfig
from localization.metrics import horizontal_errors_m
from localization.run import LIKELIHOOD_SCALE, LocalizeOptions, localize_route
from mafs_tools.dataset import RouteDir
from mafs_tools.dataset.atomic import atomic_write_text
from mafs_tools.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
HELSINKI = REPO / "data" / "osm" / "Helsinki.osm.pbf"


@dataclass(frozen=True)
class Suite:
    """One benchmark scenario."""

    name: str
    description: str
    zoom: int = 18
    preset: str = "paper"
    altitude: str = "200"
    length_m: float = 4000.0
    rate_hz: float = 0.2
    """0.2 Hz at 10 m/s: a frame every 50 m, as MAFS-10 (76 frames over ~4 km)."""
    frame_width: int = 480
    kidnap_frame: int | None = None
    methods: tuple[str, ...] = ("swa",)
    filter: FilterConfig = field(default_factory=FilterConfig)
    seeds: int = 20


SUITES: dict[str, Suite] = {
    "fixed200": Suite(
        "fixed200",
        "fixed altitude 200 m, 5,000 particles, global initialisation, SWA and every baseline",
        methods=("swa", "ncc", "hist", "mi", "orb"),
        filter=FilterConfig(particles=5000, altitude_range_m=(100.0, 300.0)),
    ),
    "variable": Suite(
        "variable",
        "variable altitude 150-500 m, 40,000 particles, global initialisation",
        altitude="150-500",
        filter=FilterConfig(particles=40000, min_particles=2000, altitude_range_m=(100.0, 550.0)),
    ),
    "kidnap": Suite(
        "kidnap",
        "kidnapped UAV: a 500 m jump at frame 40 that the odometry does not see",
        kidnap_frame=40,
        filter=FilterConfig(particles=5000, altitude_range_m=(100.0, 300.0)),
    ),
    "hard": Suite(
        "hard",
        "the hard preset at 200 m, 5,000 particles",
        preset="hard",
        filter=FilterConfig(particles=5000, altitude_range_m=(100.0, 300.0)),
    ),
    "smoke": Suite(
        "smoke",
        "a quick check of the machinery: zoom 17, short flights, two seeds",
        zoom=17,
        length_m=600.0,
        rate_hz=0.5,
        frame_width=240,
        methods=("swa", "ncc"),
        filter=FilterConfig(particles=1500, min_particles=500, altitude_range_m=(150.0, 250.0)),
        seeds=2,
    ),
}


@dataclass(frozen=True)
class Run:
    suite: str
    method: str
    seed: int
    frames: int
    fitting_frame: int
    fitting_time_s: float
    finish_time_s: float
    rmse_m: float
    median_m: float
    recall_at_10: float
    median_alt_error_m: float
    median_yaw_error_deg: float
    reconverge_frames: int
    """Kidnap suite: frames from the jump to the first converged estimate within 10 m
    (-1: never; 0 for other suites)."""


def prepare_map(work: Path, zoom: int) -> Path:
    """The Helsinki semantic map (with stand-in image) at ``zoom``, built once."""
    from mafs_tools.cli.main import main

    map_dir = work / f"helsinki-z{zoom}" / "map"
    if not (map_dir / "map.json").is_file() or not (map_dir / "img.png").is_file():
        code = main(
            ["osm", str(HELSINKI), "--map", str(map_dir), "--zoom", str(zoom), "--image", "--force"]
        )
        if code != 0:
            raise ConfigError(f"could not build the benchmark map in {map_dir}")
    return map_dir


def simulate(suite: Suite, map_dir: Path, out: Path, seed: int) -> RouteDir:
    from mafs_tools.cli.main import main

    if not (out / "manifest.json").is_file():
        args = [
            "simulate", str(map_dir), "--out", str(out), "--preset", suite.preset,
            "--altitude", suite.altitude, "--length", str(suite.length_m),
            "--rate", str(suite.rate_hz), "--frame-width", str(suite.frame_width),
            "--seed", str(seed), "--quiet", "--force",
        ]  # fmt: skip
        if suite.kidnap_frame is not None:
            args += ["--kidnap-frame", str(suite.kidnap_frame)]
        if main(args) != 0:
            raise ConfigError(f"simulation failed for {out}")
    return RouteDir.open(out)


def run_one(suite: Suite, route: RouteDir, method: str, seed: int, device: str = "cpu") -> Run:
    config = replace(suite.filter, exp_scale=LIKELIHOOD_SCALE[method])
    options = LocalizeOptions(method=method, seed=seed, device=device)  # type: ignore[arg-type]
    result = localize_route(route, config, options, progress=False)
    m = result.metrics
    assert m is not None  # a route with frames always scores
    reconverge = 0
    if suite.kidnap_frame is not None:
        lat = np.array([e.lat for e in result.estimates])
        lon = np.array([e.lon for e in result.estimates])
        errors = horizontal_errors_m(lat, lon, route.frames.lat, route.frames.lon)
        back = [
            i
            for i in range(suite.kidnap_frame, len(errors))
            if result.estimates[i].converged and errors[i] <= 10.0
        ]
        reconverge = back[0] - suite.kidnap_frame if back else -1
    return Run(
        suite=suite.name,
        method=method,
        seed=seed,
        frames=m.frames,
        fitting_frame=m.fitting_frame,
        fitting_time_s=m.fitting_time_s,
        finish_time_s=m.finish_time_s,
        rmse_m=m.rmse_m,
        median_m=m.median_m,
        recall_at_10=m.recall_at_10,
        median_alt_error_m=m.median_alt_error_m,
        median_yaw_error_deg=m.median_yaw_error_deg,
        reconverge_frames=reconverge,
    )


def run_suite(
    suite: Suite,
    work: Path,
    seeds: int | None = None,
    methods: tuple[str, ...] | None = None,
    progress: bool = True,
    device: str = "cpu",
) -> list[Run]:
    from tqdm import tqdm

    map_dir = prepare_map(work, suite.zoom)
    count = seeds or suite.seeds
    chosen = methods or suite.methods
    runs: list[Run] = []
    bar = tqdm(
        total=count * len(chosen), desc=f"bench {suite.name}", unit="run", disable=not progress
    )
    for seed in range(count):
        route = simulate(suite, map_dir, work / suite.name / f"seed{seed:02d}", seed)
        for method in chosen:
            runs.append(run_one(suite, route, method, seed, device))
            bar.update()
    bar.close()
    return runs


# ----------------------------------------------------------------------------- tables

ROWS = (
    ("Fitting time (s)", "fitting_time_s", 1.0),
    ("Finish time (s)", "finish_time_s", 1.0),
    ("RMSE (m)", "rmse_m", 1.0),
    ("Recall@10 (%)", "recall_at_10", 100.0),
    ("Median (m)", "median_m", 1.0),
)


def _mean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def summarise(runs: list[Run]) -> dict[str, dict[str, float]]:
    """Per method: mean over seeds of each Table II row, plus convergence statistics."""
    table: dict[str, dict[str, float]] = {}
    for method in dict.fromkeys(r.method for r in runs):
        mine = [r for r in runs if r.method == method]
        row = {key: _mean([getattr(r, key) * scale for r in mine]) for _, key, scale in ROWS}
        converged = [r.fitting_frame for r in mine if r.fitting_frame >= 0]
        row["converged_runs"] = len(converged) / len(mine)
        row["converged_within_10_frames"] = float(
            np.mean([0 <= r.fitting_frame < 10 for r in mine])
        )
        row["median_fitting_frame"] = float(np.median(converged)) if converged else float("nan")
        row["median_alt_error_m"] = float(np.median([r.median_alt_error_m for r in mine]))
        row["median_yaw_error_deg"] = float(np.median([r.median_yaw_error_deg for r in mine]))
        row["worst_rmse_m"] = float(np.max([r.rmse_m for r in mine]))
        back = [r.reconverge_frames for r in mine]
        row["reconverged_within_15_frames"] = float(np.mean([0 <= b <= 15 for b in back]))
        row["runs"] = float(len(mine))
        table[method] = row
    return table


def _fmt(value: float, digits: int = 2) -> str:
    return "-" if not math.isfinite(value) else f"{value:.{digits}f}"


def markdown_table(suite: Suite, runs: list[Run]) -> str:
    summary = summarise(runs)
    methods = list(summary)
    out = io.StringIO()
    out.write(f"### `{suite.name}`: {suite.description}\n\n")
    seeds = int(summary[methods[0]]["runs"])
    out.write(f"{seeds} seeds; means over seeds (errors after convergence).\n\n")
    out.write(
        "| | " + " | ".join(m.upper() if m != "swa" else "**SWA-PF**" for m in methods) + " |\n"
    )
    out.write("|---|" + "---|" * len(methods) + "\n")
    for label, key, _ in ROWS:
        out.write(f"| {label} | " + " | ".join(_fmt(summary[m][key]) for m in methods) + " |\n")
    extra = (
        ("Converged runs (%)", "converged_runs", 100.0),
        ("Converged within 10 frames (%)", "converged_within_10_frames", 100.0),
        ("Median fitting frame", "median_fitting_frame", 1.0),
        ("Worst-seed RMSE (m)", "worst_rmse_m", 1.0),
        ("Median altitude error (m)", "median_alt_error_m", 1.0),
        ("Median yaw error (deg)", "median_yaw_error_deg", 1.0),
    )
    for label, key, scale in extra:
        out.write(
            f"| {label} | " + " | ".join(_fmt(summary[m][key] * scale) for m in methods) + " |\n"
        )
    if suite.kidnap_frame is not None:
        out.write(
            "| Re-converged within 15 frames (%) | "
            + " | ".join(_fmt(summary[m]["reconverged_within_15_frames"] * 100) for m in methods)
            + " |\n"
        )
    return out.getvalue()


def runs_csv(runs: list[Run]) -> str:
    out = io.StringIO()
    fields = list(Run.__dataclass_fields__)
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(fields)
    for r in runs:
        writer.writerow([getattr(r, f) for f in fields])
    return out.getvalue()


def table_csv(runs: list[Run]) -> str:
    summary = summarise(runs)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    keys = list(next(iter(summary.values())))
    writer.writerow(["method", *keys])
    for method, row in summary.items():
        writer.writerow([method, *(row[k] for k in keys)])
    return out.getvalue()


def machine_line() -> str:
    import torch

    try:
        commit = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    cpu = platform.processor() or platform.machine()
    return (
        f"commit {commit}, {time.strftime('%Y-%m-%d')}, {cpu}, {torch.get_num_threads()} "
        f"torch threads, Python {platform.python_version()}, torch {torch.__version__}"
    )


def write_results(out: Path, suite: Suite, runs: list[Run]) -> str:
    """Write ``runs.csv``, ``table.csv`` and ``table.md`` under ``out``; returns the Markdown."""
    markdown = markdown_table(suite, runs) + f"\n_{machine_line()}_\n"
    atomic_write_text(out / "runs.csv", runs_csv(runs))
    atomic_write_text(out / "table.csv", table_csv(runs))
    atomic_write_text(out / "table.md", markdown)
    return markdown


def update_document(path: Path, suite: Suite, markdown: str) -> None:
    """Replace (or add) the suite's section of ``docs/benchmarks.md``."""
    begin, end = f"<!-- bench:{suite.name}:begin -->", f"<!-- bench:{suite.name}:end -->"
    text = path.read_text(encoding="utf-8") if path.is_file() else _DOC_HEADER
    block = f"{begin}\n{markdown}{end}"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = head + block + tail
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    atomic_write_text(path, text)


_DOC_HEADER = """# Benchmarks

Produced by `mafs bench SUITE --doc docs/benchmarks.md` (each section between its
markers is regenerated in place). Maps: `mafs osm --zoom 18 --image` on the bundled
Helsinki extract (0.30 m/px); flights: `mafs simulate` (4 km at 10 m/s, a frame every
50 m as in MAFS-10, 480 x 270 px frames of a Mavic 3E wide camera); errors are horizontal,
in metres, from the first converged frame on; fitting and finish times are processing
(wall-clock) seconds on this 2-core machine, as in the paper's Table II. Each suite
simulates its own routes per seed, so suites are not run on the same flights.

Reading the tables:
- *Converged* is the filter's own flag (a tight DBSCAN cluster holding most of the mass,
  stable for two frames at the place the odometry predicts): it never looks at the truth.
- The RGB baselines run against a **stand-in satellite image**: `mafs osm --image`
  renders the map with the same class palette as the simulated frames (different fine
  texture and colour balance on the flight day, but no shadows, sun angle, seasons or
  sensor differences). That is far kinder to NCC, MI and ORB than real satellite-vs-UAV
  imagery, where the paper measured them failing (RMSE 14-63 m); treat their figures
  here as an upper bound.
- The suites ran while other work shared the 2 cores, so times are pessimistic;
  `benchmarks/` measures speed on a quiet machine.
"""


def describe() -> dict[str, Any]:
    return {name: s.description for name, s in SUITES.items()}
