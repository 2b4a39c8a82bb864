"""``simulation.json``: what ``mafs simulate`` ran and whether it finished, read once.

Written beside ``route/`` with ``"status": "incomplete"`` before the first frame and
rewritten ``"complete"`` (with the frame count, the flight length and the measured mIoUs)
at the end. Its one reader, :func:`read_simulation_record`, serves the simulator (resume
the same settings, refuse others), ``mafs simulate --force``, ``mafs check`` (report an
interrupted simulation) and ``mafs bench`` (each run's route's measured mask mIoU).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mafs_tools.dataset.atomic import atomic_write_json
from mafs_tools.dataset.jsonfile import read_json_object
from mafs_tools.errors import DatasetError

INCOMPLETE = "incomplete"
COMPLETE = "complete"


@dataclass(frozen=True)
class SimulationRecord:
    """A ``simulation.json``: the simulation's settings (``config``, as
    ``SimulationConfig.to_json`` writes them), its ``status`` and, once complete, its
    ``summary`` (``frames``, ``length_m`` metres, ``mask_miou``, ``map_view_miou``)."""

    config: dict[str, Any]
    status: str = INCOMPLETE
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def finished(self) -> bool:
        return self.status == COMPLETE

    def to_json(self) -> dict[str, Any]:
        return {"config": self.config, "status": self.status, **self.summary}


def read_simulation_record(path: str | os.PathLike[str]) -> SimulationRecord:
    """The record in ``path``; a file that is not UTF-8 JSON, not an object, or without a
    ``config`` object and a known ``status`` is a one-line :class:`DatasetError`."""
    obj = read_json_object(path, "simulation.json")
    config, status = obj.get("config"), obj.get("status")
    if not isinstance(config, dict):
        raise DatasetError(f"{path}: no config object (not written by mafs simulate)")
    if status not in (INCOMPLETE, COMPLETE):
        raise DatasetError(f"{path}: status must be {INCOMPLETE} or {COMPLETE}, got {status!r}")
    summary = {k: v for k, v in obj.items() if k not in ("config", "status")}
    return SimulationRecord(config, status, summary)


def write_simulation_record(path: str | os.PathLike[str], record: SimulationRecord) -> Path:
    """Write ``record`` atomically."""
    return atomic_write_json(Path(path), record.to_json())
