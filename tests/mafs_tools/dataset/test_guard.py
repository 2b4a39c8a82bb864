"""No command writes onto, or deletes, one of its inputs: one table of misuses.

Every row runs the real CLI in-process and must exit 2 with one line naming the output,
before anything is touched (every input file keeps its sha256).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from mafs_tools.cli.main import main
from mafs_tools.dataset.atomic import link_or_copy
from mafs_tools.telemetry.srt import write_srt
from mafs_tools.video import write_video

HELSINKI = Path(__file__).resolve().parents[3] / "data" / "osm" / "Helsinki.osm.pbf"
Case = Callable[[Path, Callable[[str], Path]], tuple[list[str], list[Path], str]]
SIM = ["--length", "60", "--frame-width", "64", "--margin", "5", "--quiet"]


def _video(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    video = folder / "X.MP4"
    frames = (np.full((36, 64, 3), 10 * i, dtype=np.uint8) for i in range(10))
    write_video(video, frames, 10.0)
    t = np.arange(0, 1.01, 0.1)
    write_srt(folder / "X.SRT", t, 61.38 + 1e-5 * t, 23.56 + 1e-5 * t, 50 + 0 * t)
    return video


def _simulate_into_parent(
    tmp: Path, make: Callable[[str], Path]
) -> tuple[list[str], list[Path], str]:
    site = make("site")
    return ["simulate", site / "map", "--out", site, "--force", *SIM], [site], str(site)


def _simulate_onto_itself(
    tmp: Path, make: Callable[[str], Path]
) -> tuple[list[str], list[Path], str]:
    site = make("site")
    return ["simulate", site / "map", "--out", site / "map", *SIM], [site], str(site / "map")


def _simulate_inside_input(
    tmp: Path, make: Callable[[str], Path]
) -> tuple[list[str], list[Path], str]:
    site = make("site")
    out = site / "map" / "sim"
    return ["simulate", site / "map", "--out", out, *SIM], [site], str(out)


def _simulate_force_foreign(
    tmp: Path, make: Callable[[str], Path]
) -> tuple[list[str], list[Path], str]:
    site = make("site")
    mine = tmp / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    return ["simulate", site / "map", "--out", mine, "--force", *SIM], [site, mine], str(mine)


def _extract_into_parent(
    tmp: Path, make: Callable[[str], Path]
) -> tuple[list[str], list[Path], str]:
    site = tmp / "site"
    video = _video(site / "route")
    return ["extract", video, "--out", site, "--force", "--quiet"], [site], str(site)


def _extract_map_is_output(
    tmp: Path, make: Callable[[str], Path]
) -> tuple[list[str], list[Path], str]:
    site = make("site")
    video = _video(tmp / "videos")
    args = ["extract", video, "--out", site, "--map", site / "map", "--force", "--quiet"]
    return args, [site, tmp / "videos"], str(site)


def _annotations_into_parent(
    tmp: Path, make: Callable[[str], Path]
) -> tuple[list[str], list[Path], str]:
    from PIL import Image

    images = tmp / "proj" / "images"
    (images / "label").mkdir(parents=True)
    (images / "label" / "labels.txt").write_text("1 roof 230 120 60\n")
    Image.fromarray(np.zeros((8, 8, 3), dtype=np.uint8)).save(images / "a.png")
    Image.fromarray(np.ones((8, 8), dtype=np.uint8)).save(images / "label" / "a.png")
    out = tmp / "proj"
    return ["annotations", "convert", images, "--out", out], [out], str(out)


def _annotations_onto_itself(
    tmp: Path, make: Callable[[str], Path]
) -> tuple[list[str], list[Path], str]:
    args, inputs, _ = _annotations_into_parent(tmp, make)
    images = Path(args[2])
    return ["annotations", "convert", images, "--out", images], inputs, str(images)


def _osm_into_parent(tmp: Path, make: Callable[[str], Path]) -> tuple[list[str], list[Path], str]:
    folder = tmp / "osm"
    folder.mkdir()
    shutil.copyfile(HELSINKI, folder / "area.osm.pbf")
    args = ["osm", folder / "area.osm.pbf", "--map", folder, "--zoom", "12"]
    return args, [folder], str(folder)


def _localize_onto_route(
    tmp: Path, make: Callable[[str], Path]
) -> tuple[list[str], list[Path], str]:
    site = make("site")
    return ["localize", site, "--masks", "--out", site, "--quiet"], [site], str(site)


def _train_into_data(tmp: Path, make: Callable[[str], Path]) -> tuple[list[str], list[Path], str]:
    site = make("site")
    out = site / "run"
    return ["train", "unet", "--data", site, "--out", out], [site], str(out)


CASES: dict[str, Case] = {
    "simulate --out contains the map (with --force)": _simulate_into_parent,
    "simulate --out is the map": _simulate_onto_itself,
    "simulate --out inside the map": _simulate_inside_input,
    "simulate --force on foreign files": _simulate_force_foreign,
    "extract --out contains the video (with --force)": _extract_into_parent,
    "extract --out contains --map (with --force)": _extract_map_is_output,
    "annotations --out contains the images": _annotations_into_parent,
    "annotations --out is the images": _annotations_onto_itself,
    "osm --map contains the extract": _osm_into_parent,
    "localize --out is the route": _localize_onto_route,
    "train --out inside --data": _train_into_data,
}


@pytest.mark.parametrize("name", list(CASES))
def test_output_over_an_input_is_refused(name: str, tmp_path: Path, make_route, refused) -> None:
    args, inputs, named = CASES[name](tmp_path, make_route)
    refused([str(a) for a in args], inputs, named)


def test_force_in_the_current_directory_deletes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, make_route, refused
) -> None:
    site = make_route("site")
    home = tmp_path / "home"
    home.mkdir()
    (home / "notes.txt").write_text("keep me")
    monkeypatch.chdir(home)
    refused(
        ["simulate", str(site / "map"), "--out", ".", "--force", *SIM], [site, home], "manifest"
    )
    assert (home / "notes.txt").read_text() == "keep me"


def test_force_replaces_only_what_the_earlier_run_wrote(tmp_path: Path, make_route, capsys) -> None:
    site = make_route("site")
    out = tmp_path / "sim"
    assert main(["simulate", str(site / "map"), "--out", str(out), *SIM]) == 0
    first = (out / "route" / "telemetry.csv").read_bytes()
    (out / "route" / "mine.txt").write_text("not written by mafs")
    again = ["simulate", str(site / "map"), "--out", str(out), "--seed", "3", "--force", *SIM]
    capsys.readouterr()
    assert main(again) == 2
    assert "mine.txt" in capsys.readouterr().err
    assert (out / "route" / "telemetry.csv").read_bytes() == first
    (out / "route" / "mine.txt").unlink()
    assert main(again) == 0
    assert (out / "route" / "telemetry.csv").read_bytes() != first


def test_link_or_copy_never_deletes_its_source(tmp_path: Path) -> None:
    source = tmp_path / "a.png"
    source.write_bytes(b"pixels")
    assert link_or_copy(source, source).read_bytes() == b"pixels"
    other = tmp_path / "b.png"
    os.link(source, other)
    assert link_or_copy(source, other).read_bytes() == b"pixels" and source.is_file()
    linked = tmp_path / "c.png"
    linked.symlink_to(source)
    link_or_copy(source, linked)
    assert source.read_bytes() == b"pixels"
