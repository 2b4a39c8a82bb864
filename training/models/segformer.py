"""SegFormer-B0: the MiT-b0 encoder and the all-MLP decoder (the paper's UAV segmenter).

Module names follow Hugging Face ``transformers`` (``SegformerForSemanticSegmentation``):
``segformer.encoder.patch_embeddings.<i>.proj``, ``segformer.encoder.block.<i>.<j>.
attention.self.query`` ... ``decode_head.linear_fuse``, so the ``nvidia/mit-b0``
checkpoint (safetensors or .bin, by path) loads with no key mapping
(``training/models/checkpoints.py``). :data:`PAPER_MIT_B0` is the numerics of the paper's released model (the
bubbliiiing segformer-pytorch code); ``training/models/checkpoints.py`` maps its keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from training.models.input_scaling import UnitRangeInput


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
    block_norm_eps: float = 1e-5
    """LayerNorm epsilon inside the transformer blocks and after each stage."""
    decoder_bn_eps: float = 1e-5
    decoder_bn_momentum: float = 0.1
    align_corners: bool = False
    """Corner alignment of the final upsampling of the logits to the input size."""
    unit_range_input: bool = False
    """The weights expect ``x / 255`` rather than ImageNet-normalised input (the model
    converts the mafs input itself, see :class:`~training.models.input_scaling.UnitRangeInput`)."""


PAPER_MIT_B0 = MiTConfig(
    block_norm_eps=1e-6,
    decoder_bn_eps=1e-3,
    decoder_bn_momentum=0.03,
    align_corners=True,
    unit_range_input=True,
)
"""SegFormer-B0 as the paper's code builds it (bubbliiiing segformer-pytorch, ``phi="b0"``):
LayerNorm eps 1e-6 in the blocks and stage norms, decoder BatchNorm eps 1e-3 / momentum
0.03, logits upsampled with ``align_corners=True``, input scaled to [0, 1] only."""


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
        self,
        hidden: int,
        heads: int,
        sr_ratio: int,
        mlp_ratio: int,
        drop_path: float,
        norm_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        self.layer_norm_1 = nn.LayerNorm(hidden, eps=norm_eps)
        self.attention = Attention(hidden, heads, sr_ratio)
        self.drop_path = DropPath(drop_path)
        self.layer_norm_2 = nn.LayerNorm(hidden, eps=norm_eps)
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
                        config.block_norm_eps,
                    )
                    for j in range(config.depths[i])
                )
            )
            self.layer_norm.append(nn.LayerNorm(hidden, eps=config.block_norm_eps))
            start += config.depths[i]
            channels = hidden

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        outputs = []
        for embed, blocks, norm in zip(
            self.patch_embeddings, self.block, self.layer_norm, strict=True
        ):
            x, height, width = embed(x)
            for layer in blocks.children():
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
        self.batch_norm = nn.BatchNorm2d(
            hidden, eps=config.decoder_bn_eps, momentum=config.decoder_bn_momentum
        )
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
        self.input_scaling = UnitRangeInput() if self.config.unit_range_input else nn.Identity()
        self.segformer = SegformerModel(self.config)
        self.decode_head = DecodeHead(self.config, num_classes)
        self.apply(_init_weights)
        # The classifier starts near zero (mmsegmentation's conv_seg: normal, std 0.01):
        # uniform class scores, a loss of about ln(classes), no early saturation.
        nn.init.normal_(self.decode_head.classifier.weight, 0.0, 0.01)

    @property
    def encoder(self) -> nn.Module:
        return self.segformer

    def encoder_parameters(self) -> list[nn.Parameter]:
        return list(self.segformer.parameters())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits = self.decode_head(self.segformer(self.input_scaling(x)))
        return F.interpolate(
            logits, size=x.shape[-2:], mode="bilinear", align_corners=self.config.align_corners
        )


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
