"""An inference-only SegFormer whose decode head is folded into fewer, smaller operations.

The all-MLP head projects each encoder stage i to 256 channels (a per-pixel linear map
``A_i``), upsamples them to 1/4 resolution, concatenates the four (1,024 channels at
128 x 128 for a 512 x 512 frame), fuses them with a 1 x 1 convolution ``W`` and a batch
norm. All of that is linear, and per-pixel linear maps commute with bilinear upsampling
(which also keeps constants), so in eval mode

    BN(W [up(A_i f_i + a_i)]_i) = sum_i up(M_i f_i) + c,   M_i = s W_i A_i,

with ``s`` the batch norm's scale, ``W_i`` the fuse weight's slice for stage i and ``c`` all
biases folded. Each stage is then one 1 x 1 convolution at its own resolution, and only
256 channels per stage are upsampled and added: no concatenation, no 1,024-channel fuse
convolution (about half of the model's multiply-adds at 512 x 512). The outputs equal the
original model's up to float32 rounding; ``mafs export`` checks them against PyTorch.

The encoder is the trained one, run in the layout ONNX Runtime is fast in: each Mix-FFN
works on (N, C, H, W) feature maps (its two linear layers as 1 x 1 convolutions around
the depthwise one), so only the C-channel block input and output are transposed between
tokens and maps, not the 4C-channel hidden maps. Every upsampling is by a constant
integer factor (inputs are multiples of 32), which ONNX Runtime runs in its blocked NCHWc
layout, and the stage-1 convolution adds the upsampled sum and applies the ReLU itself.
"""

from __future__ import annotations

from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from training.models.segformer import MLP, DecodeHead, Layer, MiTEncoder, SegFormer


class FoldedDecodeHead(nn.Module):
    """``sum_i up(M_i f_i) + c``, ReLU, classifier: the eval-mode decode head, folded
    (``c`` is the bias of the stage-1 convolution)."""

    def __init__(self, head: DecodeHead) -> None:
        super().__init__()
        hidden = head.linear_fuse.out_channels
        bn = head.batch_norm
        if bn.running_var is None or bn.running_mean is None:
            raise ValueError("the decode head's batch norm keeps no running statistics")
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        fuse = head.linear_fuse.weight[:, :, 0, 0] * scale[:, None]  # (hidden, 4 hidden)
        bias = bn.bias - scale * bn.running_mean
        stages = len(head.linear_c)
        self.stages = nn.ModuleList()
        for index, module in enumerate(head.linear_c):
            mlp = cast(MLP, module)
            # The head concatenates the stages in reverse order (deepest first).
            part = fuse[:, (stages - 1 - index) * hidden : (stages - index) * hidden]
            conv = nn.Conv2d(mlp.proj.in_features, hidden, 1, bias=index == 0)
            conv.weight.data = (part @ mlp.proj.weight)[:, :, None, None]
            bias = bias + part @ mlp.proj.bias
            self.stages.append(conv)
        # All biases go into the stage-1 convolution, which adds the upsampled stages.
        cast(nn.Conv2d, self.stages[0]).bias = nn.Parameter(bias)
        self.classifier = head.classifier

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        """Stage maps (N, C_i, H / 2^(i + 2), W / 2^(i + 2)) -> (N, classes, H / 4, W / 4)."""
        upsampled = [
            F.interpolate(conv(feature), scale_factor=float(2**level), mode="bilinear")
            for level, (feature, conv) in enumerate(zip(features, self.stages, strict=True))
            if level > 0
        ]
        x = upsampled[0]
        for other in upsampled[1:]:
            x = x + other
        return self.classifier(torch.relu(self.stages[0](features[0]) + x))


def _mix_ffn_nchw(layer: Layer, x: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """``x + mlp(layer_norm_2(x))`` of (N, H W, C) tokens, the MLP run on feature maps."""
    mlp = layer.mlp
    batch, _, channels = x.shape
    y = layer.layer_norm_2(x).transpose(1, 2).reshape(batch, channels, height, width)
    y = F.conv2d(y, mlp.dense1.weight[:, :, None, None], mlp.dense1.bias)
    y = F.gelu(mlp.dwconv.dwconv(y))
    y = F.conv2d(y, mlp.dense2.weight[:, :, None, None], mlp.dense2.bias)
    return x + y.flatten(2).transpose(1, 2)


def _encode(encoder: MiTEncoder, x: torch.Tensor) -> list[torch.Tensor]:
    """``encoder(x)`` in eval mode (no drop path), each Mix-FFN on feature maps."""
    outputs = []
    for embed, blocks, norm in zip(
        encoder.patch_embeddings, encoder.block, encoder.layer_norm, strict=True
    ):
        x, height, width = embed(x)
        for module in blocks.children():
            layer = cast(Layer, module)
            x = x + layer.attention(layer.layer_norm_1(x), height, width)
            x = _mix_ffn_nchw(layer, x, height, width)
        x = norm(x).transpose(1, 2).reshape(x.shape[0], -1, height, width)
        outputs.append(x)
    return outputs


class FoldedSegFormer(nn.Module):
    """The same (N, 3, H, W) -> (N, classes, H, W) logits as ``model`` in eval mode."""

    def __init__(self, model: SegFormer) -> None:
        super().__init__()
        self.segformer = model.segformer
        self.input_scaling = model.input_scaling
        self.align_corners = model.config.align_corners
        with torch.no_grad():
            self.decode_head = FoldedDecodeHead(model.decode_head)
        self.eval()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) with H and W multiples of 32 -> (N, classes, H, W) logits."""
        features = _encode(self.segformer.encoder, self.input_scaling(x))
        logits = self.decode_head(features)
        return F.interpolate(
            logits, scale_factor=4.0, mode="bilinear", align_corners=self.align_corners
        )


class WithLabels(nn.Module):
    """``model``'s (N, C, H, W) logits and their argmax over classes, (N, H, W) uint8 class
    ids (the first of equal maxima, as NumPy's argmax), both outputs of one ONNX graph:
    ONNX Runtime's ArgMax takes about a fifth of the time of NumPy's over the class axis."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.eval()  # an export restores this mode on every module it shares with ``model``

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.model(x)
        return logits, logits.argmax(dim=1).to(torch.uint8)


def inference_graph(model: nn.Module) -> nn.Module:
    """The module to export for ``model``: SegFormer folded, anything else as it is."""
    return FoldedSegFormer(model) if isinstance(model, SegFormer) else model
