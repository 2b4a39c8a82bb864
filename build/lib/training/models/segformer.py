"""SegFormer-B0: the MiT-b0 encoder and the all-MLP decoder (the paper's UAV segmenter).

Module names follow Hugging Face ``transformers`` (``SegformerForSemanticSegmentation``):
``segformer.encoder.patch_embeddings.<i>.proj``, ``segformer.encoder.block.<i>.<j>.
attention.self.query`` ... ``decode_head.linear_fuse``, so the ``nvidia/mit-b0``
checkpoint (safetensors or .bin, by path) loads with :func:`load_hf_weights` and no
key mapping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class MiTConfig:
    """MiT-b0: depths 2-2-2-2, widths 32-64-160-256."""

    hidden_sizes: tuple[int, ...] = (32, 64, 160, 256)
    depths: tuple[int, ...] = (2, 2, 2, 2)
    num_heads: tuple[int, ...] = (1, 2, 5, 8)
    sr_ratios: tuple[int, ...] = (8, 4, 2, 1)
    patch_sizes: tuple[int, ...] = (7, 3, 3, 3)
    strides: tuple[int, ...] = (4, 2, 2, 2)
    mlp_ratio: int = 4
    decoder_hidden_size: int = 256
    drop_path_rate: float = 0.1


class OverlapPatchEmbeddings(nn.Module):
    def __init__(self, patch_size: int, stride: int, channels: int, hidden: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(
            channels, hidden, kernel_size=patch_size, stride=stride, padding=patch_size // 2
        )
        self.layer_norm = nn.LayerNorm(hidden)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, int, int]:
        x = self.proj(x)
        _, _, height, width = x.shape
        x = x.flatten(2).transpose(1, 2)
        return self.layer_norm(x), height, width


class EfficientSelfAttention(nn.Module):
    """Multi-head attention whose keys and values come from a sequence shrunk by ``sr``."""

    def __init__(self, hidden: int, heads: int, sr_ratio: int) -> None:
        super().__init__()
        self.heads = heads
        self.query = nn.Linear(hidden, hidden)
        self.key = nn.Linear(hidden, hidden)
        self.value = nn.Linear(hidden, hidden)
        self.sr_ratio = sr_ratio
        if sr_ratio > 1:
            self.sr = nn.Conv2d(hidden, hidden, kernel_size=sr_ratio, stride=sr_ratio)
            self.layer_norm = nn.LayerNorm(hidden)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        return x.view(b, n, self.heads, c // self.heads).transpose(1, 2)

    def forward(self, x: torch.Tensor, height: int, width: int) -> torch.Tensor:
        b, n, c = x.shape
        query = self._split(self.query(x))
        if self.sr_ratio > 1:
            reduced = x.transpose(1, 2).reshape(b, c, height, width)
            reduced = self.sr(reduced).reshape(b, c, -1).transpose(1, 2)
            reduced = self.layer_norm(reduced)
        else:
            reduced = x
        key = self._split(self.key(reduced))
        value = self._split(self.value(reduced))
        out = F.scaled_dot_product_attention(query, key, value)
        return out.transpose(1, 2).reshape(b, n, c)


class SelfOutput(nn.Module):
    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.dense = nn.Linear(hidden, hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dense(x)


class Attention(nn.Module):
    def __init__(self, hidden: int, heads: int, sr_ratio: int) -> None:
        super().__init__()
        self.self = EfficientSelfAttention(hidden, heads, sr_ratio)
        self.output = SelfOutput(hidden)

    def forward(self, x: torch.Tensor, height: int, width: int) -> torch.Tensor:
        return self.output(self.self(x, height, width))


class DWConv(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dwconv = nn.Conv2d(dim, dim, 3, 1, 1, bias=True, groups=dim)

    def forward(self, x: torch.Tensor, height: int, width: int) -> torch.Tensor:
        b, _, c = x.shape
        x = self.dwconv(x.transpose(1, 2).reshape(b, c, height, width))
        return x.flatten(2).transpose(1, 2)


class MixFFN(nn.Module):
    def __init__(self, hidden: int, inner: int) -> None:
        super().__init__()
        self.dense1 = nn.Linear(hidden, inner)
        self.dwconv = DWConv(inner)
        self.dense2 = nn.Linear(inner, hidden)

    def forward(self, x: torch.Tensor, height: int, width: int) -> torch.Tensor:
        return self.dense2(F.gelu(self.dwconv(self.dense1(x), height, width)))


class DropPath(nn.Module):
    """Stochastic depth: drops the residual branch per sample while training."""

    def __init__(self, rate: float) -> None:
        super().__init__()
        self.rate = rate

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.rate == 0:
            return x
        keep = 1 - self.rate
        mask = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(keep)
        return x * mask / keep


class Layer(nn.Module):
    def __init__(
        self, hidden: int, heads: int, sr_ratio: int, mlp_ratio: int, drop_path: float
    ) -> None:
        super().__init__()
        self.layer_norm_1 = nn.LayerNorm(hidden)
        self.attention = Attention(hidden, heads, sr_ratio)
        self.drop_path = DropPath(drop_path)
        self.layer_norm_2 = nn.LayerNorm(hidden)
        self.mlp = MixFFN(hidden, hidden * mlp_ratio)

    def forward(self, x: torch.Tensor, height: int, width: int) -> torch.Tensor:
        x = x + self.drop_path(self.attention(self.layer_norm_1(x), height, width))
        return x + self.drop_path(self.mlp(self.layer_norm_2(x), height, width))


class MiTEncoder(nn.Module):
    def __init__(self, config: MiTConfig) -> None:
        super().__init__()
        rates = torch.linspace(0, config.drop_path_rate, sum(config.depths)).tolist()
        channels = 3
        self.patch_embeddings = nn.ModuleList()
        self.block = nn.ModuleList()
        self.layer_norm = nn.ModuleList()
        start = 0
        for i, hidden in enumerate(config.hidden_sizes):
            self.patch_embeddings.append(
                OverlapPatchEmbeddings(config.patch_sizes[i], config.strides[i], channels, hidden)
            )
            self.block.append(
                nn.ModuleList(
                    Layer(
                        hidden,
                        config.num_heads[i],
                        config.sr_ratios[i],
                        config.mlp_ratio,
                        rates[start + j],
                    )
                    for j in range(config.depths[i])
                )
            )
            self.layer_norm.append(nn.LayerNorm(hidden))
            start += config.depths[i]
            channels = hidden

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        outputs = []
        for embed, blocks, norm in zip(
            self.patch_embeddings, self.block, self.layer_norm, strict=True
        ):
            x, height, width = embed(x)
            for layer in blocks:
                x = layer(x, height, width)
            x = norm(x)
            x = x.transpose(1, 2).reshape(x.shape[0], -1, height, width)
            outputs.append(x)
        return outputs


class SegformerModel(nn.Module):
    def __init__(self, config: MiTConfig) -> None:
        super().__init__()
        self.encoder = MiTEncoder(config)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        return self.encoder(x)


class MLP(nn.Module):
    def __init__(self, input_dim: int, hidden: int) -> None:
        super().__init__()
        self.proj = nn.Linear(input_dim, hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x.flatten(2).transpose(1, 2))


class DecodeHead(nn.Module):
    """All-MLP decoder: project each stage to 256 channels, upsample to 1/4, fuse, classify."""

    def __init__(self, config: MiTConfig, num_classes: int) -> None:
        super().__init__()
        hidden = config.decoder_hidden_size
        self.linear_c = nn.ModuleList(MLP(dim, hidden) for dim in config.hidden_sizes)
        self.linear_fuse = nn.Conv2d(hidden * len(config.hidden_sizes), hidden, 1, bias=False)
        self.batch_norm = nn.BatchNorm2d(hidden)
        self.activation = nn.ReLU()
        self.dropout = nn.Dropout(0.1)
        self.classifier = nn.Conv2d(hidden, num_classes, 1)

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        size = features[0].shape[-2:]
        projected = []
        for feature, mlp in zip(features, self.linear_c, strict=True):
            b, _, h, w = feature.shape
            x = mlp(feature).transpose(1, 2).reshape(b, -1, h, w)
            projected.append(F.interpolate(x, size=size, mode="bilinear", align_corners=False))
        x = self.linear_fuse(torch.cat(projected[::-1], dim=1))
        return self.classifier(self.dropout(self.activation(self.batch_norm(x))))


class SegFormer(nn.Module):
    """(N, 3, H, W) normalised RGB -> (N, classes, H, W) logits (decoded at 1/4, upsampled)."""

    def __init__(self, num_classes: int = 7, config: MiTConfig | None = None) -> None:
        super().__init__()
        self.config = config or MiTConfig()
        self.segformer = SegformerModel(self.config)
        self.decode_head = DecodeHead(self.config, num_classes)
        self.apply(_init_weights)

    @property
    def encoder(self) -> nn.Module:
        return self.segformer

    def encoder_parameters(self) -> list[nn.Parameter]:
        return list(self.segformer.parameters())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits = self.decode_head(self.segformer(x))
        return F.interpolate(logits, size=x.shape[-2:], mode="bilinear", align_corners=False)


def _init_weights(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.trunc_normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.Conv2d):
        fan_out = (
            module.kernel_size[0] * module.kernel_size[1] * module.out_channels // module.groups
        )
        nn.init.normal_(module.weight, 0, math.sqrt(2.0 / fan_out))
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


def read_checkpoint(path: str | Path) -> dict[str, torch.Tensor]:
    """A state dict from ``.safetensors`` or a torch ``.bin``/``.pt`` file."""
    path = Path(path)
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    state = torch.load(path, map_location="cpu", weights_only=True)
    return state.get("state_dict", state)


def load_hf_weights(model: SegFormer, path: str | Path) -> tuple[list[str], list[str]]:
    """Load a Hugging Face SegFormer/MiT checkpoint (``nvidia/mit-b0`` or a fine-tuned
    ``SegformerForSemanticSegmentation``). Encoder keys must all be present; decoder keys
    load when their shapes match (a different class count keeps the new classifier).
    Returns (loaded decoder keys, ignored keys)."""
    state = read_checkpoint(path)
    if any(k.startswith("encoder.") for k in state) and not any(
        k.startswith("segformer.") for k in state
    ):
        state = {f"segformer.{k}": v for k, v in state.items()}  # a bare SegformerModel
    own = model.state_dict()
    encoder_keys = [k for k in own if k.startswith("segformer.")]
    missing = [k for k in encoder_keys if k not in state]
    if missing:
        raise ValueError(
            f"{path}: not a MiT-b0 checkpoint: {len(missing)} encoder keys missing, e.g. {missing[:3]}"
        )
    loadable = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(loadable, strict=False)
    decoder = sorted(k for k in loadable if k.startswith("decode_head."))
    ignored = sorted(set(state) - set(loadable))
    return decoder, ignored
