"""Segmentation models: U-Net (VGG16 encoder) for satellite maps, SegFormer-B0 for UAV frames."""

from __future__ import annotations

from training.models.segformer import SegFormer
from training.models.unet_vgg16 import PaperUNetVGG16, UNetVGG16

__all__ = ["PaperUNetVGG16", "SegFormer", "UNetVGG16"]
