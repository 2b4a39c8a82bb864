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
from training.models.factory import build_model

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


def _zip_bomb(path: Path) -> Path:
    """A torch checkpoint whose one tensor record is 200 MB of zeros deflated to ~0.2 MB
    (torch reads deflated records; it would inflate them whole before any check)."""
    import zipfile

    config = TrainConfig(model="segformer", input_size=64)
    buffer = io.BytesIO()
    torch.save({"model": {"w": torch.zeros(50_000_000)}, "config": config.to_dict()}, buffer)
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(buffer) as plain, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as out:
        for record in plain.infolist():
            out.writestr(record.filename, plain.read(record))
    return path


def _non_finite(path: Path) -> Path:
    config = TrainConfig(model="segformer", input_size=64)
    state = build_model(config).state_dict()
    first, second = list(state)[:2]
    state[first] = state[first].clone().fill_(float("nan"))
    state[second] = state[second].clone()
    state[second].view(-1)[0] = float("inf")
    torch.save({"model": state, "config": config.to_dict()}, path)
    return path


def _resume_epoch(epoch: object) -> Callable[[Path], tuple[list[str], list[Path], str]]:
    """--resume from a last.pt of this very run, but for its ``epoch``."""

    def case(tmp: Path) -> tuple[list[str], list[Path], str]:
        from training.config import configure
        from training.trainer import Trainer

        def write(path: Path) -> None:
            config = configure(None, ["input_size=64", "stages.0.epochs=1"], "segformer").value
            state = Trainer(config, tmp / "data", tmp / "run", "cpu").state()
            torch.save({**state, "epoch": epoch}, path)

        args, inputs, named = _bad_resume(tmp, write)
        return args, inputs, f"{named}: epoch {epoch!r} is not within this schedule's 0..201"

    return case


def _bad_class_id(tmp: Path) -> tuple[list[str], list[Path], str]:
    data = _dataset(tmp / "data")
    mask = data / "masks" / "s2.png"
    ids = np.asarray(Image.open(mask)).copy()
    ids[:20, :20] = 100
    Image.fromarray(ids).save(mask)
    args = [*TRAIN, "--data", str(data), "--out", str(tmp / "run")]
    return args, [data], f"{mask}: class ids 100 are not among 0..6 and 255"


def _pretrained_file(write: Callable[[Path], object]) -> Callable[..., tuple]:
    def case(tmp: Path) -> tuple[list[str], list[Path], str]:
        data = _dataset(tmp / "data")
        weights = tmp / "weights.pt"
        write(weights)
        args = [*TRAIN, "--data", str(data), "--out", str(tmp / "run"), "--pretrained", weights]
        return [str(a) for a in args], [data, weights], str(weights)

    return case


def _export_option(*options: str) -> Callable[[Path], tuple[list[str], list[Path], str]]:
    def case(tmp: Path) -> tuple[list[str], list[Path], str]:
        checkpoint = _checkpoint(tmp / "run" / "best.pt")
        (tmp / "calib").mkdir()
        return ["export", str(checkpoint), *options], [tmp / "run"], options[0]

    return case


CASES: dict[str, Callable[[Path], tuple[list[str], list[Path], str]]] = {
    # issue 26: bounded work, numbers and options, each refused before the work
    "export zip bomb": _export_case(_zip_bomb),
    "pretrained zip bomb": _pretrained_file(_zip_bomb),
    "resume zip bomb": lambda tmp: _bad_resume(tmp, _zip_bomb),
    "export non-finite weights": _export_case(_non_finite),
    "pretrained non-finite weights": _pretrained_file(_non_finite),
    "export --tolerance -1": _export_option("--tolerance", "-1"),
    "export --tolerance nan": _export_option("--tolerance", "nan"),
    "export --tolerance inf": _export_option("--tolerance", "inf"),
    "export --tolerance 0": _export_option("--tolerance", "0"),
    "export --calibration of no image": lambda tmp: _calibration_case(tmp, b""),
    "export --calibration of an unreadable image": lambda tmp: _calibration_case(tmp, b"no"),
    "resume epoch -100": _resume_epoch(-100),
    "resume epoch 10^15": _resume_epoch(10**15),
    "resume epoch text": _resume_epoch("3"),
    "mask with class id 100": _bad_class_id,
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
    "scale_min above scale_max": _set_case("scale_min=3", "scale_min"),
    "scale_min=0": _set_case("scale_min=0", "scale_min"),
    "rotate_deg=200": _set_case("rotate_deg=200", "rotate_deg"),
    "ema_decay=1": _set_case("ema_decay=1", "ema_decay must be in [0, 1), got 1.0"),
    "ema_decay=-0.5": _set_case("ema_decay=-0.5", "ema_decay must be in [0, 1), got -0.5"),
    "pretrained not a checkpoint": _pretrained_case,
}


def _calibration_case(tmp: Path, image: bytes) -> tuple[list[str], list[Path], str]:
    checkpoint = _checkpoint(tmp / "run" / "best.pt")
    calibration = tmp / "calib"
    calibration.mkdir()
    if image:
        (calibration / "frame.png").write_bytes(image)
    args = ["export", str(checkpoint), "--quantize", "int8", "--calibration", str(calibration)]
    return args, [tmp / "run", calibration], str(calibration)


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_refused_in_one_line(name: str, tmp_path: Path, refused) -> None:
    args, inputs, named = CASES[name](tmp_path)
    checkpoint = tmp_path / "run" / "best.pt"
    args = [a.replace("{checkpoint}", str(checkpoint)) for a in args]
    refused(args, inputs, named)
    assert not (tmp_path / "run" / "pwned").exists()  # the payload ran nothing
    written = {p.name for p in (tmp_path / "run").glob("*")} - {"best.pt", "last.pt"}
    assert not {n for n in written if n.endswith((".onnx", ".json", ".part"))}  # nothing began


def test_the_non_finite_tensors_are_named(tmp_path: Path, refused) -> None:
    checkpoint = _non_finite(tmp_path / "best.pt")
    line = refused(["export", checkpoint], [checkpoint], "non-finite values (NaN or infinity)")
    first, second = list(build_model(TrainConfig(model="segformer", input_size=64)).state_dict())[
        :2
    ]
    assert f"{first} (" in line and f"{second} (1 of" in line
    assert "differs from PyTorch" not in line


def test_a_zip_bomb_is_refused_before_it_inflates(tmp_path: Path) -> None:
    """The check reads the zip directory only: refusing 200 MB allocates none of it."""
    import resource

    from mafs_tools.errors import CheckpointError
    from training.models.checkpoints import read_state_dict

    bomb = _zip_bomb(tmp_path / "bomb.pt")
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(CheckpointError, match="inflates 191 MiB from"):
        read_state_dict(bomb)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 100_000  # KiB


def test_train_quiet_shows_no_progress_bar(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    from mafs_tools.cli.main import main

    data = _dataset(tmp_path / "data")
    args = [*TRAIN, "--set", "stages.1.epochs=0", "--set", "stages.0.batch_size=4"]
    assert main([*args, "--data", str(data), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    captured = capfd.readouterr()
    assert "batch/s" not in captured.err and "epoch 1/1" not in captured.err
    assert captured.err.strip() == ""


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
