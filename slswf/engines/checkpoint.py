"""Checkpoints: a case that is killed, preempted or stopped at its Slurm time limit continues
from its last checkpoint instead of starting again.

A checkpoint is a folder `checkpoint/` in the case folder, written between two run segments:
the engine's own restart (LAMMPS `write_restart`: atoms, their per-atom properties, which hold
slswf's peaks, fused times, per-particle ledger terms and enthalpies, bonds and contact history)
and `state.json` (slswf's global state: the segment reached, the ledger rows so far, side
records, the effects' work between segments, the wall time used, and a key of everything the
run depends on). It is written into `checkpoint.new/` and renamed into place, so a kill at any
moment leaves either the previous checkpoint or the new one whole. A rerun resumes only when
the key matches (`run_key`: the same resolved scene, deck, bed, initial temperatures, engine
version, number of ranks, slswf version and code); any other checkpoint is removed and the case
starts from zero.

Checkpoints are written every `numerics.checkpoint_interval` seconds of wall time (0: after
every output) and, whatever that setting, when the process receives SIGUSR1 or SIGTERM (Slurm
sends SIGUSR1 ahead of the time limit with `--signal`, SIGTERM when it preempts a job): the run
then writes a last checkpoint at the end of the segment it is in and stops with a failed
summary that says to rerun. The checkpoint and state.json are synced to disk before the rename.
A checkpoint survives only an interruption: a finished case, or one that failed otherwise,
removes it (slswf/case.py)."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import threading
import time
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .. import __version__
from ..casefolder import atomic_write

FOLDER = "checkpoint"
NEW = "checkpoint.new"
OLD = "checkpoint.old"
STATE = "state.json"
RESTART = "restart.lammps"
SIGNALS = (signal.SIGUSR1, signal.SIGTERM)
REQUIRED = {"key", "segment", "step", "time_s", "rows", "wall_time_s", "engine", "works"}


@lru_cache(maxsize=1)
def source_digest() -> str:
    """slswf's own code and templates as installed: a checkpoint is continued by the code that wrote it."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.suffix in (".py", ".lmp") and "__pycache__" not in p.parts:
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def run_key(texts: list[str], arrays: list[np.ndarray]) -> str:
    """What a checkpoint must agree with to be continued: the texts (the resolved scene, the deck,
    the engine and its version, the number of ranks) and arrays (the bed, the initial
    temperatures), slswf's version and its code."""
    h = hashlib.sha256()
    for part in (*texts, __version__, source_digest()):
        h.update(part.encode())
        h.update(b"\0")
    for a in arrays:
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
        if not isinstance(state, dict) or not REQUIRED <= set(state):
            continue
        if state["key"] == key and (d / RESTART).is_file():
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
    _fsync(folder / NEW / RESTART)  # on disk before the state that points to it
    atomic_write(folder / NEW / STATE, json.dumps(state, indent=1))
    _fsync(folder / NEW / STATE)
    if (folder / FOLDER).exists():
        if (folder / OLD).exists():
            shutil.rmtree(folder / OLD)
        (folder / FOLDER).rename(folder / OLD)
    (folder / NEW).rename(folder / FOLDER)
    if (folder / OLD).exists():
        shutil.rmtree(folder / OLD)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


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
def stop_signals() -> Iterator[Schedule]:
    """While a case runs (engine and analysis), SIGUSR1 and SIGTERM are recorded instead of
    killing the process: the engine checkpoints and stops at the end of the segment under way;
    after the engine they let the case finish. The caller stops once the case is written (only
    the main thread may take signals: elsewhere this records nothing)."""
    schedule = Schedule(None)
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
