"""``mafs tiles`` options and URL templates: bad values are one-line exit-2 errors before any
request, and credentials or API keys in a URL never reach a file or a message (issue 26:
TL18, TL23, TL36, TL37, TL38, TL40, TB21)."""

from __future__ import annotations

import base64
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tiles"))

from tileserver import TOP_LEFT, TileServer, tile_server

from mafs_tools.cli.main import main
from mafs_tools.geo import tile_bounds

__all__ = ["tile_server"]

SECRET_PASSWORD = "s3cret-pw"
SECRET_KEY = "TOPSECRET-KEY"


def _bbox() -> str:
    b = tile_bounds(TOP_LEFT)
    dx, dy = (b.east - b.west) / 8, (b.north - b.south) / 8
    return f"{b.west + dx},{b.south + dy},{b.east - dx},{b.north - dy}"


def _tiles(tmp_path: Path, source: str, *extra: str) -> int:
    return main(["tiles", "--bbox", _bbox(), "--zoom", str(TOP_LEFT.z), "--source", source,
                 "--out", str(tmp_path / "map"), "--cache", str(tmp_path / "cache"),
                 "--quiet", "--backoff", "0.01", *extra])  # fmt: skip


GOOD = "http://127.0.0.1:9/{z}/{x}/{y}.png"

# option values refused with a one-line error naming the option, before any request
BAD_OPTIONS = [
    pytest.param(["--timeout", "0"], "--timeout", id="TL18-timeout-0"),
    pytest.param(["--timeout", "-1"], "--timeout", id="timeout-negative"),
    pytest.param(["--timeout", "nan"], "--timeout", id="timeout-nan"),
    pytest.param(["--timeout", "inf"], "--timeout", id="timeout-inf"),
    pytest.param(["--user-agent", "evil\r\nX-Injected: 1"], "--user-agent", id="TL23-user-agent-crlf"),
    pytest.param(["--user-agent", "caf\u00e9 \u6f22"], "--user-agent", id="user-agent-not-ascii"),
    pytest.param(["--user-agent", "   "], "--user-agent", id="user-agent-blank"),
    pytest.param(["--user-agent", "x" * 300], "--user-agent", id="user-agent-long"),
    pytest.param(["--backoff", "nan"], "--backoff", id="backoff-nan"),
    pytest.param(["--retry-after-max", "-5"], "--retry-after-max", id="retry-after-negative"),
    pytest.param(["--retries", "0"], "--retries", id="retries-0"),
    pytest.param(["--concurrency", "0"], "--concurrency", id="concurrency-0"),
    pytest.param(["--concurrency", "1000"], "--concurrency", id="concurrency-1000"),
    pytest.param(["--max-tiles", "0"], "--max-tiles", id="max-tiles-0"),
]  # fmt: skip


@pytest.mark.parametrize(("options", "needle"), BAD_OPTIONS)
def test_bad_download_options_are_one_line_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], options: list[str], needle: str
) -> None:
    assert _tiles(tmp_path, GOOD, *options) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "unexpected" not in err, err
    assert not (tmp_path / "map").exists() and not (tmp_path / "cache").exists()


@pytest.mark.parametrize("size", ["...", ".", "1..2m", "2km x", "x", "5e3m"])
def test_a_size_that_is_not_a_number_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], size: str
) -> None:  # TB21
    args = ["tiles", "--center", "60.166,24.942", "--size", size, "--source", GOOD,
            "--out", str(tmp_path / "map"), "--quiet"]  # fmt: skip
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--size" in err and "unexpected" not in err, err


@pytest.mark.parametrize(("size", "metres"), [(".5km", 500.0), ("300.m", 300.0), ("2km", 2000.0)])
def test_sizes_with_a_decimal_point_anywhere_are_read(
    tmp_path: Path, size: str, metres: float
) -> None:
    from mafs_tools.cli.tiles import _size_m

    assert _size_m(None, None, size) == (metres, metres)  # type: ignore[arg-type]


# URL templates refused up front: the one-line error must hold neither the password nor the key
BAD_URLS = [
    pytest.param("http://127.0.0.1:99999/{z}/{x}/{y}.png", "port", id="TL37-port-99999"),
    pytest.param("http://127.0.0.1:0/{z}/{x}/{y}.png", "port 0", id="port-0"),
    pytest.param("http://127.0.0.1:http/{z}/{x}/{y}.png", "port", id="port-not-a-number"),
    pytest.param("http://[::1/{z}/{x}/{y}.png", "IPv6", id="TL38-bad-ipv6"),
    pytest.param("http:///{z}/{x}/{y}.png", "no host", id="no-host"),
    pytest.param("http://host name/{z}/{x}/{y}.png", "spaces", id="space-in-host"),
    pytest.param("http://t.example/{z}/{x}/{y}.png\r\nX: 1", "control", id="crlf"),
    pytest.param(f"http://alice:{SECRET_PASSWORD}@127.0.0.1:99999/{{z}}/{{x}}/{{y}}.png?api_key={SECRET_KEY}",
                 "port", id="TL40-key-and-password-in-a-bad-url"),
    pytest.param(f"ftp://alice:{SECRET_PASSWORD}@t.example/{{z}}/{{x}}/{{y}}.png?k={SECRET_KEY}",
                 "neither a URL template", id="ftp-with-secrets"),
]  # fmt: skip


@pytest.mark.parametrize(("url", "needle"), BAD_URLS)
def test_bad_url_templates_are_refused_up_front_without_their_secrets(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], url: str, needle: str
) -> None:
    assert _tiles(tmp_path, url, "--retries", "1") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "unexpected" not in err, err
    assert SECRET_PASSWORD not in err and SECRET_KEY not in err, err
    assert not (tmp_path / "cache").exists()  # refused before any request


def _secret_url(server: TileServer, path: str = "/{z}/{x}/{y}.png") -> str:
    return f"http://alice:{SECRET_PASSWORD}@127.0.0.1:{server.port}{path}?api_key={SECRET_KEY}"


def test_credentials_are_used_but_never_written(
    tile_server: TileServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:  # TL36
    assert _tiles(tmp_path, _secret_url(tile_server)) == 0
    printed = capsys.readouterr()
    # The server got the password (Basic auth) and the key (query): the URL works as given.
    expected = "Basic " + base64.b64encode(f"alice:{SECRET_PASSWORD}".encode()).decode()
    assert tile_server.authorizations == [expected]
    assert tile_server.log[0][1].endswith(f"?api_key={SECRET_KEY}")
    info = json.loads((tmp_path / "map" / "map.json").read_text())
    assert (
        info["image_source"]
        == f"XYZ tiles: http://127.0.0.1:{tile_server.port}/{{z}}/{{x}}/{{y}}.png"
    )
    written = [p for p in (tmp_path / "map").iterdir() if p.suffix in (".json", ".txt")]
    for text in [printed.out, printed.err, *(p.read_text() for p in written)]:
        assert SECRET_PASSWORD not in text and SECRET_KEY not in text


def test_failure_messages_hold_no_credentials(
    tile_server: TileServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tile_server.always = "refuse"
    assert _tiles(tmp_path, _secret_url(tile_server)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "403" in err, err
    assert SECRET_PASSWORD not in err and SECRET_KEY not in err and "alice" not in err, err


def test_the_cli_default_of_max_tiles_is_the_library_default() -> None:
    from mafs_tools.cli.tiles import tiles
    from mafs_tools.tiles.stitch import DEFAULT_MAX_TILES

    (option,) = [p for p in tiles.params if p.name == "max_tiles"]
    assert option.default == DEFAULT_MAX_TILES
