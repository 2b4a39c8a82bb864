"""training: segmentation models (U-Net VGG16, SegFormer-B0), data pipeline, loop and export."""
