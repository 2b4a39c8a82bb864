"""Training images/s and inference ms/image for both models at the paper's sizes
(SegFormer-B0 at 512 x 512, U-Net VGG16 at 256 x 256), PyTorch and ONNX Runtime.

    python benchmarks/training_speed.py [--device cpu|cuda]

Target (issue 6): SegFormer-B0 ONNX inference at 512 x 512 <= 150 ms/image on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from pathlib import Path

from _common import report


def timed(fn, repeats: int) -> float:  # type: ignore[no-untyped-def]
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def bench_model(model, size: int, batch: int, device) -> dict[str, object]:  # type: ignore[no-untyped-def]
    import numpy as np
    import onnxruntime as ort
    import torch

    from training.losses import segmentation_loss

    model = model.to(device)
    images = torch.randn(batch, 3, size, size, device=device)
    masks = torch.randint(0, 7, (batch, size, size), device=device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    model.train()

    def step() -> None:
        optimizer.zero_grad()
        segmentation_loss(model(images), masks).backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize()

    train_s = timed(step, 3)
    model.eval()
    one = images[:1]

    def infer() -> None:
        with torch.no_grad():
            model(one)
        if device.type == "cuda":
            torch.cuda.synchronize()

    row: dict[str, object] = {
        "input": f"{size}x{size}",
        "train_images_per_s": round(batch / train_s, 2),
        "torch_inference_ms_per_image": round(timed(infer, 5) * 1000, 1),
    }
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        path = Path(tmp) / "model.onnx"
        torch.onnx.export(
            model.cpu(), (one.cpu(),), str(path), input_names=["image"], output_names=["logits"],
            dynamic_axes={"image": {0: "batch"}}, opset_version=17, dynamo=False,
        )  # fmt: skip
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        x = one.cpu().numpy().astype(np.float32)
        row["onnx_cpu_inference_ms_per_image"] = round(
            timed(lambda: session.run(None, {"image": x}), 7) * 1000, 1
        )
    return row


def main() -> None:
    import torch

    from training.models import SegFormer, UNetVGG16

    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--batch", type=int, default=4)
    args = parser.parse_args()
    device = torch.device(args.device)
    results: dict[str, object] = {
        "segformer_b0": bench_model(SegFormer(7), 512, args.batch, device),
        "unet_vgg16": bench_model(UNetVGG16(7), 256, args.batch, device),
        "target_segformer_onnx_ms": 150,
    }
    report(f"training_speed_{args.device}", results)


if __name__ == "__main__":
    main()
