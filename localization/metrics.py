"""The paper's metrics: RMSE, median, Recall@10, convergence (fitting) time."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from mafs_tools.geo import angle_difference_deg, local_offsets_m


@dataclass(frozen=True)
class Metrics:
    """Errors are over the frames from convergence on (all frames when it never converged).

    ``fitting_frame``: first converged frame (-1: never); ``fitting_time_s``: processing
    (wall-clock) time until then; ``fitting_flight_time_s``: flight time until then;
    ``finish_time_s``: processing time of the whole route (the paper's Table II reports
    both processing times).
    """

    frames: int
    rmse_m: float
    median_m: float
    recall_at_10: float
    fitting_frame: int
    fitting_time_s: float
    fitting_flight_time_s: float
    finish_time_s: float
    median_alt_error_m: float
    median_yaw_error_deg: float
    rmse_all_m: float

    def to_json(self) -> dict[str, float | int | None]:
        """The fields for ``metrics.json``: floats to 4 decimals, an undefined one (the
        fitting times of a run that never converged) as None (JSON null)."""
        return {
            k: (round(v, 4) if math.isfinite(v) else None) if isinstance(v, float) else v
            for k, v in asdict(self).items()
        }


METRIC_FIELDS: dict[str, str] = {
    "frames": "frames localised",
    "rmse_m": "RMSE of the horizontal error after convergence, metres: from the first "
    "converged frame on (every frame when the run never converged), the paper's RMSE",
    "median_m": "median horizontal error, metres, over the same frames as rmse_m",
    "recall_at_10": "share of those frames within 10 m (0 when the run never converged)",
    "fitting_frame": "index of the first converged frame (-1: never)",
    "fitting_time_s": "processing (wall-clock) seconds until the first converged frame "
    "(null: never converged)",
    "fitting_flight_time_s": "flight seconds until the first converged frame (null: never)",
    "finish_time_s": "processing seconds for the whole route",
    "median_alt_error_m": "median |altitude error|, metres, over the rmse_m frames",
    "median_yaw_error_deg": "median |yaw error|, degrees, over the rmse_m frames",
    "rmse_all_m": "RMSE of the horizontal error over every frame, convergence included",
}
"""What each :class:`Metrics` field of ``metrics.json`` means (written beside them)."""


def horizontal_errors_m(
    lat: NDArray[np.float64],
    lon: NDArray[np.float64],
    true_lat: NDArray[np.float64],
    true_lon: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(N,) ground distance in metres between estimated and true positions."""
    east, north = local_offsets_m(
        lon=lon, lat=lat, lon0=float(true_lon.mean()), lat0=float(true_lat.mean())
    )
    te, tn = local_offsets_m(
        lon=true_lon, lat=true_lat, lon0=float(true_lon.mean()), lat0=float(true_lat.mean())
    )
    return np.hypot(east - te, north - tn)


def compute_metrics(
    errors_m: NDArray[np.float64],
    alt_errors_m: NDArray[np.float64],
    yaw_est: NDArray[np.float64],
    yaw_true: NDArray[np.float64],
    converged: NDArray[np.bool_],
    time_s: NDArray[np.float64],
    processing_s: NDArray[np.float64],
) -> Metrics:
    """Metrics of one run. ``processing_s``: cumulative wall-clock seconds after each frame."""
    hits = np.flatnonzero(converged)
    first = int(hits[0]) if len(hits) else -1
    after = slice(first, None) if first >= 0 else slice(None)
    e = errors_m[after]
    yaw_err = np.abs(angle_difference_deg(yaw_est, yaw_true))[after]
    return Metrics(
        frames=len(errors_m),
        rmse_m=float(np.sqrt(np.mean(e**2))),
        median_m=float(np.median(e)),
        recall_at_10=float(np.mean(e <= 10.0)) if first >= 0 else 0.0,
        fitting_frame=first,
        fitting_time_s=float(processing_s[first]) if first >= 0 else float("nan"),
        fitting_flight_time_s=float(time_s[first] - time_s[0]) if first >= 0 else float("nan"),
        finish_time_s=float(processing_s[-1]),
        median_alt_error_m=float(np.median(np.abs(alt_errors_m[after]))),
        median_yaw_error_deg=float(np.median(yaw_err)),
        rmse_all_m=float(np.sqrt(np.mean(errors_m**2))),
    )
