"""The settings of ``mafs simulate``: one typed root, built in the one order of
:func:`mafs_tools.config.build`.

The layers: the dataclass defaults < the disagreement preset (``--preset``, its YAML file
the file layer) < the command-line options (``--length``, ``--seed``...) < ``--set
KEY=VALUE``. The keys follow ``simulation.json``: ``seed``, ``camera``,
``frame_width_px``, ``frame_format``, ``plan.*`` (the :class:`FlightPlan`: ``plan.kind``,
``plan.length_m``, ``plan.speed_mps``, ``plan.rate_hz``, ``plan.altitude_m``...) and
``disagreement.*`` (the :class:`Disagreement`).

One rule for the disagreement keys: a key without a dot that names a
:class:`Disagreement` field stands for ``disagreement.KEY``. The presets are written that
way, and ``--set confusion_share=0.2`` means ``--set disagreement.confusion_share=0.2``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Annotated, Literal

from mafs_tools.camera import CAMERA_PRESETS, camera_preset
from mafs_tools.config import Configured, Range, Setting, build, check_ranges, parse_set
from mafs_tools.errors import ConfigError
from mafs_tools.simulate.disagreement import Disagreement, preset_settings
from mafs_tools.simulate.trajectory import FlightPlan

if TYPE_CHECKING:
    from mafs_tools.simulate.route import SimulationConfig

FrameFormat = Literal["jpg", "png"]

DISAGREEMENT = "disagreement"
DISAGREEMENT_KEYS: frozenset[str] = frozenset(f.name for f in fields(Disagreement))
"""The bare keys that stand for ``disagreement.KEY``."""


@dataclass(frozen=True)
class SimulationSettings:
    """Everything ``mafs simulate`` is configured with (the preset's name aside: it is the
    file layer). :meth:`config` turns it into the :class:`SimulationConfig` that runs."""

    seed: Annotated[int, Range(0)] = 0
    """Seed of every random choice (same seed, same route)."""
    plan: FlightPlan = field(default_factory=FlightPlan)
    camera: str = "mavic3e-wide"
    """Camera preset (:data:`mafs_tools.camera.CAMERA_PRESETS`)."""
    frame_width_px: Annotated[int, Range(16, 8192, unit="px")] = 480
    """Width of the written frames; the height follows the camera's aspect."""
    frame_format: FrameFormat = "jpg"
    disagreement: Disagreement = field(default_factory=Disagreement)
    """How the flight disagrees with the map; the defaults are the ``clean`` preset."""

    def __post_init__(self) -> None:
        check_ranges(self)
        if self.camera not in CAMERA_PRESETS:
            choices = ", ".join(sorted(CAMERA_PRESETS))
            raise ConfigError(f"camera: unknown preset {self.camera!r}; choose one of {choices}")

    def config(self, preset: str) -> SimulationConfig:
        """The simulation these settings run, started from the disagreement ``preset``
        (its name is recorded in ``simulation.json``)."""
        from mafs_tools.simulate.route import SimulationConfig

        return SimulationConfig(
            plan=self.plan,
            preset=preset,
            disagreement=self.disagreement,
            camera=camera_preset(self.camera),
            frame_width=self.frame_width_px,
            frame_format=self.frame_format,
            seed=self.seed,
        )


def with_disagreement_prefix(settings: Sequence[Setting]) -> list[Setting]:
    """``settings`` with each bare disagreement key (``confusion_share``) spelled in full
    (``disagreement.confusion_share``); every other key as it is."""
    return [
        replace(s, key=f"{DISAGREEMENT}.{s.key}") if s.key in DISAGREEMENT_KEYS else s
        for s in settings
    ]


def simulation_settings(
    preset: str, options: Sequence[Setting] = (), overrides: Sequence[str] = ()
) -> Configured[SimulationSettings]:
    """The settings of a simulation: the defaults < preset ``preset`` < ``options`` (the
    command-line options given) < ``overrides`` (``--set KEY=VALUE`` strings), bare
    disagreement keys spelled in full. A bad key or value raises :class:`ConfigError`
    naming it and its source."""
    file = with_disagreement_prefix(preset_settings(preset))
    given = with_disagreement_prefix([*options, *parse_set(overrides)])
    # The --set settings keep their source and come last: the same order as build's own.
    return build(SimulationSettings, file, given)
