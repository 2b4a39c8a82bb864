"""``make demo`` at toy size: the same script, every stage's output checked."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from pathlib import Path

import gpxpy
import numpy as np

REPO = Path(__file__).resolve().parents[2]


class Cells(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.cells: list[tuple[dict[str, str], str]] = []
        self._cell: dict[str, str] | None = None
        self._text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "td":
            self._cell, self._text = {k: v or "" for k, v in attrs}, []

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._text.append(data)

    def handle_endtag(self, tag: str) -> None:
        if tag == "td" and self._cell is not None:
            self.cells.append((self._cell, "".join(self._text).strip()))
            self._cell = None


def test_demo_runs_the_whole_pipeline_at_toy_size(tmp_path: Path) -> None:
    wrapper = tmp_path / "bin" / "mafs"
    wrapper.parent.mkdir()
    wrapper.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m mafs_tools.cli.main "$@"\n')
    wrapper.chmod(0o755)
    out = tmp_path / "demo"
    env = {**os.environ, "MAFS": str(wrapper), "DEMO_SCALE": "toy", "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        ["bash", str(REPO / "scripts" / "demo.sh"), str(out)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    # 1-3: map with its RGB image, the video + SRT, the extracted route.
    assert (out / "helsinki" / "map" / "img.png").is_file()
    assert (out / "helsinki" / "test-flight" / "video" / "flight.srt").is_file()
    extract = json.loads((out / "helsinki" / "200m" / "route" / "extract.json").read_text())
    assert extract
    # 4: EISeg files, converted into a training set by name.
    labels = (out / "annotated" / "label" / "labels.txt").read_text().splitlines()
    assert labels[1] == "2 building 255 0 0 "
    stats = json.loads((out / "dataset" / "stats.json").read_text())
    assert stats["images"] == len(list((out / "annotated").glob("*.jpg"))) > 0
    assert stats["ignored_pixels"] == 0 and "building" in stats["pixels"]
    # 5: a trained, exported model; 6: check passed (the script is set -e).
    log = (out / "segformer" / "log.csv").read_text().splitlines()
    assert log[0].startswith("epoch,") and len(log) == 3  # the CPU recipe: 1 stage, 2 epochs
    assert (out / "segformer" / "best.onnx").stat().st_size > 1_000_000
    assert "OK: 3 route directories" in done.stdout
    # 7: every run wrote its GIS files; the route-mask run converged near the truth.
    for run in ("swa-model", "swa-masks", "ncc"):
        metrics = json.loads((out / run / "metrics.json").read_text())
        assert metrics["frames"] > 5
        gpx = gpxpy.parse((out / run / "trajectory.gpx").read_text())
        assert len(gpx.tracks[0].segments[0].points) == metrics["frames"]
        ET.parse(out / run / "trajectory.kml")
    masks = json.loads((out / "swa-masks" / "metrics.json").read_text())
    assert masks["fitting_frame"] >= 0 and masks["median_m"] < 15, masks
    model = json.loads((out / "swa-model" / "metrics.json").read_text())
    assert model["model"].endswith("best.onnx")
    assert len(list((out / "swa-model" / "masks").glob("*.png"))) == 4
    # 8: the report shows each run's metrics.json, and the model's confusion matrix.
    page = Cells()
    html_text = (out / "report.html").read_text(encoding="utf-8")
    page.feed(html_text)
    assert "the exported model's validation" in html_text
    runs = [
        json.loads((out / r / "metrics.json").read_text())
        for r in ("swa-model", "swa-masks", "ncc")
    ]
    shown = [(a, t) for a, t in page.cells if "data-run" in a]
    assert len(shown) >= 3 * 8
    for attrs, text in shown:
        value = runs[int(attrs["data-run"])][attrs["data-key"]]
        if text == "-":
            assert value is None or np.isnan(value)
            continue
        scale = 100 if attrs["data-key"] == "recall_at_10" else 1
        assert abs(float(text) - scale * value) <= 0.006
