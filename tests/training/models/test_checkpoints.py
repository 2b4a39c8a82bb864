"""The paper's released SegFormer-B0 and U-Net (bubbliiiing layouts) load into mafs models
and export to ONNX. The state dicts are built here from the documented key lists
(tests/data/paper/), with random values of the exact shapes."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from mafs_tools.cli.main import main
from mafs_tools.errors import CheckpointError
from mafs_tools.modelcard import card_path
from training.config import TrainConfig
from training.models import PaperUNetVGG16, SegFormer
from training.models.checkpoints import load_weights, open_weights
from training.models.factory import build_model_with_report, with_pretrained_variant
from training.models.segformer import PAPER_MIT_B0

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning", "ignore::DeprecationWarning")

DATA = Path(__file__).resolve().parents[2] / "data" / "paper"


def documented_state(name: str, seed: int = 0) -> dict[str, torch.Tensor]:
    """A state dict with every key of ``DATA/name`` and random values of its shape."""
    generator = torch.Generator().manual_seed(seed)
    state: dict[str, torch.Tensor] = {}
    for line in (DATA / name).read_text().splitlines():
        key, shape_text = line.split(" ", 1)
        shape = tuple(int(n) for n in re.findall(r"\d+", shape_text))
        if key.endswith("num_batches_tracked"):
            state[key] = torch.tensor(1234)
        elif key.endswith("running_var"):
            state[key] = torch.rand(shape, generator=generator) + 0.5
        else:  # unit-variance activations: weights scaled by 1/sqrt(fan-in)
            fan_in = int(np.prod(shape[1:])) if len(shape) > 1 else 100
            state[key] = torch.randn(shape, generator=generator) / fan_in**0.5
    return state


@pytest.fixture(scope="module")
def paper_segformer(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    state = documented_state("segformer_b0_keys.txt")
    assert len(state) == 192
    assert sum(v.numel() for v in state.values()) == 3_716_456
    path = tmp_path_factory.mktemp("paper") / "best_epoch_weights.pth"
    torch.save(state, path)
    return path, state


def test_paper_segformer_every_tensor_lands_where_it_should(paper_segformer) -> None:
    path, state = paper_segformer
    weights = open_weights(path)
    assert (weights.kind, weights.layout, weights.variant) == ("segformer", "paper", "paper")
    assert weights.num_classes == 7
    assert "paper's (bubbliiiing segformer-pytorch) layout" in weights.describe()
    model = SegFormer(7, PAPER_MIT_B0)
    report = load_weights(model, weights, "segformer")
    own = model.state_dict()
    assert len(report.loaded) == len(own) == 192 + 16  # each kv becomes key + value
    assert report.kept == () and report.ignored == ()
    # kv.weight (2C, C): the first C rows are the key projection, the next C the value.
    for stage, j in ((1, 0), (3, 1), (4, 1)):
        kv_w = state[f"backbone.block{stage}.{j}.attn.kv.weight"]
        kv_b = state[f"backbone.block{stage}.{j}.attn.kv.bias"]
        c = kv_w.shape[1]
        prefix = f"segformer.encoder.block.{stage - 1}.{j}.attention.self"
        assert torch.equal(own[f"{prefix}.key.weight"], kv_w[:c])
        assert torch.equal(own[f"{prefix}.value.weight"], kv_w[c:])
        assert torch.equal(own[f"{prefix}.key.bias"], kv_b[:c])
        assert torch.equal(own[f"{prefix}.value.bias"], kv_b[c:])
        assert torch.equal(
            own[f"{prefix}.query.weight"], state[f"backbone.block{stage}.{j}.attn.q.weight"]
        )
    pairs = {
        "backbone.patch_embed1.proj.weight": "segformer.encoder.patch_embeddings.0.proj.weight",
        "backbone.patch_embed4.norm.bias": "segformer.encoder.patch_embeddings.3.layer_norm.bias",
        "backbone.block2.1.norm1.weight": "segformer.encoder.block.1.1.layer_norm_1.weight",
        "backbone.block3.0.norm2.bias": "segformer.encoder.block.2.0.layer_norm_2.bias",
        "backbone.block1.0.attn.sr.weight": "segformer.encoder.block.0.0.attention.self.sr.weight",
        "backbone.block2.0.attn.norm.weight": "segformer.encoder.block.1.0.attention.self.layer_norm.weight",
        "backbone.block4.1.attn.proj.bias": "segformer.encoder.block.3.1.attention.output.dense.bias",
        "backbone.block1.1.mlp.fc1.weight": "segformer.encoder.block.0.1.mlp.dense1.weight",
        "backbone.block3.1.mlp.dwconv.dwconv.weight": "segformer.encoder.block.2.1.mlp.dwconv.dwconv.weight",
        "backbone.block4.0.mlp.fc2.bias": "segformer.encoder.block.3.0.mlp.dense2.bias",
        "backbone.norm3.weight": "segformer.encoder.layer_norm.2.weight",
        "decode_head.linear_c1.proj.weight": "decode_head.linear_c.0.proj.weight",
        "decode_head.linear_c4.proj.bias": "decode_head.linear_c.3.proj.bias",
        "decode_head.linear_fuse.conv.weight": "decode_head.linear_fuse.weight",
        "decode_head.linear_fuse.bn.running_var": "decode_head.batch_norm.running_var",
        "decode_head.linear_fuse.bn.num_batches_tracked": "decode_head.batch_norm.num_batches_tracked",
        "decode_head.linear_pred.weight": "decode_head.classifier.weight",
        "decode_head.linear_pred.bias": "decode_head.classifier.bias",
    }  # fmt: skip
    for theirs, ours in pairs.items():
        assert torch.equal(own[ours], state[theirs]), theirs
    # Every value of the file is somewhere in the model, exactly once.
    assert sum(v.numel() for v in own.values()) == sum(v.numel() for v in state.values())


def test_paper_variant_computes_what_the_paper_code_does(paper_segformer) -> None:
    """The paper variant's numerics: LayerNorm eps 1e-6 in the blocks, BatchNorm eps 1e-3,
    logits upsampled with align_corners=True, and x/255 input (mafs input converted)."""
    model = SegFormer(7, PAPER_MIT_B0)
    load_weights(model, open_weights(paper_segformer[0]), "segformer")
    model.eval()
    assert model.segformer.encoder.block[0][0].layer_norm_1.eps == 1e-6
    assert model.segformer.encoder.layer_norm[3].eps == 1e-6
    assert model.segformer.encoder.patch_embeddings[0].layer_norm.eps == 1e-5
    assert model.decode_head.batch_norm.eps == 1e-3
    image = torch.rand(1, 3, 64, 96, generator=torch.Generator().manual_seed(3))
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    with torch.no_grad():
        out = model((image - mean) / std)
        features = model.segformer(image)  # the paper's input: x / 255
        logits = model.decode_head(features)
        expected = torch.nn.functional.interpolate(
            logits, size=(64, 96), mode="bilinear", align_corners=True
        )
    assert torch.allclose(out, expected, atol=1e-4)


def test_unknown_and_missing_keys_name_them(paper_segformer, tmp_path: Path) -> None:
    state = paper_segformer[1]
    broken = dict(state)
    del broken["backbone.block2.1.attn.kv.weight"]
    broken["backbone.block2.1.attn.qkv.weight"] = torch.zeros(192, 64)
    torch.save(broken, tmp_path / "broken.pth")
    with pytest.raises(CheckpointError) as error:
        load_weights(SegFormer(7, PAPER_MIT_B0), open_weights(tmp_path / "broken.pth"), "segformer")
    message = str(error.value)
    assert "\n" not in message and str(tmp_path / "broken.pth") in message
    assert "unexpected keys backbone.block2.1.attn.qkv.weight" in message
    assert "missing keys segformer.encoder.block.1.1.attention.self.key.weight" in message
    assert "segformer.encoder.block.1.1.attention.self.value.weight" in message
    torch.save({"conv.weight": torch.zeros(3)}, tmp_path / "other.pth")
    with pytest.raises(
        CheckpointError, match=r"unknown weights layout \(keys such as conv\.weight"
    ):
        open_weights(tmp_path / "other.pth")
    (tmp_path / "pickled.pth").write_bytes(b"\x80\x04\x95not a pickle")
    with pytest.raises(CheckpointError, match="weights_only"):
        open_weights(tmp_path / "pickled.pth")


def test_paper_segformer_as_safetensors_and_state_dict_wrapper(paper_segformer, tmp_path) -> None:
    from safetensors.torch import save_file

    _path, state = paper_segformer
    save_file(state, str(tmp_path / "paper.safetensors"))
    torch.save({"state_dict": state}, tmp_path / "wrapped.pt")
    for name in ("paper.safetensors", "wrapped.pt"):
        model = SegFormer(7, PAPER_MIT_B0)
        load_weights(model, open_weights(tmp_path / name), "segformer")
        assert torch.equal(
            model.state_dict()["decode_head.classifier.weight"],
            state["decode_head.linear_pred.weight"],
        )


def test_pretrained_paper_weights_select_the_paper_variant(paper_segformer) -> None:
    path, state = paper_segformer
    config = with_pretrained_variant(TrainConfig(model="segformer", pretrained=str(path)))
    assert config.variant == "paper"
    model, report = build_model_with_report(config)
    assert report is not None and report.weights.layout == "paper"
    assert torch.equal(
        model.state_dict()["segformer.encoder.layer_norm.0.bias"], state["backbone.norm1.bias"]
    )
    # Another class count keeps a new classifier; the encoder still loads.
    model, report = build_model_with_report(
        TrainConfig(model="segformer", pretrained=str(path), variant="paper", num_classes=4)
    )
    assert report is not None
    assert set(report.kept) == {"decode_head.classifier.weight", "decode_head.classifier.bias"}


def _run_onnx(path: Path, batch: np.ndarray) -> np.ndarray:
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(None, {session.get_inputs()[0].name: batch})[0]


def test_paper_segformer_exports_to_onnx(paper_segformer, tmp_path: Path, capsys) -> None:
    path = paper_segformer[0]
    target = tmp_path / "paper_segformer.onnx"
    assert main(["export", str(path), "--format", "onnx", "--out", str(target)]) == 0
    out = capsys.readouterr().out
    assert "the paper's (bubbliiiing segformer-pytorch) layout, SegFormer-B0, 7 classes" in out
    meta = json.loads(card_path(target).read_text())
    assert (meta["model"], meta["num_classes"]) == ("segformer", 7)
    assert meta["max_abs_difference"] < 1e-4
    model = SegFormer(7, PAPER_MIT_B0)
    load_weights(model, open_weights(path), "segformer")
    batch = np.random.default_rng(0).normal(size=(1, 3, 128, 160)).astype(np.float32)
    with torch.no_grad():
        expected = model.eval()(torch.from_numpy(batch)).numpy()
    got = _run_onnx(target, batch)
    assert got.shape == (1, 7, 128, 160)
    assert np.abs(got - expected).max() < 1e-3
    # The export's second output: its own class ids (values checked in test_folded.py).
    import onnxruntime as ort

    session = ort.InferenceSession(str(target), providers=["CPUExecutionProvider"])
    logits, labels = session.run(["logits", "labels"], {"image": batch})
    assert labels.dtype == np.uint8 and labels.shape == (1, 128, 160)
    assert np.array_equal(labels, np.argmax(logits, axis=1))


@pytest.fixture(scope="module")
def paper_unet(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    state = documented_state("unet_vgg16_keys.txt", seed=1)
    assert len(state) == 44
    path = tmp_path_factory.mktemp("paper") / "unet_best_epoch_weights.pth"
    torch.save(state, path)
    return path, state


def test_paper_unet_every_tensor_lands_where_it_should(paper_unet) -> None:
    path, state = paper_unet
    weights = open_weights(path)
    assert (weights.kind, weights.layout, weights.num_classes) == ("unet", "paper", 7)
    model = PaperUNetVGG16(7)
    report = load_weights(model, weights, "unet")
    own = model.state_dict()
    assert len(report.loaded) == len(own) == 44 and report.kept == ()
    for i in (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28):
        assert torch.equal(own[f"encoder.features.{i}.weight"], state[f"vgg.features.{i}.weight"])
        assert torch.equal(own[f"encoder.features.{i}.bias"], state[f"vgg.features.{i}.bias"])
    for u in (1, 2, 3, 4):
        for c in (1, 2):
            for p in ("weight", "bias"):
                assert torch.equal(own[f"up{u}.conv{c}.{p}"], state[f"up_concat{u}.conv{c}.{p}"])
    assert torch.equal(own["head.weight"], state["final.weight"])
    # The decoder computes what the paper's does: [skip, up(x)] then conv-ReLU twice.
    model.eval()
    image = torch.rand(1, 3, 32, 48, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        skips = model.encoder(image)
        up = torch.nn.functional.interpolate(
            skips[4], scale_factor=2, mode="bilinear", align_corners=True
        )
        x = torch.cat([skips[3], up], dim=1)
        x = torch.relu(
            torch.nn.functional.conv2d(
                x, state["up_concat4.conv1.weight"], state["up_concat4.conv1.bias"], padding=1
            )
        )
        x = torch.relu(
            torch.nn.functional.conv2d(
                x, state["up_concat4.conv2.weight"], state["up_concat4.conv2.bias"], padding=1
            )
        )
        assert torch.allclose(model.up4(skips[3], skips[4]), x, atol=1e-5)  # fmt: skip


def test_paper_unet_errors_and_onnx_export(paper_unet, tmp_path: Path, capsys) -> None:
    path, state = paper_unet
    broken = {k: v for k, v in state.items() if not k.startswith("up_concat2.conv2.")}
    broken["up_concat5.conv1.weight"] = torch.zeros(1)
    torch.save(broken, tmp_path / "broken.pth")
    with pytest.raises(CheckpointError) as error:
        load_weights(PaperUNetVGG16(7), open_weights(tmp_path / "broken.pth"), "unet")
    message = str(error.value)
    assert "unexpected keys up_concat5.conv1.weight" in message
    assert "missing keys up2.conv2.bias, up2.conv2.weight" in message
    torch.save(PaperUNetVGG16(7).state_dict(), tmp_path / "ours.pt")  # mafs names, paper variant
    assert open_weights(tmp_path / "ours.pt").variant == "paper"
    with pytest.raises(CheckpointError, match="weights for a unet, not a segformer"):
        load_weights(SegFormer(7), open_weights(path), "segformer")
    target = tmp_path / "paper_unet.onnx"
    assert main(["export", str(path), "--format", "onnx", "--out", str(target)]) == 0
    assert "the paper's (bubbliiiing unet-pytorch) layout, VGG16 U-Net, 7 classes" in (
        capsys.readouterr().out
    )
    meta = json.loads(card_path(target).read_text())
    assert (meta["model"], meta["num_classes"]) == ("unet", 7)
    model = PaperUNetVGG16(7)
    load_weights(model, open_weights(path), "unet")
    batch = np.random.default_rng(1).normal(size=(2, 3, 64, 96)).astype(np.float32)
    with torch.no_grad():
        expected = model.eval()(torch.from_numpy(batch)).numpy()
    got = _run_onnx(target, batch)
    assert got.shape == (2, 7, 64, 96)
    assert np.abs(got - expected).max() < 1e-3 * max(1.0, float(np.abs(expected).max()))


def test_cli_train_pretrained_reports_the_layout(
    paper_segformer, paper_route: Path, tmp_path, capsys
) -> None:
    path = paper_segformer[0]
    out = tmp_path / "run"
    args = ["train", "segformer", "--data", str(paper_route), "--out", str(out)]
    args += ["--pretrained", str(path), "--set", "stages.0.epochs=0", "--set", "stages.1.epochs=0"]
    assert main([*args, "--set", "input_size=64", "--device", "cpu"]) == 0
    err = capsys.readouterr().err
    assert f"mafs: {path}: the paper's (bubbliiiing segformer-pytorch) layout" in err
    assert "loaded 208 tensors" in err and "no --pretrained" not in err
    saved = (out / "config.yaml").read_text()
    assert "variant: paper" in saved and f"pretrained: {path}" in saved
    assert main([*args[:-2], "--pretrained", str(tmp_path / "missing.pth")]) == 2
    assert "missing.pth" in capsys.readouterr().err
