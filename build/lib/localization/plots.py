"""Pictures of a run: the trajectory over the map, and the error over time."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from localization.metrics import horizontal_errors_m
from localization.types import LocalizeResult
from mafs_tools.classes import colourise
from mafs_tools.dataset import RouteDir
from mafs_tools.dataset.atomic import atomic_write_bytes


def _save(fig: object, path: Path) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")  # type: ignore[attr-defined]
    atomic_write_bytes(path, buffer.getvalue())


def _errors(route: RouteDir, result: LocalizeResult) -> np.ndarray:
    n = len(result.estimates)
    truth = route.frames.take(np.arange(n))
    return horizontal_errors_m(
        np.array([e.lat for e in result.estimates]),
        np.array([e.lon for e in result.estimates]),
        truth.lat,
        truth.lon,
    )


def plot_trajectory(path: Path, route: RouteDir, result: LocalizeResult) -> None:
    """Estimate (coloured by error) and truth over the semantic map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    smap = result.semantic_map
    g = smap.georef
    step = max(1, max(g.width, g.height) // 1500)
    background = colourise(smap.labels[::step, ::step])
    n = len(result.estimates)
    truth = route.frames.take(np.arange(n))
    tc, tr = g.lonlat_to_pixel(truth.lon, truth.lat)
    ec, er = g.lonlat_to_pixel([e.lon for e in result.estimates], [e.lat for e in result.estimates])
    errors = _errors(route, result)
    fig, ax = plt.subplots(figsize=(8, 8 * g.height / g.width if g.width >= g.height else 8))
    ax.imshow(background, extent=(0, g.width, g.height, 0), alpha=0.55)
    ax.plot(tc, tr, "-", color="black", lw=1.5, label="truth")
    points = ax.scatter(
        ec,
        er,
        c=np.minimum(errors, 50),
        cmap="viridis_r",
        s=12,
        vmin=0,
        vmax=50,
        label="estimate",
        zorder=3,
    )
    fig.colorbar(points, ax=ax, fraction=0.04, label="error (m, clipped at 50)")
    ax.set_xlim(0, g.width)
    ax.set_ylim(g.height, 0)
    ax.set_title(f"{route.root.name}: estimate vs truth")
    ax.legend(loc="upper right")
    ax.set_axis_off()
    _save(fig, path)
    plt.close(fig)


def plot_errors(path: Path, route: RouteDir, result: LocalizeResult) -> None:
    """Horizontal error and spread per frame, with the convergence frame marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    errors = _errors(route, result)
    time_s = np.array([e.time_s for e in result.estimates])
    spread = np.array([e.spread_m for e in result.estimates])
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.semilogy(time_s, np.maximum(errors, 0.1), label="horizontal error (m)")
    ax.semilogy(time_s, np.maximum(spread, 0.1), "--", label="cluster spread (m)")
    ax.axhline(10, color="grey", lw=0.8, ls=":", label="10 m")
    metrics = result.metrics
    if metrics is not None and metrics.fitting_frame >= 0:
        ax.axvline(time_s[metrics.fitting_frame], color="green", lw=1, label="converged")
    ax.set_xlabel("flight time (s)")
    ax.set_ylabel("metres")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3, which="both")
    _save(fig, path)
    plt.close(fig)
