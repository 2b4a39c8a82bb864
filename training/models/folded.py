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
"""

from __future__ import annotations

from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from training.models.segformer import MLP, DecodeHead, SegFormer


class FoldedDecodeHead(nn.Module):
    """``sum_i up(M_i f_i) + c``, ReLU, classifier: the eval-mode decode head, folded."""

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
            conv = nn.Conv2d(mlp.proj.in_features, hidden, 1, bias=False)
            conv.weight.data = (part @ mlp.proj.weight)[:, :, None, None]
            bias = bias + part @ mlp.proj.bias
            self.stages.append(conv)
        self.bias = nn.Parameter(bias[None, :, None, None])
        self.classifier = head.classifier

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        size = features[0].shape[-2:]
        x = self.stages[0](features[0]) + self.bias
        for feature, conv in zip(features[1:], self.stages[1:], strict=True):
            x = x + F.interpolate(conv(feature), size=size, mode="bilinear", align_corners=False)
        return self.classifier(torch.relu(x))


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
        logits = self.decode_head(self.segformer(self.input_scaling(x)))
        return F.interpolate(
            logits, size=x.shape[-2:], mode="bilinear", align_corners=self.align_corners
        )


def inference_graph(model: nn.Module) -> nn.Module:
    """The module to export for ``model``: SegFormer folded, anything else as it is."""
    return FoldedSegFormer(model) if isinstance(model, SegFormer) else model
