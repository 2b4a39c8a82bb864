"""Int8 static quantisation of an exported ONNX segmentation model (ONNX Runtime).

``mafs export --quantize int8 --calibration DIR``: the fp32 export is pre-processed
(shape inference, graph optimisation), then quantised with
:func:`onnxruntime.quantization.quantize_static` in QDQ format: weights int8 per output
channel, activations uint8 with ranges calibrated on the images of ``DIR`` (the frames
the model will see; a few dozen are enough), pre-processed exactly as
:class:`mafs_tools.inference.Segmenter` does at run time.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mafs_tools.dataset.atomic import atomic_path
from mafs_tools.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
QUANTIZED_OPS = ("Conv", "MatMul", "Gemm")
"""The operators run in int8: the convolutions and matrix products, which carry nearly all
of the arithmetic; normalisation, softmax and GELU stay in float (quantising them adds
quantise/dequantise pairs that cost more than they save, and accuracy)."""


def calibration_images(directory: Path, limit: int) -> list[Path]:
    """Up to ``limit`` images directly in ``directory`` (sorted, evenly spaced; a route's
    frame folder qualifies, its label sub-folders are not read)."""
    if not directory.is_dir():
        raise InputError(f"{directory}: calibration directory not found")
    found = sorted(
        p for p in directory.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
    )
    if not found:
        raise InputError(f"{directory}: no .png/.jpg images to calibrate the quantisation on")
    if len(found) > limit:
        found = [found[i] for i in np.linspace(0, len(found) - 1, limit).round().astype(int)]
    return found


def check_calibration(directory: Path, limit: int) -> list[Path]:
    """:func:`calibration_images`, each one decoded once: a folder that cannot calibrate
    is refused before any export work (and before any file is written)."""
    import cv2

    images = calibration_images(directory, limit)
    for path in images:
        if cv2.imread(str(path), cv2.IMREAD_COLOR) is None:
            raise InputError(f"{path}: not a readable image to calibrate the quantisation on")
    return images


def _batches(
    images: list[Path],
    size: tuple[int, int],
    mean: NDArray[np.float32],
    std: NDArray[np.float32],
) -> Iterator[NDArray[np.float32]]:
    import cv2

    for path in images:
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"{path}: not a readable image")
        rgb = cv2.resize(bgr[:, :, ::-1], (size[1], size[0]), interpolation=cv2.INTER_AREA)
        x = (rgb.astype(np.float32) / 255.0 - mean) / std
        yield np.ascontiguousarray(x.transpose(2, 0, 1)[None])


def quantize_int8(
    model: Path,
    out: Path,
    calibration: Path,
    input_size: tuple[int, int],
    mean: tuple[float, ...],
    std: tuple[float, ...],
    limit: int = 32,
) -> int:
    """Write the int8 model ``out`` from the fp32 ONNX ``model``; returns the number of
    calibration images used. ``out`` appears only when complete."""
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    images = calibration_images(calibration, limit)
    mean_array = np.asarray(mean, dtype=np.float32)
    std_array = np.asarray(std, dtype=np.float32)

    class Reader(CalibrationDataReader):
        def __init__(self, name: str) -> None:
            self.name = name
            self.batches = _batches(images, input_size, mean_array, std_array)

        def get_next(self) -> dict[str, NDArray[np.float32]] | None:
            batch = next(self.batches, None)
            return None if batch is None else {self.name: batch}

    import onnx

    name = onnx.load(str(model), load_external_data=False).graph.input[0].name
    with (
        tempfile.TemporaryDirectory(prefix="mafs-quantize-") as tmp,
        atomic_path(out, suffix=".partial.onnx") as partial,
    ):
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(model), str(prepared), skip_symbolic_shape=True)
        quantize_static(
            str(prepared),
            str(partial),
            Reader(name),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            op_types_to_quantize=list(QUANTIZED_OPS),
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax,
            extra_options={"CalibTensorRangeSymmetric": False},
        )
    return len(images)
