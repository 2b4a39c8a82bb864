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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.classes import SCHEMA_CLASSES
from mafs_tools.dataset import RouteDir
from mafs_tools.errors import FormatError, MissingFileError, ModelError
from mafs_tools.masks import Mask, SoftMask, softmax
from mafs_tools.modelcard import ModelCard, card_path, read_model_card


class PrefetchingMasks:
    """``masks(i)`` of a mask function, computing ``i + 1`` in a worker thread meanwhile.

    Called in order (0, 1, 2, ...) every call but the first finds its mask ready or in
    progress; any other order still gives the right mask (computed then). The worker is
    a daemon thread, so an interrupted run does not hang.
    """

    def __init__(self, compute: Callable[[int], Mask], count: int) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self._compute = compute
        self._count = count
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mafs-segment")
        self._pending: dict[int, Future[Mask]] = {}

    def __call__(self, index: int) -> Mask:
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


def _onnx_session(path: Path, device: str, threads: int | None) -> Any:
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
        return ort.InferenceSession(str(path), options, providers=providers)
    except Exception as exc:  # onnxruntime raises its own exception types
        raise FormatError(f"{path}: not a loadable ONNX model ({exc})") from None


def _runtime_errors() -> tuple[type[BaseException], ...]:
    """What running a model raises when the model does not fit its input: ONNX Runtime's
    own exception types, and TorchScript's RuntimeError."""
    from onnxruntime.capi import onnxruntime_pybind11_state as ort_errors

    names = ("Fail", "InvalidArgument", "RuntimeException", "NotImplemented", "EPFail")
    return (RuntimeError, *(getattr(ort_errors, n) for n in names if hasattr(ort_errors, n)))


def _fixed(dim: object) -> int | None:
    """A declared ONNX dimension: its size when fixed, None when symbolic or unknown."""
    return dim if isinstance(dim, int) and not isinstance(dim, bool) and dim > 0 else None


def schema_class_count(schema: str) -> int:
    """How many logits a model of ``schema`` outputs: its class ids are 0..count-1 (7 for
    both mafs schemas: the satellite schema leaves vehicle and roof unused)."""
    return max(int(c) for c in SCHEMA_CLASSES[schema]) + 1


@dataclass(frozen=True)
class ModelSignature:
    """What an exported model declares it takes and gives, checked against the card.

    ``batch``: the batch size when fixed (an export for one image at a time), else None;
    ``classes``: how many logits per pixel, the schema's class count."""

    batch: int | None
    classes: int


def check_classes(model: Path, classes: int, card: ModelCard) -> None:
    """The model's class count must be the card's ``num_classes`` (when given) and its
    schema's class count, and class ids must fit a uint8 label PNG."""
    expected = schema_class_count(card.schema)
    if classes > 255:
        raise ModelError(
            f"{model}: outputs {classes} classes; class ids are uint8 (at most 255 classes) "
            f"and {card.schema} has {expected}: export a model of {expected} classes"
        )
    if card.num_classes is not None and card.num_classes != classes:
        raise ModelError(
            f"{model}: outputs {classes} classes but its card {card_path(model)} says "
            f"num_classes {card.num_classes}: export the model again or correct the card"
        )
    if classes != expected:
        raise ModelError(
            f"{model}: outputs {classes} classes; {card.schema} has {expected} (ids "
            f"0..{expected - 1}): export a model of {expected} classes"
        )


def onnx_signature(model: Path, session: Any, card: ModelCard) -> ModelSignature:
    """Check an ONNX session's declared input and outputs against what :class:`Segmenter`
    feeds ((N, 3, H, W) float32 at the card's ``input_size``) and reads ((N, C, h, w)
    logits; optionally (N, h, w) uint8 ``labels``), before any image is read."""
    inputs = session.get_inputs()
    if len(inputs) != 1 or inputs[0].type != "tensor(float)" or len(inputs[0].shape or ()) != 4:
        found = ", ".join(f"{i.name} {i.type} {i.shape}" for i in inputs)
        raise ModelError(
            f"{model}: model input does not fit: mafs feeds one (N, 3, H, W) float32 RGB "
            f"batch, the model takes {found}"
        )
    batch, channels, height, width = (_fixed(d) for d in inputs[0].shape)
    if channels not in (None, 3):
        raise ModelError(
            f"{model}: model input does not fit: it takes {channels}-channel images, mafs "
            "feeds 3-channel RGB"
        )
    if (height, width) != (None, None):
        size = card.input_size
        if size is None or any(
            f not in (None, c) for f, c in zip((height, width), size, strict=True)
        ):
            raise ModelError(
                f"{model}: model input does not fit: it takes {height}x{width} px but its card "
                f"{card_path(model)} says input_size {list(size) if size else None}: set "
                f"input_size to [{height}, {width}]"
            )
    outputs = {o.name: o for o in session.get_outputs()}
    logits = session.get_outputs()[0]
    if logits.shape is not None and len(logits.shape) != 4:
        raise ModelError(
            f"{model}: output {logits.name} has shape {logits.shape}; mafs needs (N, C, H, W) "
            "class logits"
        )
    classes = _fixed(logits.shape[1]) if logits.shape else None
    if classes is not None:
        check_classes(model, classes, card)
    labels = outputs.get("labels")
    wrong_rank = labels is not None and labels.shape is not None and len(labels.shape) != 3
    if labels is not None and (labels.type != "tensor(uint8)" or wrong_rank):
        raise ModelError(
            f"{model}: output labels is {labels.type} {labels.shape}; mafs reads (N, H, W) "
            "uint8 class ids there"
        )
    return ModelSignature(batch, classes or schema_class_count(card.schema))


def soft_mask(logits: NDArray[np.float32], size: tuple[int, int]) -> SoftMask:
    """(C, h, w) ``logits`` of one image as class probabilities (their softmax, at the
    model's output size) and class ids (their argmax, nearest-resized to ``size``, the
    image's (H, W))."""
    import cv2

    probabilities = softmax(np.asarray(logits, dtype=np.float32), axis=0)
    ids = np.argmax(probabilities, axis=0).astype(np.uint8)
    resized = cv2.resize(ids, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
    return SoftMask(resized, probabilities)


class Segmenter:
    """An ONNX Runtime session (``.onnx``) or TorchScript module (``.pt``) with the
    model's pre- and post-processing.

    The model is checked against its card when it is opened (ONNX: the declared input
    channels, input size, output rank and class count) and its outputs on every call
    (rank, class count, finite logits, class ids in range): a model that does not fit is
    a one-line :class:`~mafs_tools.errors.ModelError`, never garbage masks."""

    def __init__(self, path: str | Path, device: str = "cpu", threads: int | None = None) -> None:
        path = Path(path)
        if not path.is_file():
            raise MissingFileError(path, "model")
        self.path = path
        self.card = read_model_card(path)
        self.input_size: tuple[int, int] | None = self.card.input_size
        self.mean = np.asarray(self.card.mean, dtype=np.float32)
        self.std = np.asarray(self.card.std, dtype=np.float32)
        self.schema = self.card.schema
        self.device = device
        self.torchscript = None
        self.labelled = False
        """The ONNX graph outputs the class ids itself (``labels``)."""
        self.signature = ModelSignature(None, schema_class_count(self.schema))
        if path.suffix == ".pt":
            import torch

            try:
                self.torchscript = torch.jit.load(str(path), map_location=device).eval()
            except (RuntimeError, ValueError) as exc:
                raise FormatError(f"{path}: not a loadable TorchScript model ({exc})") from None
            return
        self.session = _onnx_session(path, device, threads)
        self.signature = onnx_signature(path, self.session, self.card)
        self.input_name = self.session.get_inputs()[0].name
        self.logits_name = self.session.get_outputs()[0].name
        self.labelled = "labels" in {output.name for output in self.session.get_outputs()}

    def probe(self) -> None:
        """Run the model once on a grey image at its input size (64 x 64 when it takes any
        size), before any real image is read: a model that fails, or whose output is not
        finite (N, C, H, W) logits of its classes (class ids in range), is refused here."""
        height, width = self.input_size or (64, 64)
        self.class_ids(self.normalise([np.full((height, width, 3), 128, dtype=np.uint8)]))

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

    def _forward(self, batch: NDArray[np.float32], names: list[str] | None) -> list[Any]:
        """The model's outputs (``names``, None: all) of a normalised batch; a model with a
        fixed batch size runs it in chunks of that size (the last padded by repetition).
        A model that fails on the batch is a :class:`ModelError` naming its shape."""
        try:
            if self.torchscript is not None:
                return [self._torchscript(self.torchscript, batch)]
            size = self.signature.batch
            if size is None or size == len(batch):
                return list(self.session.run(names, {self.input_name: batch}))
            parts: list[list[Any]] = []
            for start in range(0, len(batch), size):
                chunk = batch[start : start + size]
                padded = np.concatenate([chunk, np.repeat(chunk[-1:], size - len(chunk), axis=0)])
                outs = self.session.run(names, {self.input_name: padded})
                parts.append([out[: len(chunk)] for out in outs])
            return [np.concatenate(outs) for outs in zip(*parts, strict=True)]
        except _runtime_errors() as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ModelError(
                f"{self.path}: the model fails on a {tuple(batch.shape)} batch ({first})"
            ) from None

    def _torchscript(self, module: Any, batch: NDArray[np.float32]) -> NDArray[np.float32]:
        import torch

        with torch.no_grad():
            out = module(torch.from_numpy(batch).to(self.device))
        if not isinstance(out, torch.Tensor):
            raise ModelError(
                f"{self.path}: the model returns {type(out).__name__}; mafs needs one "
                "(N, C, H, W) tensor of class logits"
            )
        return out.cpu().numpy()

    def _check_logits(self, logits: Any, count: int) -> NDArray[np.float32]:
        """``logits`` as the model's (count, C, h, w) class scores, or a :class:`ModelError`."""
        shape = getattr(logits, "shape", None)
        if shape is None or len(shape) != 4 or shape[0] != count or min(shape) < 1:
            raise ModelError(
                f"{self.path}: output of shape {shape} for {count} images; mafs needs "
                "(N, C, H, W) class logits"
            )
        if shape[1] != self.signature.classes:
            check_classes(self.path, int(shape[1]), self.card)
        if not (np.isfinite(logits.min()) and np.isfinite(logits.max())):
            raise ModelError(
                f"{self.path}: the model output non-finite logits (NaN or infinity); its "
                "weights or export are broken: export it again from a sound checkpoint"
            )
        return logits

    def run(self, batch: NDArray[np.float32]) -> NDArray[np.float32]:
        """(N, 3, H, W) normalised batch -> (N, C, h, w) logits, checked."""
        return self._check_logits(self._forward(batch, None)[0], len(batch))

    def logits(self, images: list[NDArray[np.uint8]]) -> NDArray[np.float32]:
        return self.run(self.preprocess(images))

    def class_ids(self, batch: NDArray[np.float32]) -> NDArray[np.uint8]:
        """(N, h, w) uint8 class ids of a normalised batch: the graph's ``labels`` output when
        it has one (checked to be ids of the model's classes), else the logits' argmax."""
        if not self.labelled:
            return np.argmax(self.run(batch), axis=1).astype(np.uint8)
        logits, labels = self._forward(batch, [self.logits_name, "labels"])
        self._check_logits(logits, len(batch))
        if labels.ndim != 3 or labels.shape[0] != len(batch) or labels.dtype != np.uint8:
            raise ModelError(
                f"{self.path}: output labels of shape {labels.shape} {labels.dtype} for "
                f"{len(batch)} images; mafs reads (N, H, W) uint8 class ids"
            )
        if labels.size and int(labels.max()) >= self.signature.classes:
            bad = sorted({int(v) for v in np.unique(labels) if v >= self.signature.classes})
            raise ModelError(
                f"{self.path}: output labels hold {bad[:5]}, which are not class ids of its "
                f"{self.signature.classes} classes ({self.schema} ids 0.."
                f"{self.signature.classes - 1}): export the model again"
            )
        return labels

    def segment(self, images: list[NDArray[np.uint8]]) -> list[NDArray[np.uint8]]:
        """Class ids per image, at each image's own size."""
        import cv2

        labels = self.class_ids(self.preprocess(images))
        masks = []
        for image, ids in zip(images, labels, strict=True):
            masks.append(
                cv2.resize(ids, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_NEAREST)
            )
        return masks

    def soft_segment(self, images: list[NDArray[np.uint8]]) -> list[SoftMask]:
        """Each image's :func:`soft_mask`."""
        logits = self.logits(images)
        return [
            soft_mask(scores, image.shape[:2]) for image, scores in zip(images, logits, strict=True)
        ]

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
        self, route: RouteDir, prefetch: bool = True, soft: bool = False
    ) -> Callable[[int], Mask]:
        """Mask source for :func:`localization.run.localize_route`: segment frame ``i``
        (``soft``: its :class:`~mafs_tools.masks.SoftMask`, else its class ids).

        ``prefetch``: when frame ``i`` is asked for, frame ``i + 1`` is read and segmented
        in a worker thread while the caller (the filter) works on ``i``; ONNX Runtime,
        OpenCV and the filter's kernels release the GIL, so a frame costs about
        max(segment, update) instead of their sum when there are cores for both.
        """

        def segment(index: int) -> Mask:
            image = route.read_frame(index)
            return self.soft_segment([image])[0] if soft else self.segment([image])[0]

        if not prefetch:
            return segment
        return PrefetchingMasks(segment, len(route.frames))
