"""`mafs check` must flag each corruption with the right message and pass a clean dataset."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from mafs_tools.check import check_path
from mafs_tools.cli.main import main
from mafs_tools.dataset.labels import write_label_png
from mafs_tools.dataset.manifest import write_manifest


def _messages(root: Path) -> list[str]:
    report = check_path(root)
    return [f.format() for f in report.findings if f.severity == "error"]


def test_clean_route_passes(make_route, capsys) -> None:
    root = make_route()
    write_manifest(root)
    report = check_path(root)
    assert report.ok, [f.format() for f in report.findings]
    assert report.findings == []
    assert main(["check", str(root)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out == ["OK: 1 route directory, 5 frames, no problems"]


def _drop_frame(root: Path) -> None:
    (root / "route" / "000002.png").unlink()


def _truncate_png(root: Path) -> None:
    path = root / "route" / "000003.png"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _time_backwards(root: Path) -> None:
    path = root / "route" / "telemetry.csv"
    lines = path.read_text().splitlines()
    fields = lines[3].split(",")
    fields[1] = "0.5"
    lines[3] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def _off_the_map(root: Path) -> None:
    path = root / "route" / "telemetry.csv"
    lines = path.read_text().splitlines()
    fields = lines[2].split(",")
    fields[2] = "61.5"
    lines[2] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def _bad_label(root: Path) -> None:
    write_label_png(root / "route" / "labels" / "000001.png", np.full((36, 64), 9, dtype=np.uint8))


def _bad_map_label(root: Path) -> None:
    write_label_png(root / "map" / "label.png", np.full((512, 512), 5, dtype=np.uint8))


def _wrong_hash(root: Path) -> None:
    write_manifest(root)
    path = root / "route" / "gps.txt"
    text = path.read_text()
    path.write_text(text.replace("120.000", "121.000", 1))


def _malformed_detail(root: Path) -> None:
    (root / "map" / "map.json").unlink()
    (root / "map" / "detail.txt").write_text("longitude_min 24.9\nthis line is wrong here\n")


def _unlisted_frame(root: Path) -> None:
    shutil.copy(root / "route" / "000000.png", root / "route" / "extra.png")


def _bad_yaw(root: Path) -> None:
    path = root / "route" / "telemetry.csv"
    lines = path.read_text().splitlines()
    fields = lines[1].split(",")
    fields[5] = "400"
    lines[1] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def _map_size(root: Path) -> None:
    obj = json.loads((root / "map" / "map.json").read_text())
    obj["width"] = 600
    obj.pop("meters_per_pixel")
    (root / "map" / "map.json").write_text(json.dumps(obj))


def _set_cell(root: Path, row: int, column: int, value: str) -> None:
    path = root / "route" / "telemetry.csv"
    lines = path.read_text().splitlines()
    fields = lines[row].split(",")
    fields[column] = value
    lines[row] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def _camera(root: Path, width: int, height: int) -> None:
    obj = json.loads((root / "route" / "camera.json").read_text())
    (root / "route" / "camera.json").write_text(
        json.dumps({**obj, "width": width, "height": height})
    )


def _hop(root: Path) -> None:
    """Frame 2 placed 300 m north of where it was, a second after frame 1."""
    lat = float((root / "route" / "telemetry.csv").read_text().splitlines()[3].split(",")[2])
    _set_cell(root, 3, 2, str(lat + 300 / 111_195))


def _resize_frame(root: Path) -> None:
    import cv2

    path = root / "route" / "000003.png"
    cv2.imwrite(str(path), cv2.resize(cv2.imread(str(path)), (128, 72)))


CORRUPTIONS: dict[str, tuple[Callable[[Path], None], str]] = {
    "missing frame": (_drop_frame, "route/000002.png: frame listed in the telemetry but missing"),
    "truncated png": (_truncate_png, "route/000003.png: cannot decode image"),
    "time backwards": (_time_backwards, "telemetry.csv:4: time_s 0.5 does not increase"),
    "off the map": (_off_the_map, "telemetry.csv:3: position lat=61.5000000"),
    "bad label value": (_bad_label, "labels/000001.png: values [9] are not mafs-uav class ids"),
    "roof in sat map": (_bad_map_label, "map/label.png: values [5] are not mafs-sat class ids"),
    "wrong hash": (_wrong_hash, "route/gps.txt: sha256 differs from manifest.json"),
    "malformed detail.txt": (_malformed_detail, "detail.txt:2: expected 'key value'"),
    "unlisted frame": (_unlisted_frame, "route/extra.png: frame on disk but not listed"),
    "yaw out of range": (_bad_yaw, "telemetry.csv:2: yaw_deg 400.0 outside [0, 360)"),
    "map size": (_map_size, "img.png: size 512x512 does not match map georeference 600x512"),
    # physical limits (issue 26): telemetry no UAV can have recorded
    "altitude 1e12 m": (
        lambda r: _set_cell(r, 2, 4, "1e12"),
        "telemetry.csv:3: alt_m 1e+12 m is above 10000 m",
    ),
    "altitude nan": (lambda r: _set_cell(r, 2, 4, "nan"), "telemetry.csv:3: alt_m is not a finite"),
    "a 16,000 km jump": (
        lambda r: (_set_cell(r, 3, 2, "-60.0"), _set_cell(r, 3, 3, "170.0")),
        "telemetry.csv:4: moves 18,223 km in 1 s",
    ),
    "a 300 m hop in a second": (
        _hop,
        "telemetry.csv:4: moves 293.3 m in 1 s (293 m/s; no UAV is faster than 150",
    ),
    "a 500 m climb in a second": (
        lambda r: _set_cell(r, 3, 4, "620"),
        "telemetry.csv:4: alt_m changes 500.0 m in 1 s",
    ),
    "frames larger than camera.json": (
        lambda r: _camera(r, 32, 18),
        "route/000000.png: size 64x36 is larger than the native size in camera.json 32x18",
    ),
    "camera.json of another aspect": (
        lambda r: _camera(r, 4000, 3000),
        "route/000000.png: aspect 64x36 differs from camera.json 4000x3000",
    ),
    "frames of two sizes": (_resize_frame, "route/000003.png: size 128x72 differs from 000000"),
}


@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_each_corruption_is_flagged(make_route, name: str, capsys) -> None:
    corrupt, expected = CORRUPTIONS[name]
    root = make_route()
    corrupt(root)
    messages = _messages(root)
    assert any(expected in m for m in messages), messages
    assert main(["check", str(root)]) == 1
    out = capsys.readouterr().out
    assert expected in out
    assert out.strip().splitlines()[-1].startswith("FAILED: 1 route directory")


def test_every_problem_is_reported_not_only_the_first(make_route) -> None:
    root = make_route()
    _drop_frame(root)
    _time_backwards(root)
    _bad_label(root)
    messages = _messages(root)
    assert len(messages) >= 3
    for key in ("missing on disk", "does not increase", "not mafs-uav"):
        assert any(key in m for m in messages), (key, messages)


def test_tree_of_routes_and_json(make_route, tmp_path: Path, capsys) -> None:
    make_route("site/100m")
    bad = make_route("site/200m")
    _drop_frame(bad)
    assert main(["check", str(tmp_path / "site"), "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is False
    assert len(report["routes"]) == 2
    assert report["frames"] == 10
    assert report["errors"] == 1
    assert report["findings"][0]["path"].endswith("000002.png")


def test_no_route_directory(tmp_path: Path, capsys) -> None:
    assert main(["check", str(tmp_path)]) == 1
    assert "no route directory found" in capsys.readouterr().out


def test_legacy_mafs_release_passes_with_warnings(make_route) -> None:
    root = make_route()
    for name in ("map/map.json", "route/telemetry.csv", "route/camera.json"):
        (root / name).unlink()
    report = check_path(root)
    assert report.errors == 0, [f.format() for f in report.findings]
    assert report.warnings >= 1


def test_interrupted_simulation_is_one_finding(make_route, capsys) -> None:
    root = make_route(frames=8)
    (root / "route" / "telemetry.csv").unlink()  # an interrupted run writes it last
    (root / "simulation.json").write_text(json.dumps({"config": {}, "status": "incomplete"}))
    assert main(["check", str(root)]) == 1
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 2 and out[0].count("incomplete simulation") == 1
    assert out[0].startswith(f"error: {root / 'simulation.json'}")
    (root / "simulation.json").write_text(json.dumps({"config": {}, "status": "complete"}))
    assert "incomplete simulation" not in "".join(_messages(root))
