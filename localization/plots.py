"""Pictures of a scored run: the trajectory over the map, and the error over time.

Both carry the method's name and its metrics in the title, so two runs' pictures side by
side say which is which. :func:`draw_errors` draws the error over time of one run here
and of several runs in ``mafs report``.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from localization.metrics import Metrics
from localization.scored import Scored
from mafs_tools.classes import colourise
from mafs_tools.dataset import MapDir
from mafs_tools.dataset.atomic import atomic_write_bytes

SCALE_BAR_STEPS_M: tuple[float, ...] = (10, 20, 50, 100, 200, 500, 1000, 2000, 5000)


if TYPE_CHECKING:  # mafs report draws the error figure without importing torch
    from matplotlib.figure import Figure

    from localization.maps import SemanticMap


def _save(fig: Figure, path: Path) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buffer.getvalue())


def metrics_line(metrics: Metrics | None) -> str:
    """One line: RMSE after convergence and over all frames, median, Recall@10, fix frame."""
    if metrics is None:
        return "no frames scored"
    fix = (
        f"converged at frame {metrics.fitting_frame}"
        if metrics.fitting_frame >= 0
        else "never converged"
    )
    return (
        f"RMSE {metrics.rmse_m:.1f} m after convergence, {metrics.rmse_all_m:.1f} m all frames; "
        f"median {metrics.median_m:.1f} m; Recall@10 {metrics.recall_at_10:.0%}; {fix}"
    )


def scale_bar_length_m(span_m: float) -> float:
    """The largest round length (m) no longer than a fifth of ``span_m``."""
    fitting = [s for s in SCALE_BAR_STEPS_M if s <= span_m / 5]
    return fitting[-1] if fitting else SCALE_BAR_STEPS_M[0]


def _background(map_dir: MapDir, smap: SemanticMap, step: int) -> NDArray[np.uint8]:
    """(h, w, 3) RGB picture of the working grid, every ``step``-th pixel: the semantic
    map in colour, or the imagery of a map without one."""
    if map_dir.label_path is not None or map_dir.image_path is None:
        return colourise(smap.labels[::step, ::step])
    stride = step * smap.factor
    rows, cols = smap.georef.height * smap.factor, smap.georef.width * smap.factor
    return map_dir.read_image()[:rows:stride, :cols:stride]


def plot_trajectory(
    path: Path,
    scored: Scored,
    semantic_map: SemanticMap,
    map_dir: MapDir,
    title: str,
    metrics: Metrics,
) -> None:
    """Estimate (coloured by error) and truth over the semantic map, with a scale bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = semantic_map.georef
    step = max(1, max(g.width, g.height) // 1500)
    background = _background(map_dir, semantic_map, step)
    truth = scored.truth
    tc, tr = g.lonlat_to_pixel(lon=truth.lon, lat=truth.lat)
    ec, er = g.lonlat_to_pixel(
        lon=[p.lon for p in scored.points], lat=[p.lat for p in scored.points]
    )
    fig, ax = plt.subplots(figsize=(8, 8 * g.height / g.width if g.width >= g.height else 8))
    ax.imshow(background, extent=(0, g.width, g.height, 0), alpha=0.55)
    ax.plot(tc, tr, "-", color="black", lw=1.5, label="truth (telemetry)")
    points = ax.scatter(
        ec,
        er,
        c=np.minimum(scored.error_m, 50),
        cmap="viridis_r",
        s=12,
        vmin=0,
        vmax=50,
        label="estimate (colour: error)",
        zorder=3,
    )
    fig.colorbar(points, ax=ax, fraction=0.04, label="horizontal error (m, clipped at 50)")
    ax.set_xlim(0, g.width)
    ax.set_ylim(g.height, 0)
    mpp = float(g.meters_per_pixel_at(float(np.mean(truth.lat))))
    _add_scale_bar(ax, g.width, g.height, mpp)
    ax.set_title(f"{title}\n{metrics_line(metrics)}", fontsize=9)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=2, fontsize=8, frameon=False)
    ax.set_xticks([])
    ax.set_yticks([])
    _save(fig, path)
    plt.close(fig)


def _add_scale_bar(ax: Any, width_px: int, height_px: int, meters_per_pixel: float) -> None:
    """A round-length scale bar in the lower left of a map ``width_px`` x ``height_px``."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    bar_m = scale_bar_length_m(width_px * meters_per_pixel)
    ax.add_artist(
        AnchoredSizeBar(
            ax.transData,
            bar_m / meters_per_pixel,
            f"{bar_m:g} m",
            "lower left",
            pad=0.5,
            color="black",
            frameon=True,
            size_vertical=max(1.0, height_px / 300),
        )
    )


@dataclass(frozen=True)
class ErrorSeries:
    """One run's curves over flight time: ``time_s``, ``error_m`` (horizontal, metres; None
    when the run was not scored) and ``spread_m`` (cluster spread, metres), all (N,);
    ``label`` names the run in the legend (None: a single run, unnamed)."""

    time_s: NDArray[np.float64]
    error_m: NDArray[np.float64] | None
    spread_m: NDArray[np.float64]
    label: str | None = None
    colour: str | None = None


def draw_errors(ax: Any, series: Sequence[ErrorSeries]) -> None:
    """Horizontal error (solid) and cluster spread (dashed) of each run over flight time on
    a log scale, with the 10 m of Recall@10 marked."""
    for run in series:
        named = "" if run.label is None else f"{run.label}: "
        if run.error_m is not None:
            ax.semilogy(run.time_s, np.maximum(run.error_m, 0.1), color=run.colour,
                        label=f"{named}horizontal error (m)")  # fmt: skip
        ax.semilogy(run.time_s, np.maximum(run.spread_m, 0.1), "--", color=run.colour,
                    lw=0.9, label=f"{named}cluster spread (m)")  # fmt: skip
    ax.axhline(10, color="grey", lw=0.8, ls=":", label="10 m (Recall@10)")
    ax.set_xlabel("flight time (s)")
    ax.set_ylabel("metres (log)")
    ax.grid(alpha=0.3, which="both")


def plot_errors(path: Path, scored: Scored, title: str, metrics: Metrics) -> None:
    """Horizontal error and spread per frame, the convergence frame and both RMSEs marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    time_s = scored.truth.time_s
    spread = np.array([p.spread_m for p in scored.points])
    fig, ax = plt.subplots(figsize=(9, 3.8))
    draw_errors(ax, [ErrorSeries(time_s, scored.error_m, spread)])
    if metrics.fitting_frame >= 0:
        ax.axvline(time_s[metrics.fitting_frame], color="green", lw=1,
                   label=f"converged (frame {metrics.fitting_frame})")  # fmt: skip
    ax.axhline(max(metrics.rmse_m, 0.1), color="tab:red", lw=0.8,
               label=f"RMSE after convergence {metrics.rmse_m:.1f} m")  # fmt: skip
    ax.axhline(max(metrics.rmse_all_m, 0.1), color="tab:purple", lw=0.8, ls="-.",
               label=f"RMSE all frames {metrics.rmse_all_m:.1f} m")  # fmt: skip
    ax.set_title(f"{title}, error over the flight", fontsize=9)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    _save(fig, path)
    plt.close(fig)
