"""mafs report: one self-contained HTML page whose numbers are the runs' metrics.json."""

from __future__ import annotations

import base64
import csv
import io
import json
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from localization.report import PAPER_TABLE_II, TABLE_ROWS
from localization.snapshots import read_snapshots
from mafs_tools.cli.main import main


class Page(HTMLParser):
    """Collects the table cells (with their data- attributes) and every image source."""

    def __init__(self) -> None:
        super().__init__()
        self.cells: list[tuple[dict[str, str], str]] = []
        self.images: list[str] = []
        self.links: list[str] = []
        self.scripts = 0
        self._cell: dict[str, str] | None = None
        self._text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = {k: v or "" for k, v in attrs}
        if tag == "td":
            self._cell, self._text = values, []
        elif tag == "img":
            self.images.append(values["src"])
        elif tag in ("a", "link"):
            self.links.append(values.get("href", ""))
        elif tag == "script":
            self.scripts += 1

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._text.append(data)

    def handle_endtag(self, tag: str) -> None:
        if tag == "td" and self._cell is not None:
            self.cells.append((self._cell, "".join(self._text).strip()))
            self._cell = None


def _as_shown(key: str, value: float | int) -> float:
    return 100 * float(value) if key == "recall_at_10" else float(value)


@pytest.fixture(scope="module")
def runs(paper_route: Path, tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("report")
    common = [
        "--particles",
        "3000",
        "--altitude-range",
        "150-250",
        "--quiet",
        "--seed",
        "1",
        "--max-frames",
    ]
    swa, ncc = root / "swa", root / "ncc"
    args = ["localize", str(paper_route), "--masks", "--out", str(swa), "--save-particles"]
    assert main([*args, *common, "12", "--no-plots"]) == 0
    args = ["localize", str(paper_route), "--method", "ncc", "--out", str(ncc)]
    assert main([*args, *common, "6", "--no-plots"]) == 0
    return [swa, ncc]


def test_particle_snapshots_follow_the_trajectory(runs: list[Path]) -> None:
    snapshots = read_snapshots(runs[0] / "particles.npz")
    rows = list(csv.DictReader((runs[0] / "trajectory.csv").open()))
    assert snapshots.frame == tuple(r["frame"] for r in rows)
    assert snapshots.lat.shape == (12, 400)
    # The cloud starts map-wide and ends around the estimate.
    first, last = np.nanstd(snapshots.lat[0]), np.nanstd(snapshots.lat[-1])
    assert last < first / 5
    assert abs(np.nanmedian(snapshots.lat[-1]) - float(rows[-1]["lat"])) < 2e-4


def test_report_is_self_contained_and_shows_metrics_json(runs: list[Path], tmp_path: Path) -> None:
    train = tmp_path / "train"
    train.mkdir()
    (train / "log.csv").write_text(
        "epoch,stage,lr,train_loss,val_miou,val_pixel_accuracy,seconds\n"
        "1,decoder,0.0006,1.2,0.31,0.6,3.1\n2,decoder,0.0006,0.9,0.42,0.7,3.0\n"
        "3,all,6e-05,0.7,0.5,0.75,4.2\n"
    )
    out = tmp_path / "report.html"
    args = ["report", *map(str, runs), "--train", str(train), "--out", str(out), "--json"]
    assert main(args) == 0
    page = Page()
    page.feed(out.read_text(encoding="utf-8"))
    assert page.scripts == 0 and all(not link.startswith("http") for link in page.links)
    assert page.images and all(src.startswith("data:image/") for src in page.images)
    # map, frames, particle snapshots, GIF, error over time, training curves
    assert len(page.images) == 6
    gifs = [src for src in page.images if src.startswith("data:image/gif;base64,")]
    assert len(gifs) == 1
    animation = Image.open(io.BytesIO(base64.b64decode(gifs[0].split(",", 1)[1])))
    assert animation.n_frames == 12
    metrics = [json.loads((run / "metrics.json").read_text()) for run in runs]
    shown = [(attrs, text) for attrs, text in page.cells if "data-run" in attrs]
    assert len(shown) == len(TABLE_ROWS) * len(runs)
    for attrs, text in shown:
        value = metrics[int(attrs["data-run"])][attrs["data-key"]]
        if value is None or (isinstance(value, float) and np.isnan(value)):
            assert text == "-"
            continue
        assert float(text) == pytest.approx(_as_shown(attrs["data-key"], value), abs=0.006)
    # The paper's SWA-PF column sits beside the runs (NCC is not in Table II).
    paper = [(a, t) for a, t in page.cells if a.get("data-paper") == "SWA-PF"]
    rmse = [t for a, t in paper if a["data-key"] == "rmse_m"]
    assert rmse and all(
        float(t) == pytest.approx(PAPER_TABLE_II["SWA-PF"]["rmse_m"], abs=0.006) for t in rmse
    )
    recall = next(t for a, t in paper if a["data-key"] == "recall_at_10")
    assert float(recall) == pytest.approx(97.37, abs=0.01)


def test_report_errors_name_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "run").mkdir()
    assert main(["report", str(tmp_path / "run"), "--out", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err
    assert "metrics.json" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r.html").exists()


def test_report_reads_files_without_importing_torch(runs: list[Path], tmp_path: Path) -> None:
    """mafs report only reads files: a fresh interpreter writes the page without torch (or
    ONNX Runtime) ever being imported, so it starts fast and runs where torch is absent."""
    import subprocess
    import sys

    out = tmp_path / "r.html"
    code = (
        "import sys\n"
        "from mafs_tools.cli.main import main\n"
        f"rc = main(['report', *{[str(r) for r in runs]!r}, '--out', {str(out)!r}, '--quiet'])\n"
        "print(rc, sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'onnxruntime'}))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split("\n")[-2] == "0 []", done.stdout + done.stderr
    assert out.stat().st_size > 0


def _exported_card(train: Path, matrix: np.ndarray) -> Path:
    """The card ``mafs export train/best.pt`` writes, with a validation of ``matrix``."""
    from mafs_tools.confusion import mean_iou
    from mafs_tools.modelcard import ModelCard, Validation, write_model_card

    inter = np.diag(matrix).astype(float)
    union = matrix.sum(0) + matrix.sum(1) - inter
    iou = tuple(float(i / u) if u else None for i, u in zip(inter, union, strict=True))
    validation = Validation(float(mean_iou(matrix)), iou, tuple(map(tuple, matrix.tolist())), 7)
    return write_model_card(train / "best.onnx", ModelCard(file="best.onnx", validation=validation))


def test_the_report_draws_the_exported_models_confusion_matrix(
    runs: list[Path], tmp_path: Path
) -> None:
    from localization.report import confusion_figure
    from localization.report_inputs import read_training_log

    train = tmp_path / "train"
    train.mkdir()
    (train / "log.csv").write_text(
        "epoch,stage,lr,train_loss,val_miou,val_pixel_accuracy,seconds\n1,all,1e-3,1.2,0.31,0.6,3\n"
    )
    matrix = np.diag([900, 500, 700, 800, 30, 400, 60]).astype(np.int64)
    matrix[1, 5] = 300  # building read as roof
    matrix[4, 2] = 90  # vehicles read as road
    card = _exported_card(train, matrix)
    log = read_training_log(train / "log.csv")
    assert log.card == card and log.exported is not None
    assert log.exported.confusion_matrix == tuple(map(tuple, matrix.tolist()))
    assert log.exported.class_iou[4] == pytest.approx(30 / 120)
    picture = Image.open(io.BytesIO(confusion_figure(log)))
    assert picture.size[0] > 300 and picture.size[1] > 300
    out = tmp_path / "report.html"
    assert main(["report", *map(str, runs), "--train", str(train), "--out", str(out)]) == 0
    page = Page()
    page.feed(out.read_text(encoding="utf-8"))
    assert len(page.images) == 7  # the six of a report with training curves, + the matrix
    assert str(card) in out.read_text(encoding="utf-8")
    # the card is one of the report's inputs: writing the report onto it is refused
    assert main(["report", *map(str, runs), "--train", str(train), "--out", str(card)]) == 2


def test_a_training_run_without_an_exported_card_has_no_matrix(tmp_path: Path) -> None:
    from localization.report_inputs import read_training_log

    (tmp_path / "log.csv").write_text("epoch,train_loss,val_miou\n1,1.0,0.2\n")
    log = read_training_log(tmp_path / "log.csv")
    assert log.exported is None and log.card is None
