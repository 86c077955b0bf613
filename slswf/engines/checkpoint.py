"""Checkpoints: a case that is killed, preempted or stopped at its Slurm time limit continues
from its last checkpoint instead of starting again.

A checkpoint is a folder `checkpoint/` in the case folder, written between two run segments:
the engine's own restart (LAMMPS `write_restart`: atoms, their per-atom properties, which hold
slswf's peaks, fused times, per-particle ledger terms and enthalpies, bonds and contact history)
and `state.json` (slswf's global state: the segment reached, the ledger rows so far, side
records, the effects' work between segments, the wall time used, and a key of everything the
run depends on). It is written into `checkpoint.new/` and renamed into place, so a kill at any
moment leaves either the previous checkpoint or the new one whole. A rerun resumes only when
the key matches (same deck, bed, initial temperatures and slswf version); any other checkpoint
is removed and the case starts from zero.

Checkpoints are written every `numerics.checkpoint_interval` seconds of wall time (0: after
every output) and, whatever that setting, when the process receives SIGUSR1 or SIGTERM (Slurm
sends SIGUSR1 ahead of the time limit with `--signal`, SIGTERM when it preempts a job): the run
then writes a last checkpoint at the end of the segment it is in and stops with a failed
summary that says to rerun."""
from __future__ import annotations

import hashlib
import json
import shutil
import signal
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .. import __version__
from ..casefolder import atomic_write
from ..core.errors import RunError

FOLDER = "checkpoint"
NEW = "checkpoint.new"
OLD = "checkpoint.old"
STATE = "state.json"
RESTART = "restart.lammps"
SIGNALS = (signal.SIGUSR1, signal.SIGTERM)


class Interrupted(RunError):
    """The run was asked to stop and wrote a checkpoint first."""


def run_key(deck: str, xyz: np.ndarray, radius: np.ndarray, t_initial: np.ndarray, engine: str) -> str:
    """What a checkpoint must agree with to be continued: the deck (scene values, time step,
    steps, effects), the bed, the initial temperatures, the engine and slswf's version."""
    h = hashlib.sha256()
    for part in (deck.encode(), engine.encode(), __version__.encode()):
        h.update(part)
        h.update(b"\0")
    for a in (xyz, radius, t_initial):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def load(folder: Path, key: str) -> dict | None:
    """The checkpoint's state if one matching `key` is whole in `folder`, else None."""
    for name in (FOLDER, OLD):  # OLD exists only if a kill fell between the two renames of save()
        d = Path(folder) / name
        try:
            state = json.loads((d / STATE).read_text())
        except (OSError, ValueError):
            continue
        if state.get("key") == key and (d / RESTART).is_file():
            state["folder"] = name
            return state
    return None


def remove(folder: Path) -> None:
    for name in (FOLDER, NEW, OLD):
        d = Path(folder) / name
        if d.is_symlink() or d.is_file():
            d.unlink()
        elif d.is_dir():
            shutil.rmtree(d)


def prepare_new(folder: Path) -> Path:
    """An empty `checkpoint.new/` for the engine's restart (rank 0, before the engine writes)."""
    d = Path(folder) / NEW
    if d.is_dir() and not d.is_symlink():
        shutil.rmtree(d)
    elif d.exists() or d.is_symlink():
        d.unlink()
    d.mkdir()
    return d


def commit(folder: Path, state: dict[str, Any]) -> None:
    """Write state.json into `checkpoint.new/` and rename it into place (rank 0)."""
    folder = Path(folder)
    atomic_write(folder / NEW / STATE, json.dumps(state, indent=1))
    if (folder / FOLDER).exists():
        if (folder / OLD).exists():
            shutil.rmtree(folder / OLD)
        (folder / FOLDER).rename(folder / OLD)
    (folder / NEW).rename(folder / FOLDER)
    if (folder / OLD).exists():
        shutil.rmtree(folder / OLD)


class Schedule:
    """When to write: every `interval` s of wall time (None: never on time), and on a signal."""

    def __init__(self, interval: float | None):
        self.interval = interval
        self.last = time.perf_counter()
        self.signal: int | None = None

    def due(self) -> bool:
        return self.interval is not None and time.perf_counter() - self.last >= self.interval

    def written(self) -> None:
        self.last = time.perf_counter()


@contextmanager
def stop_signals(schedule: Schedule) -> Iterator[Schedule]:
    """While a run goes on, SIGUSR1 and SIGTERM ask it to checkpoint and stop at the end of the
    segment it is in (only the main thread may take signals: elsewhere this does nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield schedule
        return

    def ask(signum, frame):
        schedule.signal = signum

    old = {s: signal.signal(s, ask) for s in SIGNALS}
    try:
        yield schedule
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
