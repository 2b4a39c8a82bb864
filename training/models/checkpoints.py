"""Weights files in the layouts mafs meets, detected from their key names and mapped onto
the mafs models.

Layouts (:attr:`WeightsFile.layout`):

- ``mafs``: a mafs training checkpoint (``best.pt``/``last.pt``, the state dict under
  ``"model"`` beside the ``"config"``), or a bare mafs U-Net state dict (``encoder.features.N``,
  ``up4.block...``, ``head``).
- ``huggingface``: SegFormer keys as in ``transformers`` (``segformer.encoder.
  patch_embeddings.0...``, ``decode_head.classifier``): ``nvidia/mit-b0`` or a fine-tuned
  ``SegformerForSemanticSegmentation``. The mafs SegFormer uses the same names.
- ``torchvision``: ImageNet VGG16 (``features.N``; the classifier is ignored), the U-Net
  encoder only.
- ``paper``: the paper's released models, in the layout of the bubbliiiing code.
  SegFormer-B0 (segformer-pytorch, every key in ``docs/paper-code.md``): ``backbone.
  patch_embedN`` / ``blockN.j`` / ``normN`` (mafs: ``segformer.encoder.patch_embeddings.N-1``
  / ``block.N-1.j`` / ``layer_norm.N-1``), attention ``q`` and ``kv`` (``kv.weight`` stacks
  the key rows on top of the value rows, as the code splits them), the head ``linear_c1..4``,
  ``linear_fuse.conv`` + ``linear_fuse.bn`` and ``linear_pred``. U-Net (unet-pytorch, VGG
  backbone): ``vgg.features.N`` (torchvision's indices), ``up_concat{1..4}.conv{1,2}`` and
  ``final``. Such weights load into the ``variant: paper`` models
  (:data:`~training.models.segformer.PAPER_MIT_B0`,
  :class:`~training.models.unet_vgg16.PaperUNetVGG16`), which compute what that code does.

``.pth``/``.pt``/``.bin`` files are read with ``torch.load(weights_only=True)`` (no pickled
code runs), ``.safetensors`` with safetensors. A key the layout does not explain, or a key
the model needs and the file lacks, is an error naming them.
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mafs_tools.dataset.archive import check_zip_sizes
from mafs_tools.dataset.atomic import atomic_write_bytes
from mafs_tools.errors import CheckpointError, ConfigError, InputError, MissingFileError

LAYOUT_DESCRIPTIONS = {
    "mafs": "mafs",
    "huggingface": "Hugging Face transformers (the mafs SegFormer's own names)",
    "torchvision": "torchvision VGG16 (encoder only)",
    "paper": "the paper's (bubbliiiing {code})",
}

Target = Callable[[re.Match[str]], str]


def _stage(group: str) -> Callable[[re.Match[str]], str]:
    return lambda m: str(int(m.group(group)) - 1)


_PAPER_BLOCK_PARTS = {
    "norm1": "layer_norm_1",
    "norm2": "layer_norm_2",
    "attn.q": "attention.self.query",
    "attn.sr": "attention.self.sr",
    "attn.norm": "attention.self.layer_norm",
    "attn.proj": "attention.output.dense",
    "mlp.fc1": "mlp.dense1",
    "mlp.fc2": "mlp.dense2",
    "mlp.dwconv.dwconv": "mlp.dwconv.dwconv",
}

_PAPER_SEGFORMER_RULES: list[tuple[re.Pattern[str], Target]] = [
    (
        re.compile(r"backbone\.patch_embed(?P<s>[1-4])\.proj\.(?P<p>weight|bias)"),
        lambda m: f"segformer.encoder.patch_embeddings.{_stage('s')(m)}.proj.{m['p']}",
    ),
    (
        re.compile(r"backbone\.patch_embed(?P<s>[1-4])\.norm\.(?P<p>weight|bias)"),
        lambda m: f"segformer.encoder.patch_embeddings.{_stage('s')(m)}.layer_norm.{m['p']}",
    ),
    (
        re.compile(
            r"backbone\.block(?P<s>[1-4])\.(?P<j>\d+)\.(?P<part>"
            + "|".join(re.escape(k) for k in _PAPER_BLOCK_PARTS)
            + r")\.(?P<p>weight|bias)"
        ),
        lambda m: (
            f"segformer.encoder.block.{_stage('s')(m)}.{m['j']}."
            f"{_PAPER_BLOCK_PARTS[m['part']]}.{m['p']}"
        ),
    ),
    (
        re.compile(r"backbone\.block(?P<s>[1-4])\.(?P<j>\d+)\.attn\.kv\.(?P<p>weight|bias)"),
        lambda m: f"segformer.encoder.block.{_stage('s')(m)}.{m['j']}.attention.self.{{}}.{m['p']}",
    ),
    (
        re.compile(r"backbone\.norm(?P<s>[1-4])\.(?P<p>weight|bias)"),
        lambda m: f"segformer.encoder.layer_norm.{_stage('s')(m)}.{m['p']}",
    ),
    (
        re.compile(r"decode_head\.linear_c(?P<s>[1-4])\.proj\.(?P<p>weight|bias)"),
        lambda m: f"decode_head.linear_c.{_stage('s')(m)}.proj.{m['p']}",
    ),
    (
        re.compile(r"decode_head\.linear_fuse\.conv\.weight"),
        lambda m: "decode_head.linear_fuse.weight",
    ),
    (
        re.compile(
            r"decode_head\.linear_fuse\.bn\.(?P<p>weight|bias|running_mean|running_var|num_batches_tracked)"
        ),
        lambda m: f"decode_head.batch_norm.{m['p']}",
    ),
    (
        re.compile(r"decode_head\.linear_pred\.(?P<p>weight|bias)"),
        lambda m: f"decode_head.classifier.{m['p']}",
    ),
]
"""Paper SegFormer key -> mafs key. A target with ``{}`` is the fused ``kv`` projection:
its first half of rows goes to ``key``, the second to ``value``."""

_PAPER_UNET_RULES: list[tuple[re.Pattern[str], Target]] = [
    (
        re.compile(r"vgg\.features\.(?P<i>\d+)\.(?P<p>weight|bias)"),
        lambda m: f"encoder.features.{m['i']}.{m['p']}",
    ),
    (
        re.compile(r"up_concat(?P<u>[1-4])\.conv(?P<c>[12])\.(?P<p>weight|bias)"),
        lambda m: f"up{m['u']}.conv{m['c']}.{m['p']}",
    ),
    (re.compile(r"final\.(?P<p>weight|bias)"), lambda m: f"head.{m['p']}"),
]
"""Paper U-Net key -> :class:`~training.models.unet_vgg16.PaperUNetVGG16` key."""

_CLASSIFIER_KEYS = {
    ("segformer", "paper"): "decode_head.linear_pred.weight",
    ("segformer", "huggingface"): "decode_head.classifier.weight",
    ("segformer", "mafs"): "decode_head.classifier.weight",
    ("unet", "paper"): "final.weight",
    ("unet", "mafs"): "head.weight",
}


@dataclass(frozen=True)
class WeightsFile:
    """A weights file, read and recognised: which model it is for and in which layout."""

    path: Path
    kind: str
    """``segformer`` or ``unet``."""
    layout: str
    """``mafs``, ``huggingface``, ``torchvision`` or ``paper`` (see the module docstring)."""
    state: dict[str, torch.Tensor]
    """The tensors under the file's own names."""
    config: dict[str, Any] | None = None
    """The training config of a mafs checkpoint."""
    validation: dict[str, Any] | None = None
    """A mafs checkpoint's best validation (``epoch``, ``miou``, ``class_iou``,
    ``confusion_matrix``), unchecked: the model card validates what it keeps."""

    @property
    def variant(self) -> str:
        """The model variant these weights need: ``paper`` or ``mafs``."""
        if self.layout == "paper":
            return "paper"
        if self.config is None and self.kind == "unet" and "up1.conv1.weight" in self.state:
            return "paper"  # a bare state dict of mafs's PaperUNetVGG16
        return str((self.config or {}).get("variant", "mafs"))

    @property
    def num_classes(self) -> int | None:
        """Output classes, from the classifier's shape (None for an encoder-only file)."""
        key = _CLASSIFIER_KEYS.get((self.kind, self.layout))
        if key is None or key not in self.state:
            return None
        return int(self.state[key].shape[0])

    def describe(self) -> str:
        code = "segformer-pytorch" if self.kind == "segformer" else "unet-pytorch"
        layout = LAYOUT_DESCRIPTIONS[self.layout].format(code=code)
        classes = f", {self.num_classes} classes" if self.num_classes is not None else ""
        model = "SegFormer-B0" if self.kind == "segformer" else "VGG16 U-Net"
        return f"{layout} layout, {model}{classes}, {len(self.state)} tensors"


MAX_WEIGHTS_BYTES = 2 << 30
"""Most bytes a weights file may inflate to (the paper's VGG16 U-Net is ~100 MB, a training
checkpoint with its optimiser state ~3x that): checked on the zip records before loading."""


def read_state_dict(
    path: str | Path,
) -> tuple[dict[str, torch.Tensor], dict[str, Any] | None, dict[str, Any] | None]:
    """The tensors of a weights file and, for a mafs training checkpoint, its config and
    its best validation.

    ``.safetensors`` is read with safetensors, anything else with
    ``torch.load(weights_only=True)``; a ``{"state_dict": ...}`` wrapper is unwrapped.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "weights file")
    if path.suffix == ".safetensors":
        from safetensors import SafetensorError
        from safetensors.torch import load_file

        try:
            return load_file(str(path)), None, None
        except (SafetensorError, OSError) as exc:
            raise CheckpointError(f"{path}: not a readable safetensors file ({exc})") from None
    obj = _torch_load(path, "cpu", "not a weights file torch can read safely (weights_only)")
    config = validation = None
    if isinstance(obj, dict) and isinstance(obj.get("model"), dict) and "config" in obj:
        config = obj["config"] if isinstance(obj["config"], dict) else None
        validation = obj.get("validation") if isinstance(obj.get("validation"), dict) else None
        obj = obj["model"]
    elif isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not obj:
        raise CheckpointError(f"{path}: expected a state dict (a mapping of names to tensors)")
    bad = [str(k) for k, v in obj.items() if not (isinstance(k, str) and torch.is_tensor(v))]
    if bad:
        raise CheckpointError(f"{path}: entries that are not named tensors: {', '.join(bad[:3])}")
    check_finite(obj, path)
    return obj, config, validation


def _torch_load(path: Path, map_location: str | torch.device, refusal: str) -> Any:
    """``torch.load(weights_only=True)`` of ``path`` (tensors and plain values only: a
    crafted file cannot run code), its zip records sized first; any failure is one
    :class:`CheckpointError` line: ``path: refusal: the reason``."""
    check_zip_sizes(path, MAX_WEIGHTS_BYTES, CheckpointError)  # before anything inflates
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many kinds of error for a bad file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: {refusal}: {first[:200]}") from None


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The state dict of a mafs checkpoint, loaded with ``weights_only=True``: tensors and
    plain Python values only, so a crafted file cannot run code. Anything else (another
    pickle, random bytes, an empty or truncated file) is a one-line
    :class:`CheckpointError`."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "training checkpoint")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: empty file, not a mafs training checkpoint")
    state = _torch_load(path, map_location, "not a mafs training checkpoint (refused to load)")
    if not isinstance(state, dict) or not isinstance(state.get("config"), dict):
        raise CheckpointError(f"{path}: not a mafs training checkpoint (no config)")
    if not isinstance(state.get("model"), dict):
        raise CheckpointError(f"{path}: not a mafs training checkpoint (no model weights)")
    return state


def read_resume_checkpoint(
    path: Path,
    map_location: str | torch.device,
    config: dict[str, Any],
    total_epochs: int,
    complete: Callable[[dict[str, Any], str], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The checkpoint ``path`` (:func:`read_checkpoint`) that a run of ``config`` (its
    ``to_dict()``) resumes from: it must exist, hold that config and an epoch within the
    schedule's ``0..total_epochs``. ``complete``: (saved config, ``path``) -> the saved
    config with the keys it lacks at their defaults (:func:`training.config.completed`)."""
    if not path.is_file():
        raise InputError(f"{path}: no checkpoint to resume from")
    state = read_checkpoint(path, map_location)
    saved = state["config"]
    if complete is not None and isinstance(saved, dict):
        saved = complete(saved, str(path))
    if saved != config:
        raise ConfigError(f"{path}: was written with another config; resume with the same settings")
    epoch = state.get("epoch")
    if not isinstance(epoch, int) or isinstance(epoch, bool) or not 0 <= epoch <= total_epochs:
        raise CheckpointError(
            f"{path}: epoch {epoch!r} is not within this schedule's 0..{total_epochs} epochs; "
            "not a checkpoint of this run (delete it, or train without --resume)"
        )
    return state


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write a training checkpoint (``best.pt``, ``last.pt``) atomically."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def check_finite(state: dict[str, torch.Tensor], path: str | Path) -> None:
    """Refuse weights holding NaN or infinity (a diverged run, a damaged file), naming
    the tensors: an export or a fine-tuning of them would only spread the NaN."""
    bad = []
    for name, tensor in state.items():
        if tensor.is_floating_point() or tensor.is_complex():
            count = int((~torch.isfinite(tensor)).sum())
            if count:
                bad.append(f"{name} ({count} of {tensor.numel()})")
    if bad:
        more = f" and {len(bad) - 3} more" if len(bad) > 3 else ""
        raise CheckpointError(
            f"{path}: non-finite values (NaN or infinity) in {', '.join(bad[:3])}{more}: the "
            "weights are damaged (a diverged training run?); use an earlier checkpoint"
        )


def detect_layout(state: dict[str, torch.Tensor], source: str = "weights") -> tuple[str, str]:
    """(model kind, layout) of a state dict, from its key names."""
    keys = set(state)

    def has(prefix: str) -> bool:
        return any(k.startswith(prefix) for k in keys)

    if has("backbone.patch_embed1.") or has("backbone.block1."):
        return "segformer", "paper"
    if has("vgg.features.") and has("up_concat1."):
        return "unet", "paper"
    if has("segformer.encoder.") or has("encoder.patch_embeddings."):
        return "segformer", "huggingface"
    if has("encoder.features."):
        return "unet", "mafs"
    if "features.0.weight" in keys:
        return "unet", "torchvision"
    sample = ", ".join(sorted(keys)[:3])
    raise CheckpointError(
        f"{source}: unknown weights layout (keys such as {sample}); expected a mafs, Hugging "
        "Face, torchvision VGG16 or the paper's (bubbliiiing) SegFormer-B0 / U-Net state dict"
    )


def open_weights(path: str | Path) -> WeightsFile:
    """Read ``path`` and recognise its model and layout."""
    path = Path(path)
    state, config, validation = read_state_dict(path)
    if config is not None:
        kind = str(config.get("model", ""))
        if kind not in ("segformer", "unet"):
            raise CheckpointError(f"{path}: mafs checkpoint of unknown model {kind!r}")
        return WeightsFile(path, kind, "mafs", state, config, validation)
    kind, layout = detect_layout(state, str(path))
    if (
        kind == "segformer"
        and layout == "huggingface"
        and not any(k.startswith("segformer.") for k in state)
    ):
        state = {f"segformer.{k}": v for k, v in state.items()}  # a bare SegformerModel
    return WeightsFile(path, kind, layout, state, None)


def _apply_rules(
    state: dict[str, torch.Tensor], rules: list[tuple[re.Pattern[str], Target]]
) -> tuple[dict[str, torch.Tensor], list[str]]:
    mapped: dict[str, torch.Tensor] = {}
    unexplained: list[str] = []
    for key, tensor in state.items():
        for pattern, target in rules:
            match = pattern.fullmatch(key)
            if match is None:
                continue
            name = target(match)
            if "{}" in name:
                if tensor.shape[0] % 2:
                    raise CheckpointError(
                        f"{key}: {tuple(tensor.shape)} cannot split into key and value"
                    )
                half = tensor.shape[0] // 2
                mapped[name.format("key")] = tensor[:half].clone()
                mapped[name.format("value")] = tensor[half:].clone()
            else:
                mapped[name] = tensor
            break
        else:
            unexplained.append(key)
    return mapped, unexplained


def to_mafs_names(weights: WeightsFile) -> tuple[dict[str, torch.Tensor], list[str]]:
    """The tensors under mafs names, and the file's keys its layout does not explain."""
    if weights.layout == "paper":
        rules = _PAPER_SEGFORMER_RULES if weights.kind == "segformer" else _PAPER_UNET_RULES
        return _apply_rules(weights.state, rules)
    if weights.layout == "torchvision":
        features = {
            f"encoder.{k}": v for k, v in weights.state.items() if k.startswith("features.")
        }
        return features, [k for k in weights.state if not k.startswith("features.")]
    return dict(weights.state), []


@dataclass(frozen=True)
class LoadReport:
    """What loading a weights file into a model did."""

    weights: WeightsFile
    loaded: tuple[str, ...]
    """Model keys filled from the file."""
    kept: tuple[str, ...]
    """Model keys left as initialised (an encoder-only file, or another class count)."""
    ignored: tuple[str, ...]
    """File keys not used (e.g. the torchvision classifier)."""

    def summary(self) -> str:
        kept = f", {len(self.kept)} kept as initialised" if self.kept else ""
        return f"{self.weights.path}: {self.weights.describe()}; loaded {len(self.loaded)} tensors{kept}"


def _short(keys: list[str]) -> str:
    return ", ".join(keys[:3]) + (f" and {len(keys) - 3} more" if len(keys) > 3 else "")


def load_weights(
    model: nn.Module, weights: WeightsFile, kind: str, complete: bool = False
) -> LoadReport:
    """Load ``weights`` into ``model`` (a ``kind`` model of the matching variant).

    ``complete``: every model tensor must come from the file (export of a finished model).
    Otherwise (``--pretrained``) the encoder must be complete, the rest loads where the
    shapes match (a different class count keeps its new classifier) and keys the model
    does not have (an ImageNet classifier) are ignored and reported. A file in the
    paper's layout must always map onto every key of the model, none missing or unexpected.
    """
    source = f"{weights.path} ({weights.describe()})"
    if weights.kind != kind:
        raise CheckpointError(f"{source}: weights for a {weights.kind}, not a {kind}")
    own = model.state_dict()
    mapped, unexplained = to_mafs_names(weights)
    unexpected = sorted(unexplained + [k for k in mapped if k not in own])
    missing = sorted(k for k in own if k not in mapped)
    encoder_missing = [k for k in missing if k.startswith(("segformer.", "encoder."))]
    wrong = sorted(
        f"{k} {tuple(mapped[k].shape)} (model {tuple(own[k].shape)})"
        for k in own
        if k in mapped and mapped[k].shape != own[k].shape
    )
    every_key = complete or weights.layout == "paper"
    problems = []
    if unexpected and every_key:
        problems.append(f"unexpected keys {_short(unexpected)}")
    if missing if every_key else encoder_missing:
        problems.append(f"missing keys {_short(missing if every_key else encoder_missing)}")
    wrong_encoder = [w for w in wrong if w.startswith(("segformer.", "encoder."))]
    if wrong if complete else wrong_encoder:
        problems.append(f"wrong shapes {_short(wrong if complete else wrong_encoder)}")
    if problems:
        raise CheckpointError(f"{source}: does not fit the mafs {kind}: {'; '.join(problems)}")
    loadable = {k: v for k, v in mapped.items() if k in own and v.shape == own[k].shape}
    model.load_state_dict(loadable, strict=False)
    return LoadReport(
        weights,
        tuple(sorted(loadable)),
        tuple(k for k in own if k not in loadable),
        tuple(unexpected),
    )
