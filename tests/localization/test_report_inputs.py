"""What ``mafs report`` reads is validated at the edge; its --out is never an input.

Each row damages one file of a real ``mafs localize`` run (or names an input as --out)
and must be refused in one line naming the file and the problem, exit 2, every input
byte-identical and no page written.
"""

from __future__ import annotations

import csv
import json
import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from numpy.lib import format as npy_format

from mafs_tools.cli.main import main

Case = Callable[[Path, Path], tuple[list[object], list[Path], list[str]]]


@pytest.fixture(scope="module")
def base_run(shared_route: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real run on a tiny route: route masks, particle snapshots; metrics.json names the
    route by its absolute path."""
    out = tmp_path_factory.mktemp("report-inputs") / "run"
    args = ["localize", shared_route, "--masks", "--particles", "300", "--save-particles"]
    assert main([str(a) for a in [*args, "--out", out, "--no-plots", "--quiet"]]) == 0
    return out


def _copy(tmp: Path, base: Path) -> Path:
    run = tmp / "run"
    shutil.copytree(base, run)
    return run


def _edit_metrics(key: str, value: object, *named: str) -> Case:
    def case(tmp: Path, base: Path) -> tuple[list[object], list[Path], list[str]]:
        run = _copy(tmp, base)
        path = run / "metrics.json"
        metrics = json.loads(path.read_text())
        metrics[key] = value
        path.write_text(json.dumps(metrics))
        return ["report", run, "--out", tmp / "r.html"], [run], [str(path), *named]

    return case


def _metrics_bytes(data: bytes, *named: str) -> Case:
    def case(tmp: Path, base: Path) -> tuple[list[object], list[Path], list[str]]:
        run = _copy(tmp, base)
        (run / "metrics.json").write_bytes(data)
        return ["report", run, "--out", tmp / "r.html"], [run], [str(run / "metrics.json"), *named]

    return case


def _edit_csv(name: str, column: str, value: str | None, *named: str) -> Case:
    """Set ``column`` of every row of ``name`` to ``value`` (None: rename the column)."""

    def case(tmp: Path, base: Path) -> tuple[list[object], list[Path], list[str]]:
        run = _copy(tmp, base)
        path = run / name
        rows = list(csv.reader(path.open()))
        i = rows[0].index(column)
        if value is None:
            rows[0][i] = "renamed"
        for row in rows[1:]:
            row[i] = row[i] if value is None else value
        with path.open("w", newline="") as handle:
            csv.writer(handle).writerows(rows)
        return ["report", run, "--out", tmp / "r.html"], [run], [str(path), *named]

    return case


def _file_bytes(name: str, data: Callable[[Path], bytes], *named: str) -> Case:
    def case(tmp: Path, base: Path) -> tuple[list[object], list[Path], list[str]]:
        run = _copy(tmp, base)
        path = run / name
        path.write_bytes(data(path))
        return ["report", run, "--out", tmp / "r.html"], [run], [str(path), *named]

    return case


def _npz_bomb(path: Path) -> bytes:
    """A 5 MB archive whose ``lat`` inflates to 1.1 GiB of zeros (its header says so)."""
    rows, cols = 1 << 17, 1100
    bomb = path.with_name("bomb.npz")
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        for name in ("frame", "lon", "weight"):
            with z.open(f"{name}.npy", "w") as f:
                np.save(f, np.zeros(3))
        with z.open("lat.npy", "w", force_zip64=True) as f:
            header = {"descr": "<f8", "fortran_order": False, "shape": (rows, cols)}
            npy_format.write_array_header_1_0(f, header)
            chunk, total = bytes(1 << 24), rows * cols * 8
            while total > 0:
                f.write(chunk[: min(total, len(chunk))])
                total -= len(chunk)
    data = bomb.read_bytes()
    bomb.unlink()
    return data


def _npz_object(path: Path) -> bytes:
    import io

    buffer = io.BytesIO()
    frame = np.array(["000000.png"], dtype=object)
    np.savez(
        buffer, frame=frame, lat=np.zeros((1, 2)), lon=np.zeros((1, 2)), weight=np.ones((1, 2))
    )
    return buffer.getvalue()


def _training_log(text: str, *named: str) -> Case:
    def case(tmp: Path, base: Path) -> tuple[list[object], list[Path], list[str]]:
        train = tmp / "train"
        train.mkdir()
        (train / "log.csv").write_text(text)
        args = ["report", base, "--train", train, "--out", tmp / "r.html"]
        return args, [base, train], [str(train / "log.csv"), *named]

    return case


def _out_onto(relative: str) -> Case:
    """--out onto a file of the route that metrics.json names (the report reads it)."""

    def case(tmp: Path, base: Path) -> tuple[list[object], list[Path], list[str]]:
        run = _copy(tmp, base)
        route = Path(json.loads((run / "metrics.json").read_text())["route"])
        out = route / relative
        return ["report", run, "--out", out], [run, route], [f"--out {out}"]

    return case


def _out_onto_own(name: str) -> Case:
    def case(tmp: Path, base: Path) -> tuple[list[object], list[Path], list[str]]:
        run = _copy(tmp, base)
        return ["report", run, "--out", run / name], [run], [f"--out {run / name}"]

    return case


CASES: dict[str, Case] = {
    "rmse_m a string": _edit_metrics("rmse_m", "fast", "rmse_m", "'fast'"),
    "frames a string": _edit_metrics("frames", "many", "frames", "'many'"),
    "fitting_frame 2.5": _edit_metrics("fitting_frame", 2.5, "fitting_frame", "whole number"),
    "median_m a list": _edit_metrics("median_m", [1, 2], "median_m"),
    "label a number": _edit_metrics("label", 5, "label must be a string"),
    "route a list": _edit_metrics("route", ["a"], "route must be a string"),
    "metrics in Latin-1": _metrics_bytes(b'{"rmse_m": 1.0, "label": "\xe9t\xe9"}', "UTF-8"),
    "metrics Infinity": _metrics_bytes(b'{"rmse_m": Infinity}', "Infinity"),
    "frame column renamed": _edit_csv("trajectory.csv", "frame", None, "no column frame"),
    "time_s NaN": _edit_csv("trajectory.csv", "time_s", "nan", ":2:", "time_s", "finite"),
    "lat text": _edit_csv("trajectory.csv", "lat", "north", ":2:", "lat 'north'"),
    "lat 95": _edit_csv("trajectory.csv", "lat", "95", ":2:", "not a position"),
    "converged 2": _edit_csv("trajectory.csv", "converged", "2", "converged"),
    "true_lat infinite": _edit_csv("scored.csv", "true_lat", "inf", ":2:", "true_lat"),
    "trajectory random bytes": _file_bytes(
        "trajectory.csv",
        lambda _: np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes(),
        "not UTF-8",
    ),
    "trajectory NUL bytes": _file_bytes(
        "trajectory.csv", lambda p: b"frame\0x\n1\0y\n", "no column frame", "'frame\\x00x'"
    ),
    "trajectory field of 200 kB": _file_bytes(
        "trajectory.csv", lambda p: b"frame,time_s\n" + b"a" * 200_000 + b"\n", "not a CSV file"
    ),
    "particles.npz truncated": _file_bytes(
        "particles.npz", lambda p: p.read_bytes()[:2000], "not a readable .npz"
    ),
    "particles.npz bomb": _file_bytes("particles.npz", _npz_bomb, "1100 MiB", "1024 MiB"),
    "particles.npz of objects": _file_bytes("particles.npz", _npz_object, "objects"),
    "log.csv loss text": _training_log(
        "epoch,stage,lr,train_loss,val_miou\n1,0,0.001,abc,<script>\n", ":2:", "train_loss 'abc'"
    ),
    "log.csv mIoU 7": _training_log("epoch,train_loss,val_miou\n1,0.5,7\n", "val_miou"),
    "log.csv no epoch": _training_log("step,train_loss\n1,0.5\n", "no column epoch"),
    "--out onto the route's map label.png": _out_onto("map/label.png"),
    "--out onto the route's telemetry.csv": _out_onto("route/telemetry.csv"),
    "--out into the route's labels/": _out_onto("route/labels/new.html"),
    "--out onto the route's manifest": _out_onto("manifest.json"),
    "--out onto the run's particles.npz": _out_onto_own("particles.npz"),
    "--out into the run's masks/": _out_onto_own("masks/000000.png"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_report_refuses_bad_input_in_one_line(
    name: str, tmp_path: Path, base_run: Path, refused
) -> None:
    args, inputs, named = CASES[name](tmp_path, base_run)
    refused(args, inputs, *named)
    assert not (tmp_path / "r.html").exists()


def _page(tmp_path: Path, run: Path, capsys: pytest.CaptureFixture[str]) -> tuple[str, str]:
    out = tmp_path / "r.html"
    assert main(["report", str(run), "--out", str(out), "--quiet"]) == 0
    return out.read_text(encoding="utf-8"), capsys.readouterr().err


def test_a_label_with_dollars_is_shown_as_written(
    tmp_path: Path, base_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _copy(tmp_path, base_run)
    metrics = json.loads((run / "metrics.json").read_text())
    metrics["label"] = r"cost $\frac{1}{$ and $x^$"
    (run / "metrics.json").write_text(json.dumps(metrics))
    page, err = _page(tmp_path, run, capsys)
    assert r"cost $\frac{1}{$ and $x^$" in page and err == ""


def test_undefined_metrics_show_as_dashes(
    tmp_path: Path, base_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _copy(tmp_path, base_run)
    text = (run / "metrics.json").read_text()
    metrics = json.loads(text)
    metrics.update(rmse_m=None, fitting_frame=None)
    (run / "metrics.json").write_text(json.dumps(metrics).replace("null", "NaN", 1))
    page, _ = _page(tmp_path, run, capsys)
    assert '<td data-run="0" data-key="rmse_m">-</td>' in page
    assert '<td data-run="0" data-key="fitting_frame">-</td>' in page


def test_a_run_without_positions_says_so(
    tmp_path: Path, base_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _copy(tmp_path, base_run)
    path = run / "trajectory.csv"
    rows = list(csv.reader(path.open()))
    for row in rows[1:]:
        row[rows[0].index("lat")] = "nan"
    with path.open("w", newline="") as handle:
        csv.writer(handle).writerows(rows)
    page, err = _page(tmp_path, run, capsys)
    assert "no estimated positions" in page
    assert f"mafs: warning: {run}: the run has no estimated positions" in err


@pytest.mark.parametrize(
    "text", [r"cost $\frac{1}{$ and $x^$", "$x^2$", r"already \$ escaped", "a $5 and $6 b", "$"]
)
def test_plain_labels_render_exactly_as_written(text: str) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from localization.report import plain

    def render(title: str, parse_math: bool) -> bytes:
        fig, ax = plt.subplots(figsize=(4, 1))
        ax.set_title(title, parse_math=parse_math)
        ax.semilogy([1, 2], [1, 100])  # log ticks stay mathtext: 10^0, 10^2
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png")
        plt.close(fig)
        return buffer.getvalue()

    assert render(plain(text), True) == render(text, False)
