"""Attacks and bad inputs on ``mafs train`` and ``mafs export``, kept as data.

Each case runs through the real CLI in-process and must exit 2 with one line naming the
file, execute nothing from a checkpoint and leave every input byte-identical.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from training.config import TrainConfig
from training.trainer import build_model

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


class Payload:
    """Unpickling this runs ``os.mkdir(target)``: what a crafted checkpoint would do."""

    def __init__(self, target: Path) -> None:
        self.target = str(target)

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (os.mkdir, (self.target,))


def _dataset(root: Path, count: int = 4) -> Path:
    rng = np.random.default_rng(0)
    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    for i in range(count):
        Image.fromarray(rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)).save(
            root / "images" / f"s{i}.png"
        )
        Image.fromarray(rng.integers(0, 7, (64, 64), dtype=np.uint8)).save(
            root / "masks" / f"s{i}.png"
        )
    return root


def _checkpoint(path: Path) -> Path:
    config = TrainConfig(model="segformer", input_size=64)
    model = build_model(config)
    buffer = io.BytesIO()
    torch.save({"model": model.state_dict(), "config": config.to_dict()}, buffer)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buffer.getvalue())
    return path


def _payload(path: Path, target: Path) -> Path:
    buffer = io.BytesIO()
    torch.save({"model": {}, "config": {"model": Payload(target)}}, buffer)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buffer.getvalue())
    return path


TRAIN = ["train", "segformer", "--set", "input_size=64", "--set", "stages.0.epochs=1"]


def _bad_resume(tmp: Path, write: Callable[[Path], object]) -> tuple[list[str], list[Path], str]:
    data = _dataset(tmp / "data")
    run = tmp / "run"
    run.mkdir()
    write(run / "last.pt")
    args = [*TRAIN, "--data", str(data), "--out", str(run), "--resume"]
    return args, [data, run / "last.pt"], str(run / "last.pt")


def _write_splits(text: str) -> Callable[[Path], tuple[list[str], list[Path], str]]:
    def case(tmp: Path) -> tuple[list[str], list[Path], str]:
        data = _dataset(tmp / "data")
        (data / "splits.json").write_text(text)
        args = [*TRAIN, "--data", str(data), "--out", str(tmp / "run")]
        return args, [data], str(data / "splits.json")

    return case


def _export_case(
    write: Callable[[Path], object], *extra: str
) -> Callable[[Path], tuple[list[str], list[Path], str]]:
    def case(tmp: Path) -> tuple[list[str], list[Path], str]:
        checkpoint = tmp / "run" / "best.pt"
        checkpoint.parent.mkdir(parents=True, exist_ok=True)
        write(checkpoint)
        return ["export", str(checkpoint), *extra], [tmp / "run"], str(checkpoint)

    return case


def _set_case(setting: str, name: str) -> Callable[[Path], tuple[list[str], list[Path], str]]:
    def case(tmp: Path) -> tuple[list[str], list[Path], str]:
        data = _dataset(tmp / "data")
        args = [*TRAIN, "--data", str(data), "--out", str(tmp / "run"), "--set", setting]
        return args, [data], name

    return case


def _pretrained_case(tmp: Path) -> tuple[list[str], list[Path], str]:
    data = _dataset(tmp / "data")
    weights = tmp / "weights.bin"
    weights.write_bytes(b"this is not a checkpoint" * 10)
    args = [
        *TRAIN,
        "--data",
        str(data),
        "--out",
        str(tmp / "run"),
        "--set",
        f"pretrained={weights}",
    ]
    return args, [data, weights], str(weights)


CASES: dict[str, Callable[[Path], tuple[list[str], list[Path], str]]] = {
    "export payload": _export_case(lambda p: _payload(p, p.parent / "pwned")),
    "export random bytes": _export_case(
        lambda p: p.write_bytes(np.random.default_rng(0).bytes(4096))
    ),
    "export empty": _export_case(lambda p: p.write_bytes(b"")),
    "export a plain tensor": _export_case(lambda p: torch.save(torch.zeros(3), p)),
    "export torchscript onto itself": _export_case(
        _checkpoint, "--format", "torchscript", "--out", "{checkpoint}"
    ),
    "resume payload": lambda tmp: _bad_resume(tmp, lambda p: _payload(p, p.parent / "pwned")),
    "resume random bytes": lambda tmp: _bad_resume(
        tmp, lambda p: p.write_bytes(np.random.default_rng(1).bytes(999))
    ),
    "resume empty": lambda tmp: _bad_resume(tmp, lambda p: p.write_bytes(b"")),
    "splits truncated": _write_splits('{"train": ["s0", "s1"'),
    "splits naming no sample": _write_splits('{"train": ["nope"], "val": ["s1"]}'),
    "splits not lists": _write_splits('{"train": "s0", "val": ["s1"]}'),
    "input_size=0": _set_case("input_size=0", "input_size"),
    "seed=abc": _set_case("seed=abc", "seed"),
    "num_classes=0": _set_case("num_classes=0", "num_classes"),
    "lr=-1": _set_case("lr=-1", "lr"),
    "pretrained not a checkpoint": _pretrained_case,
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_refused_in_one_line(name: str, tmp_path: Path, refused) -> None:
    args, inputs, named = CASES[name](tmp_path)
    checkpoint = tmp_path / "run" / "best.pt"
    args = [a.replace("{checkpoint}", str(checkpoint)) for a in args]
    refused(args, inputs, named)
    assert not (tmp_path / "run" / "pwned").exists()  # the payload ran nothing


def test_exports_get_their_own_files_and_cards(tmp_path: Path, capsys) -> None:
    from mafs_tools.cli.main import main
    from mafs_tools.inference import Segmenter
    from mafs_tools.modelcard import card_path

    checkpoint = _checkpoint(tmp_path / "run" / "best.pt")
    original = checkpoint.read_bytes()
    assert main(["export", str(checkpoint), "--format", "onnx"]) == 0
    assert main(["export", str(checkpoint), "--format", "torchscript"]) == 0
    assert checkpoint.read_bytes() == original
    onnx, script = tmp_path / "run" / "best.onnx", tmp_path / "run" / "best.torchscript.pt"
    cards = {json.loads(card_path(p).read_text())["format"]: p for p in (onnx, script)}
    assert cards == {"onnx": onnx, "torchscript": script}
    for path in (onnx, script):
        segmenter = Segmenter(path)
        assert segmenter.input_size == (64, 64) and segmenter.card.file == path.name
        masks = segmenter.segment([np.zeros((48, 80, 3), dtype=np.uint8)])
        assert masks[0].shape == (48, 80)


@pytest.mark.parametrize(
    "card, problem",
    [
        ('{"input_size": [64, 6', "not valid JSON"),
        ('{"input_size": [0, 64]}', "input_size"),
        ('{"std": [0.2, 0, 0.2]}', "std"),
        ('{"schema": "other"}', "schema"),
        ('{"bogus": 1}', "bogus"),
        ("[1, 2]", "JSON object"),
    ],
)
def test_a_bad_model_card_is_one_line(card: str, problem: str, tmp_path: Path, refused) -> None:
    from mafs_tools.modelcard import card_path

    model = tmp_path / "model.onnx"
    model.write_bytes(b"not read before the card")
    card_path(model).write_text(card)
    images = tmp_path / "images"
    images.mkdir()
    Image.fromarray(np.zeros((8, 8, 3), dtype=np.uint8)).save(images / "a.png")
    line = refused(["segment", str(model), str(images)], [model, card_path(model), images], problem)
    assert str(card_path(model)) in line
