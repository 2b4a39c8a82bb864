"""Shared set-up of the benchmark scripts: the Helsinki map and a short simulated flight."""

from __future__ import annotations

import json
import platform
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

HELSINKI = REPO / "data" / "osm" / "Helsinki.osm.pbf"


def helsinki_route(work: Path, zoom: int = 19, frames_length_m: float = 200.0) -> Path:
    """A paper-preset flight at 200 m over the Helsinki map at ``zoom`` (cached in ``work``)."""
    map_dir = work / f"z{zoom}" / "map"
    if not (map_dir / "label.png").is_file():
        run_mafs(["osm", str(HELSINKI), "--map", str(map_dir), "--zoom", str(zoom), "--force"])
    route = work / f"z{zoom}" / "route"
    if not (route / "manifest.json").is_file():
        args = ["simulate", str(map_dir), "--out", str(route), "--length", str(frames_length_m)]
        run_mafs([*args, "--rate", "0.2", "--quiet", "--force", "--no-map-image"])
    return route


def run_mafs(args: list[str]) -> None:
    """Run a ``mafs`` command in-process; a non-zero exit stops the benchmark (also under
    ``python -O``, which would skip an assert)."""
    from mafs_tools.cli.main import main

    code = main(args)
    if code != 0:
        raise SystemExit(f"mafs {' '.join(args)}: exit code {code}")


def work_dir() -> Path:
    path = Path(tempfile.gettempdir()) / "mafs-benchmarks"
    path.mkdir(exist_ok=True)
    return path


def machine() -> dict[str, str]:
    import torch

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "threads": str(torch.get_num_threads()),
        "cpu": platform.processor() or platform.machine(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none",
    }


def report(name: str, results: dict[str, object]) -> None:
    out = REPO / "benchmarks" / "results"
    out.mkdir(exist_ok=True)
    payload = {"benchmark": name, "machine": machine(), **results}
    (out / f"{name}.json").write_text(json.dumps(payload, indent=2) + "\n")
    print(json.dumps(payload, indent=2))
