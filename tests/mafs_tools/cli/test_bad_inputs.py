"""Bad inputs, resource requests and misuse across the dataset commands, kept as data.

Every row runs the real CLI in-process; it must exit 2 with one line naming the file or
option (no traceback), and leave every input file byte-identical.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import pytest

from mafs_tools.cli.main import main
from mafs_tools.dataset.guard import output_lock

Case = Callable[[Path, Path], tuple[list[str], list[Path], list[str]]]
HELSINKI = Path(__file__).resolve().parents[3] / "data" / "osm" / "Helsinki.osm.pbf"
SIM = ["--length", "60", "--frame-width", "64", "--margin", "5", "--quiet"]


def _huge_png(path: Path, width: int, height: int) -> None:
    """A PNG whose header claims ``width`` x ``height`` px (a decompression bomb's shape)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    body = chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + body)


def _frame_name(name: str) -> Case:
    def case(tmp: Path, site: Path) -> tuple[list[str], list[Path], list[str]]:
        telemetry = site / "route" / "telemetry.csv"
        lines = telemetry.read_text().splitlines()
        lines[1] = name + lines[1][lines[1].index(",") :]
        telemetry.write_text("\n".join(lines) + "\n")
        args = ["localize", site, "--masks", "--out", tmp / "out", "--quiet"]
        return args, [site], [str(telemetry), "bare file name"]

    return case


def _map_json(key: str, value: object) -> Case:
    def case(tmp: Path, site: Path) -> tuple[list[str], list[Path], list[str]]:
        path = site / "map" / "map.json"
        obj = json.loads(path.read_text())
        obj[key] = value
        path.write_text(json.dumps(obj))
        return ["simulate", site / "map", "--out", tmp / "sim", *SIM], [site], [str(path), key]

    return case


def _corrupt_simulation(tmp: Path, site: Path) -> tuple[list[str], list[Path], list[str]]:
    out = tmp / "sim"
    args = ["simulate", site / "map", "--out", out, *SIM]
    assert main([str(a) for a in args]) == 0
    spec = out / "simulation.json"
    spec.write_text(spec.read_text()[:40])
    (out / "manifest.json").unlink()
    return args, [site, out], [str(spec)]


def _srt_date(tmp: Path, site: Path) -> tuple[list[str], list[Path], list[str]]:
    video = tmp / "clip.MP4"
    video.write_bytes(b"never decoded: the telemetry is read first")
    srt = tmp / "clip.SRT"
    srt.write_text(
        '1\n00:00:00,000 --> 00:00:00,033\n<font size="28">FrameCnt: 1, DiffTime: 33ms\n'
        "2024-13-45 12:00:00.000\n[latitude: 61.38] [longitude: 23.56] [rel_alt: 50.000 "
        "abs_alt: 120.0] </font>\n"
    )
    return ["extract", video, "--out", tmp / "out", "--quiet"], [video, srt], [str(srt), "record 1"]


def _huge_label(tmp: Path, site: Path) -> tuple[list[str], list[Path], list[str]]:
    label = site / "map" / "label.png"
    _huge_png(label, 20_000, 20_000)
    args = ["simulate", site / "map", "--out", tmp / "sim", *SIM]
    return args, [site], [str(label), "20000x20000", "MAFS_MAX_IMAGE_PIXELS"]


def _unwritable_out(tmp: Path, site: Path) -> tuple[list[str], list[Path], list[str]]:
    blocker = tmp / "a-file"
    blocker.write_text("a file where a folder should be")
    args = ["localize", site, "--masks", "--out", blocker / "out", "--quiet"]
    return args, [site, blocker], [str(blocker)]


def _particles(tmp: Path, site: Path) -> tuple[list[str], list[Path], list[str]]:
    args = ["localize", site, "--masks", "--particles", "1000000000", "--out", tmp / "o"]
    return [*args, "--max-memory", "16G"], [site], ["--particles 1000000000", "--max-memory"]


def _long_flight(tmp: Path, site: Path) -> tuple[list[str], list[Path], list[str]]:
    args = ["simulate", site / "map", "--out", tmp / "sim", "--length", "1e8", "--quiet"]
    return [*args, "--max-memory", "1G"], [site], ["--length 1e+08", "1.0 GiB", "--max-memory"]


def _bad_size(tmp: Path, site: Path) -> tuple[list[str], list[Path], list[str]]:
    args = ["localize", site, "--masks", "--out", tmp / "o", "--max-memory", "lots"]
    return args, [site], ["--max-memory", "lots"]


CASES: dict[str, Case] = {
    "frame name leaving the route": _frame_name("../../../x/route/000000.png"),
    "frame name reaching /etc": _frame_name("../../../../etc/passwd"),
    "meters_per_pixel text": _map_json("meters_per_pixel", "abc"),
    "attribution a number": _map_json("attribution", 5),
    "label_schema a list": _map_json("label_schema", ["mafs-sat"]),
    "corrupt simulation.json on a rerun": _corrupt_simulation,
    "SRT date 2024-13-45": _srt_date,
    "20000 x 20000 label.png": _huge_label,
    "--out below a file": _unwritable_out,
    "--particles 1e9": _particles,
    "--length 1e8": _long_flight,
    "--max-memory lots": _bad_size,
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_line(name: str, tmp_path: Path, make_route, refused) -> None:
    args, inputs, names = CASES[name](tmp_path, make_route("site"))
    refused([str(a) for a in args], inputs, *names)


def test_osm_refuses_a_map_too_big_for_memory(tmp_path: Path, refused) -> None:
    for extra, shown in ((["--zoom", "23"], "zoom 23"), (["--bbox", "-179.9,-80,179.9,80"], "px")):
        args = ["osm", str(HELSINKI), "--map", str(tmp_path / "m"), *extra, "--max-memory", "4G"]
        refused(args, [HELSINKI], shown, "--max-memory")
        assert not (tmp_path / "m" / "label.png").exists()


def test_a_second_writer_is_refused_naming_the_holder(tmp_path: Path, make_route, refused) -> None:
    import os

    site = make_route("site")
    out = tmp_path / "sim"
    with output_lock(out):
        args = ["simulate", str(site / "map"), "--out", str(out), *SIM]
        refused(args, [site], str(out), f"PID {os.getpid()}")
    assert main(["simulate", str(site / "map"), "--out", str(out), *SIM]) == 0


def test_stale_temp_files_are_reported_and_cleaned_on_resume(
    tmp_path: Path, make_route, capsys
) -> None:
    site = make_route("site")
    out = tmp_path / "sim"
    args = ["simulate", str(site / "map"), "--out", str(out), *SIM]
    assert main(args) == 0
    stale = [
        out / "route" / "labels" / ".000001.png.x1y2.part",
        out / "route" / ".000002.jpg.z.part",
    ]
    for path in stale:
        path.write_bytes(b"half a file")
    capsys.readouterr()
    assert main(["check", str(out)]) == 0
    report = capsys.readouterr().out
    assert all(f"warning: {path}: stale temporary file" in report for path in stale), report
    assert main(args) == 0
    assert not any(path.exists() for path in stale)


def test_unexpected_errors_are_one_line_and_debug_shows_the_traceback(
    make_route, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    import mafs_tools.check

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("an internal bug\nover two lines")

    monkeypatch.setattr(mafs_tools.check, "check_path", broken)
    site = make_route("site")
    assert main(["check", str(site)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "mafs: unexpected error: RuntimeError: an internal bug over two lines "
        "(run mafs --debug ... for the traceback)"
    ]
    assert main(["--debug", "check", str(site)]) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "def broken" not in err
    assert err.strip().splitlines()[-1].startswith("mafs: unexpected error: RuntimeError")

    def eof(*args: object, **kwargs: object) -> None:
        raise EOFError

    monkeypatch.setattr(mafs_tools.check, "check_path", eof)
    assert main(["check", str(site)]) == 1  # not "aborted", exit 130
    assert "unexpected error: EOFError" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text",
    [
        "# mine\n<!-- bench:smoke:begin -->\nold table\n\nmy notes after the table\n",
        "# mine\n<!-- bench:smoke:end -->\nnotes\n<!-- bench:smoke:begin -->\n",
        "<!-- bench:smoke:begin -->\na\n<!-- bench:smoke:end -->\n<!-- bench:smoke:begin -->\n",
    ],
    ids=["begin without end", "end before begin", "two begins"],
)
def test_bench_refuses_a_document_with_broken_markers(text: str, tmp_path: Path, refused) -> None:
    doc = tmp_path / "benchmarks.md"
    doc.write_text(text)
    args = ["bench", "smoke", "--work", str(tmp_path / "work"), "--doc", str(doc), "--quiet"]
    refused(args, [doc], str(doc), "markers")
    assert not (tmp_path / "work").exists()  # refused before the suite ran
