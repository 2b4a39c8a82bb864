"""Run an exported segmentation model on images: RGB in, class ids out.

Shared by ``mafs segment`` (training) and ``mafs localize --model`` (localization), which
do not import each other. Contract with ``mafs export``: ``MODEL.onnx`` (ONNX Runtime) or
``MODEL.pt`` (TorchScript) takes (N, 3, H, W) float32 RGB normalised by
``(x / 255 - mean) / std`` and returns (N, C, h, w) logits (an ONNX export also returns
``labels``, their (N, h, w) uint8 argmax, which :meth:`Segmenter.segment` reads); its model card
(:mod:`mafs_tools.modelcard`, ``MODEL.onnx.json``) gives ``input_size`` ([H, W], or null
for any size), ``mean``, ``std`` and ``schema``. Without a card, ImageNet statistics and
512 x 512 are assumed.

Large images (a whole satellite map) go through :meth:`Segmenter.segment_tiled`: tiles
with overlap, batched, their class probabilities blended with a window that fades
towards tile edges.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mafs_tools.dataset import RouteDir
from mafs_tools.errors import FormatError, MissingFileError
from mafs_tools.modelcard import read_model_card


class PrefetchingMasks:
    """``masks(i)`` of a mask function, computing ``i + 1`` in a worker thread meanwhile.

    Called in order (0, 1, 2, ...) every call but the first finds its mask ready or in
    progress; any other order still gives the right mask (computed then). The worker is
    a daemon thread, so an interrupted run does not hang.
    """

    def __init__(self, compute: Callable[[int], NDArray[np.uint8]], count: int) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self._compute = compute
        self._count = count
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mafs-segment")
        self._pending: dict[int, Future[NDArray[np.uint8]]] = {}

    def __call__(self, index: int) -> NDArray[np.uint8]:
        future = self._pending.pop(index, None)
        for stale in self._pending.values():
            stale.cancel()
        self._pending.clear()
        if index + 1 < self._count:
            self._pending[index + 1] = self._pool.submit(self._compute, index + 1)
        return future.result() if future is not None else self._compute(index)

    def close(self) -> None:
        for future in self._pending.values():
            future.cancel()
        self._pool.shutdown(wait=True)


class Segmenter:
    """An ONNX Runtime session (``.onnx``) or TorchScript module (``.pt``) with the
    model's pre- and post-processing."""

    def __init__(self, path: str | Path, device: str = "cpu", threads: int | None = None) -> None:
        path = Path(path)
        if not path.is_file():
            raise MissingFileError(path, "model")
        self.card = read_model_card(path)
        self.input_size: tuple[int, int] | None = self.card.input_size
        self.mean = np.asarray(self.card.mean, dtype=np.float32)
        self.std = np.asarray(self.card.std, dtype=np.float32)
        self.schema = self.card.schema
        self.device = device
        self.torchscript = None
        self.labelled = False
        """The ONNX graph outputs the class ids itself (``labels``)."""
        if path.suffix == ".pt":
            import torch

            try:
                self.torchscript = torch.jit.load(str(path), map_location=device).eval()
            except (RuntimeError, ValueError) as exc:
                raise FormatError(f"{path}: not a loadable TorchScript model ({exc})") from None
            return
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        if threads:
            options.intra_op_num_threads = threads
        # Idle worker threads sleep instead of spinning: the filter runs beside the
        # segmentation (see route_masks), and spinning would take its cores.
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        providers = ["CPUExecutionProvider"]
        if device.startswith("cuda") and "CUDAExecutionProvider" in ort.get_available_providers():
            providers.insert(0, "CUDAExecutionProvider")
        try:
            self.session = ort.InferenceSession(str(path), options, providers=providers)
        except Exception as exc:  # onnxruntime raises its own exception types
            raise FormatError(f"{path}: not a loadable ONNX model ({exc})") from None
        self.input_name = self.session.get_inputs()[0].name
        self.labelled = "labels" in {output.name for output in self.session.get_outputs()}

    def preprocess(self, images: list[NDArray[np.uint8]]) -> NDArray[np.float32]:
        """(N, 3, H, W) float32 batch of RGB images."""
        import cv2

        if self.input_size is not None:
            height, width = self.input_size
            images = [
                cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA).astype(
                    np.uint8, copy=False
                )
                for image in images
            ]
        return self.normalise(images)

    def normalise(self, images: list[NDArray[np.uint8]]) -> NDArray[np.float32]:
        """(N, 3, H, W) float32 ``(x / 255 - mean) / std`` of N (H, W, 3) RGB images, as
        one multiply-add per channel into the batch (no float temporaries: ~1 ms for a
        512 x 512 frame instead of ~8 ms)."""
        height, width = images[0].shape[:2]
        scale = (1.0 / (255.0 * self.std)).astype(np.float32)
        offset = (-self.mean / self.std).astype(np.float32)
        batch = np.empty((len(images), 3, height, width), dtype=np.float32)
        for out, image in zip(batch, images, strict=True):
            for channel in range(3):
                np.multiply(image[:, :, channel], scale[channel], out=out[channel])
                out[channel] += offset[channel]
        return batch

    def run(self, batch: NDArray[np.float32]) -> NDArray[np.float32]:
        """(N, 3, H, W) normalised batch -> (N, C, h, w) logits."""
        if self.torchscript is not None:
            import torch

            with torch.no_grad():
                return self.torchscript(torch.from_numpy(batch).to(self.device)).cpu().numpy()
        return self.session.run(None, {self.input_name: batch})[0]

    def logits(self, images: list[NDArray[np.uint8]]) -> NDArray[np.float32]:
        return self.run(self.preprocess(images))

    def segment(self, images: list[NDArray[np.uint8]]) -> list[NDArray[np.uint8]]:
        """Class ids per image, at each image's own size."""
        import cv2

        batch = self.preprocess(images)
        if self.labelled:
            labels = self.session.run(["labels"], {self.input_name: batch})[0]
        else:
            labels = np.argmax(self.run(batch), axis=1).astype(np.uint8)
        masks = []
        for image, ids in zip(images, labels, strict=True):
            masks.append(
                cv2.resize(ids, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_NEAREST)
            )
        return masks

    def segment_tiled(
        self,
        image: NDArray[np.uint8],
        tile: int | None = None,
        overlap: int = 64,
        batch: int = 4,
        progress: bool = False,
    ) -> NDArray[np.uint8]:
        """Class ids of an image of any size, by overlapping tiles at the model's input size
        (no resizing: the map keeps its resolution), probabilities blended across tiles."""
        from tqdm import tqdm

        size = tile or (self.input_size[0] if self.input_size else 512)
        overlap = min(overlap, size // 4)
        height, width = image.shape[:2]
        stride = size - overlap
        ys = list(range(0, max(height - size, 0) + 1, stride))
        xs = list(range(0, max(width - size, 0) + 1, stride))
        if ys[-1] + size < height:
            ys.append(height - size)
        if xs[-1] + size < width:
            xs.append(width - size)
        ramp = np.minimum(np.arange(size) + 1, np.arange(size)[::-1] + 1).astype(np.float32)
        window = np.minimum(np.outer(ramp, ramp) / max(overlap, 1), 1.0) + 1e-3
        padded = image
        if height < size or width < size:
            padded = np.pad(
                image,
                ((0, max(size - height, 0)), (0, max(size - width, 0)), (0, 0)),
                mode="reflect",
            )
        probs: NDArray[np.float32] | None = None
        corners = [(y, x) for y in ys for x in xs]
        bar = tqdm(total=len(corners), desc="segment tiles", unit="tile", disable=not progress)
        for start in range(0, len(corners), batch):
            chunk = corners[start : start + batch]
            tiles = [padded[y : y + size, x : x + size] for y, x in chunk]
            out = self.run(self.normalise(tiles))
            out = np.exp(out - out.max(axis=1, keepdims=True))
            out /= out.sum(axis=1, keepdims=True)
            if probs is None:
                probs = np.zeros((out.shape[1], *padded.shape[:2]), dtype=np.float32)
            for (y, x), p in zip(chunk, out, strict=True):
                if p.shape[-2:] != (size, size):
                    import cv2

                    p = np.stack(
                        [cv2.resize(c, (size, size), interpolation=cv2.INTER_LINEAR) for c in p]
                    )
                probs[:, y : y + size, x : x + size] += p * window
            bar.update(len(chunk))
        bar.close()
        if probs is None:  # no tile: cannot happen for a non-empty image
            raise ValueError("segment_tiled needs a non-empty image")
        return np.argmax(probs[:, :height, :width], axis=0).astype(np.uint8)

    def route_masks(
        self, route: RouteDir, prefetch: bool = True
    ) -> Callable[[int], NDArray[np.uint8]]:
        """Mask source for :func:`localization.run.localize_route`: segment frame ``i``.

        ``prefetch``: when frame ``i`` is asked for, frame ``i + 1`` is read and segmented
        in a worker thread while the caller (the filter) works on ``i``; ONNX Runtime,
        OpenCV and the filter's kernels release the GIL, so a frame costs about
        max(segment, update) instead of their sum when there are cores for both.
        """

        def segment(index: int) -> NDArray[np.uint8]:
            return self.segment([route.read_frame(index)])[0]

        if not prefetch:
            return segment
        return PrefetchingMasks(segment, len(route.frames))
