"""Training data: (image, mask) pairs from a dataset folder or route directories, with the
paper's augmentation (random scale, rotation, crop, flip, colour jitter) via albumentations.

Sources:
* a dataset folder (``mafs annotations convert``): ``images/<stem>.*`` + ``masks/<stem>.png``
  with optional ``splits.json`` (``{"train": [stems], "val": [stems]}``);
* route directories: frames with ``route/labels_true/`` (simulated truth) or
  ``route/labels/`` masks.

Augmentation is seeded per (seed, epoch, sample), so an epoch is the same whether a run
was resumed or not.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from numpy.typing import NDArray

from mafs_tools.classes import IGNORE_INDEX
from mafs_tools.dataset.labels import decode_image, read_label_png
from mafs_tools.dataset.route import find_route_dirs
from mafs_tools.errors import DatasetError
from mafs_tools.modelcard import IMAGENET_MEAN, IMAGENET_STD
from training.config import Sampling

if TYPE_CHECKING:
    import albumentations as A

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")
MEAN, STD = IMAGENET_MEAN, IMAGENET_STD
"""Input normalisation of the encoders (ImageNet statistics, as the inference side assumes)."""


@dataclass(frozen=True)
class Sample:
    image: Path
    mask: Path


def _dataset_folder(root: Path) -> dict[str, list[Sample]]:
    masks = {p.stem: p for p in (root / "masks").glob("*.png")}
    images = {p.stem: p for p in (root / "images").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES}
    stems = sorted(set(masks) & set(images))
    if not stems:
        raise DatasetError(f"{root}: no image/mask pairs in images/ and masks/")
    splits_path = root / "splits.json"
    if splits_path.is_file():
        return _read_splits(splits_path, {s: Sample(images[s], masks[s]) for s in stems})
    return _split([Sample(images[s], masks[s]) for s in stems])


def _read_splits(path: Path, samples: dict[str, Sample]) -> dict[str, list[Sample]]:
    """``splits.json``: ``{"train": [stems], "val": [stems]}``, every stem an image/mask pair."""
    try:
        splits = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(splits, dict) or not all(
        isinstance(splits.get(name, []), list)
        and all(isinstance(s, str) for s in splits.get(name, []))
        for name in ("train", "val")
    ):
        raise DatasetError(f'{path}: expected {{"train": [stems], "val": [stems]}}')
    result: dict[str, list[Sample]] = {}
    for name in ("train", "val"):
        unknown = [s for s in splits.get(name, []) if s not in samples]
        if unknown:
            raise DatasetError(
                f"{path}: {name} names {len(unknown)} stems without an image/mask pair, "
                f"e.g. {unknown[0]!r}"
            )
        result[name] = [samples[s] for s in splits.get(name, [])]
    if not result["train"]:
        raise DatasetError(f"{path}: the train split names no sample")
    return result


def _split(samples: list[Sample], val_share: float = 0.2) -> dict[str, list[Sample]]:
    """Every fifth sample (deterministic, spread over the set) is for validation."""
    step = max(2, round(1 / val_share))
    val = samples[step - 1 :: step] if len(samples) >= 2 else []
    train = [s for s in samples if s not in val] or samples
    return {"train": train, "val": val or samples[-1:]}


def _route_samples(root: Path) -> list[Sample]:
    from mafs_tools.dataset import RouteDir

    samples = []
    for route_root in find_route_dirs(root):
        route = RouteDir.open(route_root)
        for index, name in enumerate(route.frames.frame):
            for mask in (route.layout.true_label_path(name), route.layout.label_path(name)):
                if mask.is_file():
                    samples.append(Sample(route.frame_path(index), mask))
                    break
    return samples


def discover(root: str | Path) -> dict[str, list[Sample]]:
    """Train/val samples under ``root`` (a dataset folder, a route, or a tree of routes)."""
    root = Path(root)
    if (root / "images").is_dir() and (root / "masks").is_dir():
        return _dataset_folder(root)
    samples = _route_samples(root)
    if not samples:
        raise DatasetError(f"{root}: no training data (images/ + masks/, or routes with labels)")
    return _split(samples)


def build_augmentation(
    size: int,
    train: bool,
    sampling: Sampling = "frame",
    scale: tuple[float, float] = (0.5, 2.0),
    rotate: float = 180.0,
) -> A.Compose:
    """albumentations pipeline in the model's input frame (``sampling``): for training the
    paper's random scale, rotation, crop and flips, plus colour jitter; for validation the
    input as inference makes it (the whole frame resized, or a centre tile).

    ``scale`` and the crop act on the image as the model sees it: a ``frame`` is first
    resized to ``size`` x ``size``, so scale 1 is the inference scale (a 4K frame fed at 512
    px is 7.5x smaller than its pixels; crops of its own pixels would teach another scale).
    """
    import albumentations as A
    import cv2

    fit = (
        [A.Resize(size, size, interpolation=cv2.INTER_AREA, mask_interpolation=cv2.INTER_NEAREST)]
        if sampling == "frame"
        else []
    )
    pad = A.PadIfNeeded(size, size, border_mode=cv2.BORDER_CONSTANT, fill=0, fill_mask=IGNORE_INDEX)
    if not train:
        return A.Compose([*fit, pad, A.CenterCrop(size, size)] if sampling == "tile" else fit)
    return A.Compose(
        [
            *fit,
            A.RandomScale(scale_limit=(scale[0] - 1, scale[1] - 1), p=1.0),
            A.Rotate(
                limit=(-rotate, rotate),
                border_mode=cv2.BORDER_CONSTANT,
                fill=0,
                fill_mask=IGNORE_INDEX,
                p=1.0,
            ),
            pad,
            A.RandomCrop(size, size),
            A.HorizontalFlip(p=0.5),
            A.VerticalFlip(p=0.5),
            A.ColorJitter(brightness=0.2, contrast=0.2, saturation=0.2, hue=0.02, p=0.8),
        ]
    )


def to_tensor(image: NDArray[np.uint8]) -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> (3, H, W) float32 normalised with ImageNet statistics."""
    x = (image.astype(np.float32) / 255.0 - np.asarray(MEAN, np.float32)) / np.asarray(
        STD, np.float32
    )
    return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))


class SegmentationDataset(torch.utils.data.Dataset):
    """Augmented (image, mask) tensors. ``set_epoch`` reseeds the augmentation."""

    def __init__(
        self,
        samples: list[Sample],
        size: int,
        train: bool,
        seed: int = 0,
        num_classes: int = 7,
        sampling: Sampling = "frame",
        scale: tuple[float, float] = (0.5, 2.0),
        rotate: float = 180.0,
    ) -> None:
        self.samples = samples
        self.size = size
        self.train = train
        self.seed = seed
        self.epoch = 0
        self.num_classes = num_classes
        self.transform = build_augmentation(size, train, sampling, scale, rotate)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.samples)

    def load(self, index: int) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        sample = self.samples[index]
        image = decode_image(sample.image)
        image = np.repeat(image[..., None], 3, 2) if image.ndim == 2 else image[..., :3]
        mask = read_label_png(sample.mask)
        if mask.shape != image.shape[:2]:
            raise DatasetError(
                f"{sample.mask}: {mask.shape[::-1]} px, its image is {image.shape[1::-1]}"
            )
        return image, self._checked(mask, sample.mask)

    def _checked(self, mask: NDArray[np.uint8], path: Path) -> NDArray[np.uint8]:
        """``mask`` when it holds only class ids below ``num_classes`` and the ignore id;
        any other id is a :class:`DatasetError` (the dataset contract allows 0..6, 255)."""
        bad = np.unique(mask[(mask >= self.num_classes) & (mask != IGNORE_INDEX)])
        if len(bad):
            ids = ", ".join(str(int(v)) for v in bad[:5])
            raise DatasetError(
                f"{path}: class ids {ids} are not among 0..{self.num_classes - 1} and "
                f"{IGNORE_INDEX} (ignore); fix the mask or set num_classes"
            )
        return mask

    def check_masks(self) -> None:
        """Read every mask once and refuse one with a class id outside the model's (before
        training starts, not in its middle)."""
        for sample in self.samples:
            self._checked(read_label_png(sample.mask), sample.mask)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        image, mask = self.load(index)
        self.transform.set_random_seed(
            int(np.random.SeedSequence([self.seed, self.epoch, index]).generate_state(1)[0])
        )
        out = self.transform(image=image, mask=mask)
        return to_tensor(out["image"]), torch.from_numpy(out["mask"].astype(np.int64))


def class_weights(dataset: SegmentationDataset, num_classes: int, limit: int = 200) -> torch.Tensor:
    """Median-frequency class weights from the pixel counts of up to ``limit`` masks."""
    counts = np.zeros(num_classes, dtype=np.float64)
    for index in range(min(len(dataset), limit)):
        _, mask = dataset.load(index)
        counts += np.bincount(mask[mask < num_classes].reshape(-1), minlength=num_classes)[
            :num_classes
        ]
    freq = counts / max(counts.sum(), 1)
    present = freq > 0
    weights = np.zeros(num_classes)
    weights[present] = np.median(freq[present]) / freq[present]
    return torch.tensor(np.clip(weights, 0, 10), dtype=torch.float32)
