from __future__ import annotations

import io

import numpy as np
from PIL import Image

from mafs_tools.classes import CLASS_COLOURS_RGB, SemanticClass
from mafs_tools.preview import label_preview_png


def _has_colour(image: np.ndarray, rgb: tuple[int, int, int]) -> bool:
    return bool(np.all(image == np.array(rgb, dtype=np.uint8), axis=-1).any())


def test_preview_has_a_legend_of_the_classes_present() -> None:
    labels = np.zeros((200, 200), dtype=np.uint8)
    labels[:100] = SemanticClass.WATER
    picture = np.asarray(Image.open(io.BytesIO(label_preview_png(labels, "t"))).convert("RGB"))
    height, width = picture.shape[:2]
    assert width > height * 1.15  # the legend sits beside the square map
    legend = picture[:, int(width * 0.75) :]
    assert _has_colour(legend, CLASS_COLOURS_RGB[SemanticClass.WATER])
    assert _has_colour(legend, CLASS_COLOURS_RGB[SemanticClass.GROUND])
    assert not _has_colour(picture, CLASS_COLOURS_RGB[SemanticClass.VEHICLE])
