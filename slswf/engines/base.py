"""What an engine is. An engine runs one case: it starts (deck, bed, initial state), advances in
segments of the output interval, and finishes with the per-particle state. Everything else is
shared code that every engine feeds (slswf/engines/records.py): peak and fused tracking, the
guards, the energy ledger, particles.csv and the dump format.

An engine says which effects it can run (`supports`); a scene that enables another is refused
before anything is written, naming the effect. An engine with `checkpoints` writes its restart
between segments and resumes from it (slswf/engines/checkpoint.py); the others refuse
`numerics.checkpoint_interval`."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Protocol

import numpy as np

from ..core.errors import SceneError
from ..model import Model
from ..stability import Timestep


@dataclass
class Segment:
    """The state at the end of a segment, over all particles (reduced over ranks)."""

    time: float  # s
    energies: dict[str, float]  # ledger term -> heat into the particles so far (J); losses are negative here
    stored: float  # heat stored since the start (J)
    t_max: float
    t_mean: float
    side: dict[str, float] = field(default_factory=dict)  # side records (J), e.g. laser_transmitted_J


@dataclass
class Final:
    """Per-particle state at the end of the run, ordered by particle (atom id - 1)."""

    xyz: np.ndarray
    temperature: np.ndarray
    peak: np.ndarray
    time_of_peak: np.ndarray
    time_fused: np.ndarray  # NaN: never fused
    props: dict[str, np.ndarray] = field(default_factory=dict)  # the effects' per-atom properties
    energies: dict[str, np.ndarray] = field(default_factory=dict)  # ledger term -> heat into each particle (J)


class Engine(Protocol):
    name: ClassVar[str]
    supports: ClassVar[frozenset[str]]  # effects it can run
    rank: int  # MPI rank of this process (0 for single-process engines): rank 0 writes the case
    balance_tolerance: ClassVar[float]  # a run whose energy ledger closes worse than this has failed
    ranks: int  # how many ranks run the case
    checkpoints: ClassVar[bool]  # writes checkpoints (then it has `checkpoint` and `resume`)

    def __init__(self, model: Model, ts: Timestep) -> None: ...

    @classmethod
    def refuse_scene(cls, scene) -> None:
        """Raise SceneError for a setting of a supported effect it cannot run (before any bed)."""

    @classmethod
    def refuse(cls, model: Model) -> None:
        """Raise SceneError if this engine cannot run the model (beyond the effects it supports)."""

    def version(self) -> str: ...

    def start(self, folder: Path) -> Segment:
        """Write the engine's inputs into the case folder, set the initial state; the t = 0 record."""

    def advance(self, steps: int) -> Segment: ...

    def checkpoint(self, into: Path) -> dict:
        """Engines with checkpoints: write the engine's restart into the folder `into` (every
        rank) and return the engine's global state for state.json (JSON values)."""

    def resume(self, folder: Path, name: str, state: dict) -> None:
        """Engines with checkpoints: instead of `start`, continue from the checkpoint folder
        `folder/name` and the state `checkpoint` returned."""

    def finish(self) -> Final: ...

    def close(self) -> None: ...

    def barrier(self) -> None:
        """Wait for every rank (multi-rank engines)."""

    def agree(self, ok: bool) -> bool:
        """True on every rank when every rank says ok (single-process engines: ok)."""


def refuse_unsupported(engine: type[Engine], scene) -> None:
    """Refuse a scene that enables an effect the engine cannot run (known before any bed exists)."""
    for name in scene.effects.enabled:
        if name not in engine.supports:
            runs = ", ".join(sorted(engine.supports))
            raise SceneError(f"effects.{name}", f"the {engine.name} engine cannot run the effect '{name}' (it runs {runs}); "
                                                f"disable it or use --engine lammps")
    if not engine.checkpoints and scene.numerics.checkpoint_interval is not None:
        raise SceneError("numerics.checkpoint_interval", f"the {engine.name} engine writes no checkpoints; "
                                                         f"leave it out or use --engine lammps")
    engine.refuse_scene(scene)


def surface_absorption_only(engine: str, scene) -> None:
    """For engines that model the beam as absorbed where it first meets a particle."""
    if scene.effects.laser and scene.laser.absorption != "surface":
        raise SceneError("laser.absorption", f"the {engine} engine models surface absorption only; "
                                             f"use --engine lammps for {scene.laser.absorption!r}")
