"""Engines run a case and feed the same records (slswf/engines/base.py, records.py): `lammps`
(in-process, the default; N MPI ranks under mpiexec/srun), `reference` (numpy, the paper's
equations), `liggghts` (LIGGGHTS 3.8 as a subprocess)."""
from __future__ import annotations

from ..core.errors import SceneError
from .base import Engine, Final, Segment, refuse_unsupported
from .checkpoint import FOLDER as CHECKPOINT_FOLDER, load as load_checkpoint, remove as remove_checkpoint, run_key, stop_signals
from .driver import run as run_engine
from .lammps.engine import LammpsEngine
from .lammps.mpi import mpi_rank, mpiexec_path, preload as preload_lammps, world_size
from .lammps.pour import build as build_bed  # beds are settled in LAMMPS (deposited or poured), whichever engine runs the case
from .lammps.recoat import speed_limit as spread_speed_limit, spread as spread_layer  # and layers spread by a blade in LAMMPS
from .liggghts import LiggghtsEngine
from .reference import ReferenceEngine

ENGINES: dict[str, type[Engine]] = {e.name: e for e in (LammpsEngine, ReferenceEngine, LiggghtsEngine)}


def engine_class(name: str) -> type[Engine]:
    try:
        return ENGINES[name]
    except KeyError:
        raise SceneError("--engine", f"unknown engine {name!r} (known: {', '.join(ENGINES)})") from None


__all__ = ["CHECKPOINT_FOLDER", "load_checkpoint", "remove_checkpoint", "run_key", "stop_signals", "ENGINES", "Engine", "Final", "Segment", "build_bed", "spread_layer", "spread_speed_limit", "engine_class", "run_engine", "mpi_rank", "world_size", "mpiexec_path", "preload_lammps", "refuse_unsupported"]
