"""U-Net with a VGG16 encoder (the paper's satellite-map segmenter).

The encoder is built exactly like torchvision's ``vgg16().features`` (or
``vgg16_bn().features``), so its parameters are named ``encoder.features.<i>.weight`` and
a state dict saved from torchvision loads into the encoder with no key missing
(``training/models/checkpoints.py``).

Two decoders: :class:`UNetVGG16` (transposed convolutions, BatchNorm, a centre block and
five up stages) and :class:`PaperUNetVGG16`, the decoder of the paper's satellite U-Net
(bubbliiiing unet-pytorch, VGG backbone): four stages that upsample bilinearly x2
(``align_corners=True``), concatenate the skip first, then two 3x3 convolutions with bias,
each followed by ReLU, and a 1x1 classifier at full resolution; it takes ``x / 255`` input
(converted from the mafs normalisation by its first layer). Assumption: the ReLU after each
decoder convolution is that of the code's current version (an early version had none;
the weights' names and shapes are the same either way).
"""

from __future__ import annotations

import torch
from torch import nn

from training.models.input_scaling import UnitRangeInput

VGG16_LAYOUT = (
    64,
    64,
    "M",
    128,
    128,
    "M",
    256,
    256,
    256,
    "M",
    512,
    512,
    512,
    "M",
    512,
    512,
    512,
    "M",
)
"""torchvision's configuration "D"."""


def vgg16_features(batch_norm: bool = False) -> nn.Sequential:
    """The convolutional part of VGG16, layer for layer as torchvision builds it."""
    layers: list[nn.Module] = []
    channels = 3
    for item in VGG16_LAYOUT:
        if item == "M":
            layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
            continue
        layers.append(nn.Conv2d(channels, int(item), kernel_size=3, padding=1))
        if batch_norm:
            layers.append(nn.BatchNorm2d(int(item)))
        layers.append(nn.ReLU(inplace=True))
        channels = int(item)
    return nn.Sequential(*layers)


class VGG16Encoder(nn.Module):
    """Returns the feature maps before each of the five poolings (1/1 .. 1/16) and after
    the last (1/32)."""

    def __init__(self, batch_norm: bool = False) -> None:
        super().__init__()
        self.features = vgg16_features(batch_norm)
        self.pool_indices = [i for i, m in enumerate(self.features) if isinstance(m, nn.MaxPool2d)]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        skips = []
        for index, layer in enumerate(self.features):
            if index in self.pool_indices:
                skips.append(x)
            x = layer(x)
        return [*skips, x]


class _Up(nn.Module):
    def __init__(self, in_channels: int, skip_channels: int, out_channels: int) -> None:
        super().__init__()
        self.up = nn.ConvTranspose2d(in_channels, out_channels, kernel_size=2, stride=2)
        self.block = nn.Sequential(
            nn.Conv2d(out_channels + skip_channels, out_channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = self.up(x)
        if x.shape[-2:] != skip.shape[-2:]:
            x = nn.functional.interpolate(
                x, size=skip.shape[-2:], mode="bilinear", align_corners=False
            )
        return self.block(torch.cat([x, skip], dim=1))


class _PaperUp(nn.Module):
    """The paper's decoder stage: bilinear x2 upsampling, [skip, upsampled] concatenated,
    two 3x3 convolutions (with bias) each followed by ReLU."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, kernel_size=3, padding=1)
        self.conv2 = nn.Conv2d(out_channels, out_channels, kernel_size=3, padding=1)

    def forward(self, skip: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        x = nn.functional.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=True)
        x = torch.relu(self.conv1(torch.cat([skip, x], dim=1)))
        return torch.relu(self.conv2(x))


class PaperUNetVGG16(nn.Module):
    """The paper's satellite U-Net (bubbliiiing unet-pytorch with the VGG backbone):
    (N, 3, H, W) mafs-normalised RGB -> (N, classes, H, W) logits; H, W multiples of 16."""

    def __init__(self, num_classes: int = 7) -> None:
        super().__init__()
        self.input_scaling = UnitRangeInput()
        self.encoder = VGG16Encoder(batch_norm=False)
        self.up4 = _PaperUp(512 + 512, 512)
        self.up3 = _PaperUp(256 + 512, 256)
        self.up2 = _PaperUp(128 + 256, 128)
        self.up1 = _PaperUp(64 + 128, 64)
        self.head = nn.Conv2d(64, num_classes, kernel_size=1)

    def encoder_parameters(self) -> list[nn.Parameter]:
        return list(self.encoder.parameters())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s0, s1, s2, s3, s4, _bottom = self.encoder(self.input_scaling(x))
        x = self.up4(s3, s4)
        x = self.up3(s2, x)
        x = self.up2(s1, x)
        return self.head(self.up1(s0, x))


class UNetVGG16(nn.Module):
    """(N, 3, H, W) normalised RGB -> (N, classes, H, W) logits. H, W multiples of 32 are
    cheapest; other sizes are handled by resizing inside the decoder."""

    def __init__(self, num_classes: int = 7, batch_norm: bool = False) -> None:
        super().__init__()
        self.encoder = VGG16Encoder(batch_norm)
        self.center = nn.Sequential(nn.Conv2d(512, 512, 3, padding=1), nn.ReLU(inplace=True))
        self.up4 = _Up(512, 512, 256)
        self.up3 = _Up(256, 512, 256)
        self.up2 = _Up(256, 256, 128)
        self.up1 = _Up(128, 128, 64)
        self.up0 = _Up(64, 64, 64)
        self.head = nn.Conv2d(64, num_classes, kernel_size=1)

    def encoder_parameters(self) -> list[nn.Parameter]:
        return list(self.encoder.parameters())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s0, s1, s2, s3, s4, bottom = self.encoder(x)
        x = self.center(bottom)
        x = self.up4(x, s4)
        x = self.up3(x, s3)
        x = self.up2(x, s2)
        x = self.up1(x, s1)
        x = self.up0(x, s0)
        return self.head(x)
