"""The picture of a quality sweep: Recall@10, false-lock frames and converged runs against
the masks' measured mIoU, one line per SWA weighting (and per other method)."""

from __future__ import annotations

import io
from collections.abc import Mapping

PANELS = (
    ("Recall@10 (%)", "recall_at_10", 1.0, 95.0),
    ("false-lock frames (%)", "false_lock_share", 100.0, 1.0),
    ("converged runs (%)", "converged_runs", 100.0, None),
)
"""(axis label, summary key, scale to per cent, target line or None) of each panel; the
targets are issue 20's: Recall@10 >= 95 % down to mIoU 0.55, false-lock frames <= 1 %."""
TARGET_MIOU = 0.55


def quality_figure(
    title: str, summary: Mapping[tuple[float, str, str], Mapping[str, float]]
) -> bytes:
    """PNG (bytes) of a sweep's ``summary`` (``tables.summarise_levels``: per segmenter
    error, weighting and method): each panel a summary value (per cent) against the mean
    measured mask mIoU of each level, one line per weighting and method, the targets
    dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = dict.fromkeys((weighting, method) for _, weighting, method in summary)
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.6))
    for ax, (label, key, scale, target) in zip(axes, PANELS, strict=True):
        for index, (weighting, method) in enumerate(lines):
            points = sorted(
                (row["mask_miou"], row[key] * scale)
                for (_, w, m), row in summary.items()
                if (w, m) == (weighting, method)
            )
            name = f"SWA-PF, {weighting} weights" if method == "swa" else method.upper()
            style = {"marker": "os^vD"[index % 5], "linestyle": ("-", "--", "-.", ":")[index % 4]}
            ax.plot([p[0] for p in points], [p[1] for p in points], label=name, **style)
        if target is not None:
            ax.axhline(target, color="grey", linestyle="--", linewidth=1)
        ax.axvline(TARGET_MIOU, color="grey", linestyle=":", linewidth=1)
        ax.set_xlabel("mask mIoU (measured)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    return buffer.getvalue()
