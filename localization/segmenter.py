"""Run an exported segmentation model (ONNX) on frames: RGB in, UAV class ids out.

Contract with ``mafs export``: ``MODEL.onnx`` takes (N, 3, H, W) float32 RGB normalised
by ``(x / 255 - mean) / std`` and returns (N, C, h, w) logits; a sidecar ``MODEL.json``
gives ``input_size`` ([H, W], or null for any size), ``mean``, ``std`` and ``schema``.
Without a sidecar, ImageNet statistics and 512 x 512 are assumed.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mafs_tools.dataset import RouteDir
from mafs_tools.errors import FormatError, MissingFileError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class Segmenter:
    """An ONNX Runtime session with the model's pre- and post-processing."""

    def __init__(self, path: str | Path, device: str = "cpu", threads: int | None = None) -> None:
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise MissingFileError(path, "model")
        meta_path = path.with_suffix(".json")
        meta = json.loads(meta_path.read_text(encoding="utf-8")) if meta_path.is_file() else {}
        size = meta.get("input_size", [512, 512])
        self.input_size: tuple[int, int] | None = tuple(size) if size else None  # type: ignore[assignment]
        self.mean = np.asarray(meta.get("mean", IMAGENET_MEAN), dtype=np.float32)
        self.std = np.asarray(meta.get("std", IMAGENET_STD), dtype=np.float32)
        options = ort.SessionOptions()
        if threads:
            options.intra_op_num_threads = threads
        providers = ["CPUExecutionProvider"]
        if device.startswith("cuda") and "CUDAExecutionProvider" in ort.get_available_providers():
            providers.insert(0, "CUDAExecutionProvider")
        try:
            self.session = ort.InferenceSession(str(path), options, providers=providers)
        except Exception as exc:  # onnxruntime raises its own exception types
            raise FormatError(f"{path}: not a loadable ONNX model ({exc})") from None
        self.input_name = self.session.get_inputs()[0].name

    def preprocess(self, images: list[NDArray[np.uint8]]) -> NDArray[np.float32]:
        """(N, 3, H, W) float32 batch of RGB images."""
        import cv2

        batch = []
        for image in images:
            if self.input_size is not None:
                image = cv2.resize(
                    image, (self.input_size[1], self.input_size[0]), interpolation=cv2.INTER_AREA
                )
            x = (image.astype(np.float32) / 255.0 - self.mean) / self.std
            batch.append(x.transpose(2, 0, 1))
        return np.ascontiguousarray(np.stack(batch))

    def logits(self, images: list[NDArray[np.uint8]]) -> NDArray[np.float32]:
        return self.session.run(None, {self.input_name: self.preprocess(images)})[0]

    def segment(self, images: list[NDArray[np.uint8]]) -> list[NDArray[np.uint8]]:
        """Class ids per image, at each image's own size."""
        import cv2

        out = self.logits(images)
        masks = []
        for image, logit in zip(images, out, strict=True):
            ids = np.argmax(logit, axis=0).astype(np.uint8)
            masks.append(
                cv2.resize(ids, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_NEAREST)
            )
        return masks

    def route_masks(self, route: RouteDir) -> Callable[[int], NDArray[np.uint8]]:
        """Mask source for :func:`localization.run.localize_route`: segment frame ``i``."""

        def read(index: int) -> NDArray[np.uint8]:
            return self.segment([route.read_frame(index)])[0]

        return read
