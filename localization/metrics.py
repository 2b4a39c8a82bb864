"""The paper's metrics of a scored run: RMSE, median, Recall@10, convergence (fitting) time."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from localization.scored import Scored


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


def compute_metrics(scored: Scored) -> Metrics:
    """Metrics of one scored run (at least one frame); the processing times are each
    frame's cumulative wall-clock seconds, the flight time the telemetry's."""
    first = scored.fitting_frame
    after = scored.after_convergence
    e = scored.error_m[after]
    processing_s = np.array([p.processing_s for p in scored.points])
    time_s = scored.truth.time_s
    return Metrics(
        frames=len(scored),
        rmse_m=float(np.sqrt(np.mean(e**2))),
        median_m=float(np.median(e)),
        recall_at_10=float(np.mean(e <= 10.0)) if first >= 0 else 0.0,
        fitting_frame=first,
        fitting_time_s=float(processing_s[first]) if first >= 0 else float("nan"),
        fitting_flight_time_s=float(time_s[first] - time_s[0]) if first >= 0 else float("nan"),
        finish_time_s=float(processing_s[-1]),
        median_alt_error_m=float(np.median(np.abs(scored.alt_error_m[after]))),
        median_yaw_error_deg=float(np.median(np.abs(scored.yaw_error_deg[after]))),
        rmse_all_m=float(np.sqrt(np.mean(scored.error_m**2))),
    )
