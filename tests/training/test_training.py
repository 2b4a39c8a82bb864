from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from mafs_tools.cli.main import main
from mafs_tools.errors import CheckpointError, ConfigError
from training.config import StageConfig, TrainConfig, load_config
from training.losses import segmentation_loss
from training.models import SegFormer, UNetVGG16
from training.models.checkpoints import load_weights, open_weights
from training.trainer import Trainer, set_encoder_frozen

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning", "ignore::DeprecationWarning")

TORCHVISION_VGG16_KEYS = [
    *(
        f"features.{i}.{p}"
        for i in (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28)
        for p in ("weight", "bias")
    ),
    *(f"classifier.{i}.{p}" for i in (0, 3, 6) for p in ("weight", "bias")),
]
"""The keys of torchvision's vgg16().state_dict() (configuration D, no batch norm)."""
TORCHVISION_VGG16_BN_CONVS = (0, 3, 7, 10, 14, 17, 20, 24, 27, 30, 34, 37, 40)

HF_MIT_B0_SAMPLE = [
    "segformer.encoder.patch_embeddings.0.proj.weight",
    "segformer.encoder.patch_embeddings.0.layer_norm.bias",
    "segformer.encoder.patch_embeddings.3.proj.weight",
    "segformer.encoder.block.0.0.layer_norm_1.weight",
    "segformer.encoder.block.0.0.attention.self.query.weight",
    "segformer.encoder.block.0.0.attention.self.key.bias",
    "segformer.encoder.block.0.0.attention.self.value.weight",
    "segformer.encoder.block.0.0.attention.self.sr.weight",
    "segformer.encoder.block.0.0.attention.self.layer_norm.weight",
    "segformer.encoder.block.0.0.attention.output.dense.weight",
    "segformer.encoder.block.0.1.layer_norm_2.bias",
    "segformer.encoder.block.1.1.mlp.dense1.weight",
    "segformer.encoder.block.2.0.mlp.dwconv.dwconv.weight",
    "segformer.encoder.block.3.1.mlp.dense2.bias",
    "segformer.encoder.layer_norm.3.weight",
    "decode_head.linear_c.0.proj.weight",
    "decode_head.linear_c.3.proj.bias",
    "decode_head.linear_fuse.weight",
    "decode_head.batch_norm.running_mean",
    "decode_head.classifier.weight",
]
"""Keys of Hugging Face's SegformerForSemanticSegmentation for nvidia/mit-b0 (typed from
transformers' modeling_segformer naming)."""


def _batch(size: int = 64, n: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return torch.randn(n, 3, size, size, generator=g), torch.randint(
        0, 7, (n, size, size), generator=g
    )


@pytest.mark.parametrize(
    "factory", [lambda: SegFormer(7), lambda: UNetVGG16(7)], ids=["segformer", "unet"]
)
def test_one_step_changes_the_loss(factory) -> None:
    torch.manual_seed(0)
    model = factory()
    images, masks = _batch()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    model.train()
    before = segmentation_loss(model(images), masks)
    before.backward()
    optimizer.step()
    model.eval()
    with torch.no_grad():
        after_eval = segmentation_loss(model(images), masks)
    assert torch.isfinite(before) and torch.isfinite(after_eval)
    assert abs(float(after_eval) - float(before)) > 1e-4
    assert model(images).shape == (2, 7, 64, 64)


def test_torchvision_vgg16_state_dicts_load(tmp_path: Path) -> None:
    model = UNetVGG16(7)
    shapes = {
        f"features.{k.split('.', 2)[2]}": v.shape
        for k, v in model.state_dict().items()
        if k.startswith("encoder.features.")
    }
    assert sorted(shapes) == sorted(k for k in TORCHVISION_VGG16_KEYS if k.startswith("features."))
    state = {
        k: torch.randn(shapes[k]) if k in shapes else torch.randn(10, 10)
        for k in TORCHVISION_VGG16_KEYS
    }
    torch.save(state, tmp_path / "vgg16.pth")
    weights = open_weights(tmp_path / "vgg16.pth")
    assert (weights.kind, weights.layout) == ("unet", "torchvision")
    report = load_weights(model, weights, "unet")
    assert list(report.ignored) == sorted(
        k for k in TORCHVISION_VGG16_KEYS if k.startswith("classifier.")
    )
    assert torch.equal(model.encoder.features[28].weight, state["features.28.weight"])
    bn = UNetVGG16(7, batch_norm=True)
    convs = [i for i, m in enumerate(bn.encoder.features) if isinstance(m, torch.nn.Conv2d)]
    assert tuple(convs) == TORCHVISION_VGG16_BN_CONVS
    torch.save({"features.0.weight": torch.zeros(1)}, tmp_path / "bad.pth")
    with pytest.raises(CheckpointError, match=r"missing keys encoder\.features\.0\.bias"):
        load_weights(model, open_weights(tmp_path / "bad.pth"), "unet")


@pytest.mark.parametrize("suffix", [".safetensors", ".bin"])
def test_hugging_face_mit_b0_checkpoints_load(tmp_path: Path, suffix: str) -> None:
    from safetensors.torch import save_file

    model = SegFormer(7)
    own = model.state_dict()
    assert all(k in own for k in HF_MIT_B0_SAMPLE)
    assert sum(p.numel() for p in model.segformer.parameters()) == pytest.approx(
        3.32e6, rel=0.01
    )  # MiT-b0
    # An ImageNet checkpoint: the encoder, plus a 1000-class classifier we do not use.
    state = {k: torch.randn_like(v.float()) for k, v in own.items() if k.startswith("segformer.")}
    state["classifier.weight"] = torch.randn(1000, 256)
    path = tmp_path / f"mit-b0{suffix}"
    if suffix == ".safetensors":
        save_file(state, str(path))
    else:
        torch.save(state, path)
    weights = open_weights(path)
    assert (weights.kind, weights.layout) == ("segformer", "huggingface")
    report = load_weights(model, weights, "segformer")
    assert report.ignored == ("classifier.weight",)
    assert not [k for k in report.loaded if k.startswith("decode_head.")]
    key = "segformer.encoder.block.2.0.mlp.dwconv.dwconv.weight"
    assert torch.equal(model.state_dict()[key], state[key])
    del state[key]
    save_file(state, str(tmp_path / "partial.safetensors"))
    with pytest.raises(CheckpointError, match=r"missing keys segformer\.encoder\.block\.2\.0\.mlp"):
        load_weights(model, open_weights(tmp_path / "partial.safetensors"), "segformer")


def test_frozen_stage_keeps_encoder_weights_and_batchnorm_statistics(
    paper_route: Path, tmp_path: Path
) -> None:
    config = TrainConfig(
        model="unet",
        batch_norm=True,
        input_size=64,
        stages=[StageConfig("frozen", 1, 4, True)],
        class_weights=False,
    )
    trainer = Trainer(config, paper_route, tmp_path / "run", device="cpu")
    encoder_before = {k: v.clone() for k, v in trainer.model.encoder.state_dict().items()}
    decoder_before = {k: v.clone() for k, v in trainer.model.up0.state_dict().items()}
    trainer.fit()
    for key, value in trainer.model.encoder.state_dict().items():
        assert torch.equal(value, encoder_before[key]), key  # weights and running stats
    assert any(
        not torch.equal(v, decoder_before[k]) for k, v in trainer.model.up0.state_dict().items()
    )
    trainer.model.train()
    set_encoder_frozen(trainer.model, False)
    assert all(p.requires_grad for p in trainer.model.encoder.parameters())


def _tiny(stages: list[StageConfig]) -> TrainConfig:
    return TrainConfig(
        model="segformer", input_size=64, stages=stages, lr=1e-3, val_every=1, seed=3
    )


def test_resume_continues_exactly(paper_route: Path, tmp_path: Path) -> None:
    stages = [StageConfig("frozen", 1, 8, True), StageConfig("unfrozen", 2, 8, False)]
    straight = Trainer(_tiny(stages), paper_route, tmp_path / "a", device="cpu")
    straight.fit()
    interrupted = Trainer(_tiny(stages), paper_route, tmp_path / "b", device="cpu")
    interrupted.fit(stop_after=2)
    resumed = Trainer(_tiny(stages), paper_route, tmp_path / "b", device="cpu")
    resumed.resume(tmp_path / "b" / "last.pt")
    assert resumed.epoch == 2
    resumed.fit()
    for (key, a), b in zip(
        straight.model.state_dict().items(), resumed.model.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b), key
    losses = [r["train_loss"] for r in straight.history]
    assert losses == [r["train_loss"] for r in resumed.history]
    assert all(np.isfinite(losses))


def test_a_checkpoint_of_an_earlier_mafs_resumes_with_the_new_keys_at_their_defaults(
    paper_route: Path, tmp_path: Path
) -> None:
    """A ``last.pt`` whose config lacks a key added since (here ``ema_decay``, as every
    checkpoint written before it had) resumes when the new key is at its default, and is
    refused when the run sets it otherwise."""
    stages = [StageConfig("unfrozen", 2, 8, False)]
    interrupted = Trainer(_tiny(stages), paper_route, tmp_path / "b", device="cpu")
    interrupted.fit(stop_after=1)
    last = tmp_path / "b" / "last.pt"
    state = torch.load(last, weights_only=True)
    del state["config"]["ema_decay"]
    torch.save(state, last)
    resumed = Trainer(_tiny(stages), paper_route, tmp_path / "b", device="cpu")
    resumed.resume(last)
    assert resumed.epoch == 1
    other = Trainer(
        replace(_tiny(stages), ema_decay=0.9), paper_route, tmp_path / "c", device="cpu"
    )
    with pytest.raises(ConfigError, match="another config"):
        other.resume(last)


def test_cli_trains_both_stages_and_gets_better(paper_route: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    stages = (
        "[{name: frozen, epochs: 2, batch_size: 8, freeze_encoder: true},"
        " {name: unfrozen, epochs: 4, batch_size: 4}]"
    )
    args = [
        "train",
        "segformer",
        "--data",
        str(paper_route),
        "--out",
        str(out),
        "--set",
        "input_size=96",
    ]
    assert (
        main([*args, "--set", f"stages={stages}", "--set", "lr=1e-3", "--set", "val_every=1"]) == 0
    )
    log = (out / "log.csv").read_text().splitlines()
    assert (
        len(log) == 7 and log[1].split(",")[1] == "frozen" and log[-1].split(",")[1] == "unfrozen"
    )
    mious = [float(line.split(",")[4]) for line in log[1:]]
    assert max(mious[-2:]) > mious[0] + 0.05, mious
    state = torch.load(out / "best.pt", weights_only=True)
    assert set(state) >= {"model", "optimizer", "scheduler", "scaler", "epoch", "config"}
    assert "random initialisation" in capsys.readouterr().err


def test_the_cpu_recipe_is_installed_and_named(tmp_path: Path, capsys) -> None:
    """``--recipe cpu`` reads the installed segformer_b0_cpu.yaml (a from-scratch schedule:
    no pretrained file, one unfrozen stage); a model without one, or with --config too, is
    refused in one line."""
    cpu = load_config(None, model="segformer", recipe="cpu")
    assert cpu.pretrained is None and cpu.workers == 0 and cpu.input_size < 512
    assert [s.freeze_encoder for s in cpu.stages] == [False] and cpu.scale_max < 2.0
    data = ["--data", str(tmp_path), "--out", str(tmp_path / "run")]
    assert main(["train", "segformer", "--recipe", "cpu", *data, "--show-config"]) == 0
    shown = capsys.readouterr().out
    assert re.search(rf"input_size: +{cpu.input_size} +# segformer_b0_cpu.yaml", shown)
    assert main(["train", "unet", "--recipe", "cpu", *data]) == 2
    assert "no 'cpu' recipe for unet" in capsys.readouterr().err
    config = tmp_path / "c.yaml"
    config.write_text("model: segformer\n")
    assert main(["train", "segformer", "--recipe", "cpu", "--config", str(config), *data]) == 2


def test_paper_configs_reproduce_the_paper() -> None:
    seg = load_config(None, model="segformer")
    assert seg.input_size == 512 and seg.lr == 1e-4 and seg.weight_decay == 1e-2
    assert [(s.epochs, s.batch_size, s.freeze_encoder) for s in seg.stages] == [
        (50, 32, True),
        (200, 8, False),
    ]
    unet = load_config(None, model="unet")
    assert unet.input_size == 256 and unet.model == "unet"
    assert load_config(None, ["stages.1.epochs=3"], model="segformer").stages[1].epochs == 3


def test_export_parity_and_segment(paper_route: Path, tmp_path: Path, capsys) -> None:
    import shutil

    from mafs_tools.dataset import RouteDir

    config = _tiny([StageConfig("unfrozen", 1, 8, False)])
    Trainer(config, paper_route, tmp_path / "run", device="cpu").fit()
    checkpoint = tmp_path / "run" / "best.pt"
    for fmt, suffix in (("onnx", ".onnx"), ("torchscript", ".torchscript.pt")):
        assert main(["export", str(checkpoint), "--format", fmt]) == 0
        assert "output equals PyTorch within" in capsys.readouterr().out
        meta = json.loads((tmp_path / "run" / f"best{suffix}.json").read_text())
        assert meta["max_abs_difference"] < 1e-4 and meta["input_size"] == [64, 64]
    route = tmp_path / "route"
    shutil.copytree(paper_route, route)
    shutil.rmtree(route / "route" / "labels")
    assert main(["segment", str(tmp_path / "run" / "best.onnx"), str(route)]) == 0
    r = RouteDir.open(route)
    assert r.read_frame_labels(0).shape == r.read_frame(0).shape[:2]
    # A whole map, in overlapping tiles, with ONNX and TorchScript agreeing.
    assert (
        main(
            [
                "segment",
                str(tmp_path / "run" / "best.onnx"),
                str(route / "map"),
                "--out",
                str(tmp_path / "o1"),
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "segment",
                str(tmp_path / "run" / "best.torchscript.pt"),
                str(route / "map"),
                "--out",
                str(tmp_path / "o2"),
            ]
        )
        == 0
    )
    import cv2

    a = cv2.imread(str(tmp_path / "o1" / "label.png"), cv2.IMREAD_UNCHANGED)
    b = cv2.imread(str(tmp_path / "o2" / "label.png"), cv2.IMREAD_UNCHANGED)
    assert a.shape == r.map.read_labels().shape and np.mean(a == b) > 0.999


def test_trains_on_a_converted_annotation_dataset(tmp_path: Path) -> None:
    from PIL import Image

    folder = tmp_path / "photos"
    (folder / "label").mkdir(parents=True)
    (folder / "label" / "labels.txt").write_text("1 roof 230 120 60\n2 road 90 90 90\n")
    rng = np.random.default_rng(0)
    for i in range(3):
        Image.fromarray(rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)).save(
            folder / f"p{i}.jpg"
        )
        Image.fromarray(rng.integers(0, 3, (64, 64), dtype=np.uint8)).save(
            folder / "label" / f"p{i}.png"
        )
    assert main(["annotations", "convert", str(folder), "--out", str(tmp_path / "dataset")]) == 0
    splits = json.loads((tmp_path / "dataset" / "splits.json").read_text())
    assert len(splits["train"]) + len(splits["val"]) == 3
    config = TrainConfig(
        model="unet",
        input_size=64,
        stages=[StageConfig("unfrozen", 1, 2, False)],
        class_weights=True,
    )
    result = Trainer(config, tmp_path / "dataset", tmp_path / "run", device="cpu").fit()
    assert result["epochs"] == 1 and (tmp_path / "run" / "best.pt").is_file()


def test_gradient_accumulation_and_focal_loss(paper_route: Path, tmp_path: Path) -> None:
    """A stage batch larger than the device batch accumulates: same number of optimizer
    steps as an unsplit batch."""
    config = TrainConfig(
        model="segformer",
        input_size=64,
        stages=[StageConfig("s", 1, 8, False)],
        max_device_batch=2,
        loss="focal+dice",
    )
    trainer = Trainer(config, paper_route, tmp_path / "acc", device="cpu")
    result = trainer.fit()
    steps = math.ceil(len(trainer.train_set) / 8)
    assert trainer.scheduler.last_epoch == steps
    assert np.isfinite(result["history"][0]["train_loss"])


@pytest.mark.slow
@pytest.mark.parametrize("model", ["segformer", "unet"])
def test_ddp_training_with_torchrun_covers_both_stages(
    model: str, paper_route: Path, tmp_path: Path
) -> None:
    """Two CPU processes (gloo) under torchrun with the two-stage schedule: the frozen stage
    and the unfrozen one both train (the DDP wrapper follows requires_grad), rank 0 writes
    the run and is the only one to report it."""
    import subprocess
    import sys

    out = tmp_path / "ddp"
    stages = (
        "[{name: frozen, epochs: 1, batch_size: 4, freeze_encoder: true},"
        " {name: unfrozen, epochs: 1, batch_size: 4}]"
    )
    command = [
        sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "-m", "mafs_tools.cli.main",
        "train", model, "--data", str(paper_route), "--out", str(out), "--set", "input_size=64",
        "--set", f"stages={stages}", "--set", "sync_bn=true", "--device", "cpu",
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    log = (out / "log.csv").read_text().splitlines()
    assert [line.split(",")[1] for line in log[1:]] == ["frozen", "unfrozen"]
    assert done.stdout.count("best validation mIoU") == 1 and "-1.0000" not in done.stdout
    state = torch.load(out / "last.pt", weights_only=True)
    assert state["epoch"] == 2 and state["best"] >= 0


def test_model_card_carries_the_validation_that_localize_reads(
    paper_route: Path, tmp_path: Path
) -> None:
    """The CPU recipe at toy size: training keeps the best epoch's confusion matrix; export
    puts it on the model card; ``localize --model`` weighs SWA's classes by it
    (metrics.json records the weights)."""
    from localization.measurement.swa import ChannelConfusion
    from mafs_tools.confusion import segmentation_scores
    from mafs_tools.modelcard import read_model_card

    toy = ["input_size=64", "stages.0.epochs=2", "stages.0.batch_size=8", "val_every=1"]
    config = load_config(None, toy, model="segformer", recipe="cpu")
    Trainer(config, paper_route, tmp_path / "run").fit()
    state = torch.load(tmp_path / "run" / "best.pt", weights_only=True)
    assert main(["export", str(tmp_path / "run" / "best.pt"), "--format", "onnx"]) == 0
    card = read_model_card(tmp_path / "run" / "best.onnx")
    assert card.validation is not None and card.validation.epoch == state["validation"]["epoch"]
    matrix = np.asarray(card.validation.confusion_matrix)
    assert matrix.shape == (7, 7) and matrix.sum() > 0
    scores = segmentation_scores(matrix)
    assert card.validation.miou == pytest.approx(scores.miou) == pytest.approx(state["best"])
    out = tmp_path / "localize"
    args = ["localize", str(paper_route), "--model", str(tmp_path / "run" / "best.onnx")]
    args += ["--out", str(out), "--particles", "500", "--max-frames", "2", "--quiet"]
    assert main([*args, "--no-plots", "--altitude-range", "150-250"]) == 0
    weights = json.loads((out / "metrics.json").read_text())["semantic_weights"]
    expected = ChannelConfusion.from_uav_matrix(matrix).class_weights()
    assert weights == {c.name.lower(): pytest.approx(w, abs=1e-4) for c, w in expected.items()}
    assert min(weights.values()) < max(weights.values())
    assert main([*args, "--out", str(tmp_path / "fixed"), "--no-plots", "--altitude-range",
                 "150-250", "--set", "localize.semantic_weights=fixed"]) == 0  # fmt: skip
    assert "semantic_weights" not in json.loads((tmp_path / "fixed" / "metrics.json").read_text())
    _segmented_route_carries_the_confusion(paper_route, tmp_path, expected)


def _masks_weights(route: Path, out: Path) -> dict[str, float] | None:
    """``localize --masks`` on two frames of ``route``: the semantic weights it records."""
    args = ["localize", str(route), "--masks", "--out", str(out), "--particles", "500"]
    args += ["--max-frames", "2", "--quiet", "--no-plots", "--altitude-range", "150-250"]
    assert main(args) == 0
    weights: dict[str, float] | None = json.loads((out / "metrics.json").read_text()).get(
        "semantic_weights"
    )
    return weights


def _segmented_route_carries_the_confusion(
    route: Path, tmp_path: Path, expected: dict[Any, float]
) -> None:
    """``mafs segment`` puts the card's validation beside the masks (labels/confusion.json,
    in the manifest); ``localize --masks`` weighs by it; a model without one removes it,
    and the run is today's again."""
    import shutil
    from dataclasses import replace

    from mafs_tools.modelcard import read_model_card, write_model_card

    copy = tmp_path / "route"
    shutil.copytree(route, copy)
    assert _masks_weights(copy, tmp_path / "before") is None
    model = tmp_path / "run" / "best.onnx"
    assert main(["segment", str(model), str(copy), "--force"]) == 0
    confusion = copy / "route" / "labels" / "confusion.json"
    assert json.loads(confusion.read_text()) == read_model_card(model).validation.to_json()  # type: ignore[union-attr]
    assert main(["check", str(copy)]) == 0
    weights = _masks_weights(copy, tmp_path / "masks")
    assert weights == {c.name.lower(): pytest.approx(w, abs=1e-4) for c, w in expected.items()}
    write_model_card(model, replace(read_model_card(model), validation=None))
    assert main(["segment", str(model), str(copy), "--force"]) == 0
    assert not confusion.exists() and main(["check", str(copy)]) == 0
    assert _masks_weights(copy, tmp_path / "after") is None
