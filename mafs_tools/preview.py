"""``label_preview.png``: a label map in the class colours, with a legend of the classes."""

from __future__ import annotations

import io

import numpy as np
from numpy.typing import NDArray

from mafs_tools.classes import CLASS_COLOURS_RGB, IGNORE_INDEX, SemanticClass, colourise


def label_preview_png(labels: NDArray[np.uint8], title: str = "", max_side: int = 2048) -> bytes:
    """PNG bytes of (H, W) class ids in their preview colours, a legend of the classes
    present (with their share of the pixels) beside the picture; at most ``max_side`` px
    of the label map per side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    step = max(1, max(labels.shape) // max_side)
    small = labels[::step, ::step]
    values, counts = np.unique(small, return_counts=True)
    total = float(small.size)
    handles = []
    for value, count in zip(values.tolist(), counts.tolist(), strict=True):
        name = "ignore" if value == IGNORE_INDEX else _class_name(value)
        rgb = CLASS_COLOURS_RGB.get(value, (0, 0, 0))
        colour = (rgb[0] / 255, rgb[1] / 255, rgb[2] / 255)
        handles.append(
            Patch(
                facecolor=colour, edgecolor="black", label=f"{value} {name} ({count / total:.1%})"
            )
        )
    height, width = small.shape
    scale = 10.0 / max(height, width)
    fig, ax = plt.subplots(figsize=(width * scale + 2.6, height * scale + 0.4))
    ax.imshow(colourise(small), interpolation="nearest")
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)
    ax.legend(
        handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, title="class"
    )
    buffer = io.BytesIO()
    fig.savefig(
        buffer, format="png", dpi=max(72, int(max(width, height) / 10)), bbox_inches="tight"
    )
    plt.close(fig)
    return buffer.getvalue()


def _class_name(value: int) -> str:
    try:
        return SemanticClass(value).name.lower()
    except ValueError:
        return "unknown"
