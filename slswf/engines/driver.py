"""Running an engine: start (or resume from a checkpoint), segments of the output interval with
the effects' work between them and checkpoints where due, finish; then the shared files
(ledger.csv, particles.csv, the effects' own). Every MPI rank runs this; rank 0 writes."""
from __future__ import annotations

import signal
import time
from pathlib import Path

from ..core.progress import bar as progress_bar
from ..model import Model
from ..stability import Timestep
from ..core.errors import Interrupted
from .checkpoint import NEW, Schedule, commit, prepare_new
from .base import Engine
from .records import ledger_row, write_ledger, write_particles


def run(engine: Engine, model: Model, ts: Timestep, folder: Path, progress: bool = False, key: str = "",
        resume: dict | None = None, schedule: Schedule | None = None) -> dict:
    """Run the case into `folder`; returns the run info (run.json). With `resume` (a checkpoint's
    state, see slswf/engines/checkpoint.py) it continues from that checkpoint. `schedule` says
    when to checkpoint and records a stop signal (checkpoint.stop_signals)."""
    folder = Path(folder).resolve()
    works = [w for w in (e.between_segments(model) for e in model.effects) if w is not None]
    segments = ts.segments()
    schedule = schedule or Schedule(None)
    schedule.interval = model.scene.numerics.checkpoint_interval
    t_wall = time.perf_counter()
    used = 0.0  # wall time of the runs before the checkpoint this one continues from
    try:
        if resume is None:
            rows, first = [ledger_row(engine.start(folder))], 0
        else:
            engine.resume(folder, resume["folder"], resume["engine"])
            rows, first, used = resume["rows"], resume["segment"], resume["wall_time_s"]
            for work, saved in zip(works, resume["works"]):
                work.restore(engine, saved)
        bar = progress_bar(len(segments), model.scene.name, "output", enabled=progress and engine.rank == 0,
                           bar_format="{l_bar}{bar}| {n}/{total} outputs [{elapsed}<{remaining}] {postfix}", initial=first)
        for i in range(first, len(segments)):
            seg = engine.advance(segments[i])
            for work in works:
                work(engine, seg.time)
            rows.append(ledger_row(seg))
            bar.update(1)
            bar.set_postfix_str(f"t={seg.time * 1e3:.2f} ms Tmax={seg.t_max:.1f} K")
            if i + 1 < len(segments):
                _checkpoint_if_asked(engine, schedule, folder, key, i + 1, rows, works,
                                     used + time.perf_counter() - t_wall, seg.time, ts)
        bar.close()
        final = engine.finish()
        version = engine.version()
    finally:
        engine.close()
    wall = used + time.perf_counter() - t_wall
    if engine.rank == 0:
        write_ledger(folder, rows)
        write_particles(folder, model, final)
        for work in works:
            work.write(folder)
    return {"wall_time_s": wall, "steps": ts.steps, "timestep_s": ts.dt, "particles": model.bed.n,
            "ranks": engine.ranks, "rank": engine.rank, "engine_version": version,
            "resumed_from_step": None if resume is None else resume["step"]}


def _checkpoint_if_asked(engine: Engine, schedule: Schedule, folder: Path, key: str, segment: int,
                         rows: list, works: list, wall: float, t: float, ts: Timestep) -> None:
    """Between segments: write a checkpoint when one is due or a signal asked for it (every rank
    decides the same: any rank's signal or clock counts), and stop after it on a signal."""
    asked = not engine.agree(schedule.signal is None)
    if not engine.checkpoints:
        if asked:
            raise Interrupted(f"interrupted by a signal at t = {t:.6g} s; the {engine.name} engine writes no "
                              f"checkpoints: a rerun starts the case again")
        return
    due = not engine.agree(not schedule.due())  # any rank's clock
    if not (asked or due):
        return
    failed = _on_rank_0(engine, lambda: prepare_new(folder))  # every rank learns of a failure: no rank waits for ever
    if failed is None:
        state = {"key": key, "segment": segment, "step": sum(ts.segments()[:segment]), "time_s": t, "rows": rows,
                 "wall_time_s": wall, "engine": engine.checkpoint(folder / NEW),
                 "works": [w.state() for w in works]}
        failed = _on_rank_0(engine, lambda: commit(folder, state))
    if failed is not None:
        raise RuntimeError(f"cannot write a checkpoint into {folder}: {failed}")
    schedule.written()
    if asked:
        name = signal.Signals(schedule.signal).name if schedule.signal is not None else "a signal on another rank"
        raise Interrupted(f"interrupted by {name} at t = {t:.6g} s (step {state['step']} of {ts.steps}): a "
                          f"checkpoint was written; run the case again (or `slswf resubmit` its batch) to "
                          f"continue from it")


def _on_rank_0(engine: Engine, work) -> str | None:
    """Do `work` on rank 0; every rank returns the same: None, or rank 0's error."""
    error = None
    if engine.rank == 0:
        try:
            work()
        except OSError as e:
            error = f"{type(e).__name__}: {e}"
    if engine.agree(error is None):
        return None
    return error or "rank 0 could not write it"
