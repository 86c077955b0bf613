"""One case from scene to case folder: validate, bed, time step, run, analyse, report."""
from __future__ import annotations

import signal
import time
import traceback
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from . import __version__
from . import bed as bed_mod
from .bed import BED_FILES
from . import layered, tracks, vtk_series
from .analysis import Case
from .casefolder import SUMMARY, atomic_write, merge_summary, remove_layer_folders, claim, exclusive, failed_summary, read_summary, remove_ours, write_json
from .core.paths import check_path
from .core.errors import Interrupted, RunError, SceneError
from .effects import LOSSES, REGISTRY, SOURCES
from .core.units import kelvin_to_celsius
from .deck import run_deck
from .engines import (CHECKPOINT_FOLDER, Engine, build_bed, engine_class, load_checkpoint, refuse_unsupported,
                      remove_checkpoint, run_engine, run_key, stop_signals, world_size)
from .model import Model
from .report import FIGURES, case_figures
from .scene import Scene
from .stability import Timestep, check_scene, choose

# files a run writes; a rerun into the same folder removes them first, so that nothing stale
# (above all an old "ok" summary) stands beside new results
# the files a resumed run goes on writing (the rest it writes anew at the end)
RESUMED_FILES = ["in.lammps", "log.lammps", "dump.lammpstrj", "melt.lammpstrj", "bed.bpm.data"]
RUN_FILES = ["timeseries.csv", "tracks.csv", "ledger.csv", "particles.csv", "dump.lammpstrj", "melt.lammpstrj", "run.json", "traceback.txt",
             "in.lammps", "log.lammps", "bed.bpm.data", "in.liggghts", "log.liggghts", "stdout.liggghts", "dump.liggghts",
             "exposure.liggghts", "bed.liggghts.data", "reference.json"]


def prepare(scene: Scene, bed: bed_mod.BedData | None = None, progress: bool = False,
            initial_temperature=None, engine: str = "lammps") -> tuple[Model, Timestep]:
    """Everything that can refuse the scene, before any file is written (a refusal that needs no
    bed comes before the bed is made)."""
    check_scene(scene)
    engine_cls = engine_class(engine)
    refuse_unsupported(engine_cls, scene)
    t0 = time.perf_counter()
    bed = bed or build_bed(scene, progress=progress)
    t1 = time.perf_counter()
    model = Model(scene, bed, initial_temperature)
    engine_cls.refuse(model)
    ts = choose(model)  # the limits: contacts, conductance calibration, exposure
    model.timing.update(bed_s=t1 - t0, prepare_s=time.perf_counter() - t1)
    return model, ts


def run(scene: Scene, out: Path, bed: bed_mod.BedData | None = None, progress: bool = False,
        prepared: tuple[Model, Timestep] | None = None, engine: str = "lammps",
        skip_figures: frozenset[str] = frozenset()) -> dict:
    """Run a case into `out` and return its summary. Bad input raises SceneError before `out` exists
    or is touched; a failed run leaves a summary with status "failed". Under MPI every rank calls
    this; rank 0 alone writes files. `skip_figures`: figures of the case's not to draw (a sweep's
    own figures show them for every case). A build of several layers (layers.count > 1) runs one case
    per layer (slswf/layered.py)."""
    if scene.layers.count > 1:
        if prepared is not None:
            raise SceneError("layers.count", "a build of several layers prepares each layer itself")
        if world_size() > 1:
            raise SceneError("layers.count", "a build of several layers runs on one MPI rank")
        check_scene(scene)
        refuse_unsupported(engine_class(engine), scene)
        stale = RUN_FILES + [f for e in REGISTRY.values() for f in e.outputs] + list(BED_FILES)  # of a case run there before
        return layered.run(scene, out, run_case=run, prepare=prepare, bed=bed, progress=progress, engine=engine, stale=stale)
    model, ts = prepared or prepare(scene, bed, progress, engine=engine)
    engine_cls = engine_class(engine)
    refuse_unsupported(engine_cls, scene)
    engine_cls.refuse(model)
    eng: Engine = engine_cls(model, ts)
    out = check_path(out, "--out").resolve()
    key = run_key([scene.to_toml(), run_deck(model, ts, __version__), engine, eng.version(), str(eng.ranks)],
                  [model.bed.xyz, model.bed.radius, model.t_initial])
    if eng.rank != 0:  # rank 0 alone owns and writes the folder; its refusal stops every rank
        if not eng.agree(True):
            raise SceneError("--out", f"rank 0 refused {out} (its message says why)")
        resume = _resumable(out, key, eng)
        eng.barrier()  # rank 0 clears the folder
        return _run(scene, out, model, ts, eng, engine, progress, key, resume, skip_figures)
    with ExitStack() as held:
        refusal: SceneError | None = None
        try:
            claim(out, "case")
            held.enter_context(exclusive(out))
        except SceneError as e:
            refusal = e
        if not eng.agree(refusal is None):
            raise refusal or SceneError("--out", f"another rank could not take part in the run into {out}")
        old = read_summary(out) or {}
        resume = _resumable(out, key, eng)
        kept = RESUMED_FILES if resume is not None else []  # a stopped run continues: its deck, log and dump so far stay
        remove_ours(out, [SUMMARY] + [f for f in RUN_FILES if f not in kept]
                    + [f for e in REGISTRY.values() for f in e.outputs])  # no old "ok" beside new files
        if resume is None:
            remove_checkpoint(out)
        remove_layer_folders(out)  # a case run into the folder of a build
        vtk_series.remove(out)
        figures = out / "figures"
        if figures.is_symlink():
            figures.unlink()
        elif figures.is_dir():
            # emptied: gone, as a folder this run draws nothing into would never have been made
            remove_ours(figures, FIGURES + [Path(f).name for f in old.get("figures", []) if isinstance(f, str)], prune=True)
        atomic_write(out / "scene.toml", scene.to_toml())
        if model.bed.folder is not None and resume is None:
            bed_mod.copy_into(model.bed, out)
        eng.barrier()
        return _run(scene, out, model, ts, eng, engine, progress, key, resume, skip_figures)


def _resumable(out: Path, key: str, eng: Engine) -> dict | None:
    """The checkpoint this run continues from, decided alike on every rank (before rank 0 clears)."""
    if not eng.checkpoints:
        return None
    resume = load_checkpoint(out, key)
    return resume if eng.agree(resume is not None) else None


def _run(scene: Scene, out: Path, model: Model, ts: Timestep, eng: Engine, engine: str, progress: bool,
         key: str = "", resume: dict | None = None, skip_figures: frozenset[str] = frozenset()) -> dict:
    """The run and its analysis, with SIGUSR1/SIGTERM recorded rather than fatal: in the engine they
    checkpoint and stop it; after it they let the case finish. Either way the case folder is
    written whole, then Interrupted tells the caller to stop. A checkpoint survives only an
    interruption (a checkpoint that led to a failure would fail again)."""
    root = eng.rank == 0
    base = {"engine": engine, "engine_version": eng.version(), "particles": model.bed.n, "timestep_s": ts.dt, "steps": ts.steps}
    with stop_signals() as schedule:
        try:
            t0 = time.perf_counter()
            info = run_engine(eng, model, ts, out, progress=progress, key=key, resume=resume, schedule=schedule)
            model.timing["engine_s"] = time.perf_counter() - t0
            if not root:
                eng.barrier()  # wait while rank 0 analyses
                summary = {"status": "worker", "rank": info["rank"]}
            else:
                write_json(out / "run.json", {**info, "engine": engine, "limits": [l.__dict__ for l in ts.limits]})
                summary = summarise(out, info, model, ts, engine, skip_figures)
        except Exception as e:  # a failed case is recorded, never half-reported
            if not root:
                eng.barrier()
                summary = {"status": "worker", "error": str(e)}
            else:
                msg = str(e) if isinstance(e, RunError) else f"{type(e).__name__}: {e}"
                if not isinstance(e, RunError):
                    atomic_write(out / "traceback.txt", traceback.format_exc())
                summary = failed_summary(msg, **base)
                state = load_checkpoint(out, key) if isinstance(e, Interrupted) and eng.checkpoints else None
                if state is not None:
                    summary["checkpoint"] = {"step": state["step"], "time_s": state["time_s"], "folder": CHECKPOINT_FOLDER}
        if root:
            write_json(out / SUMMARY, summary)
            if "checkpoint" not in summary:
                remove_checkpoint(out)  # whole, or failed for good: nothing to continue
            eng.barrier()
    if schedule.signal is not None:
        name = signal.Signals(schedule.signal).name
        raise Interrupted(summary.get("error") or f"stopped by {name} after the case finished (its results are complete)", out)
    return summary


def summarise(out: Path, info: dict, model: Model, ts: Timestep, engine: str = "lammps",
              skip_figures: frozenset[str] = frozenset()) -> dict:
    t_start = time.perf_counter()
    case = Case(out)
    case.add_effect_columns()
    series = case.timeseries()
    atomic_write(out / "timeseries.csv", series.to_csv(index=False, float_format="%.10g"))
    atomic_write(out / "tracks.csv", case.tracks.to_csv(index=False, float_format="%.10g"))
    peak, t_peak = case.peak()
    scene = model.scene
    energy = case.energy()
    check_energy(energy, scene, ts, engine, model)
    summary = {
        "status": "ok", "error": None, "engine": engine, "engine_version": info["engine_version"], "slswf_version": __version__,
        "particles": info["particles"], "ranks": info.get("ranks", 1), "timestep_s": ts.dt, "steps": ts.steps,
        "simulated_time_s": ts.steps * ts.dt, "wall_time_s": info["wall_time_s"],
        "peak_temperature_K": peak, "peak_temperature_C": kelvin_to_celsius(peak), "time_of_peak_s": t_peak,
        "fused": case.fused() | tracks.summary(case.tracks), "energy": energy, "degraded_particles": case.degraded(), "warnings": case.warnings(),
        "effects": list(scene.effects.enabled),
        "timestep_limit": {"effect": ts.binding.effect, "dt_max_s": ts.binding.dt_max} if ts.binding else None,
        "bed": model.bed.info.get("stats", {}) | {"effective_conductivity_W_mK": model.effective_conductivity(),
                                                   "contact_conductance_mean_W_K": float(model.contact_conductance.mean()) if len(model.pairs) else 0.0,
                                                   **(model.calibration if scene.effects.conduction or scene.effects.plate else {})},
    }
    if scene.effects.conduction or scene.effects.plate:
        c = model.calibration
        target, have = c["powder_conductivity_W_mK"], c["network_conductivity_W_mK"]
        if c["contact_radius_ratio_from"] == "scene" and target and abs(have - target) > 0.1 * target:
            summary["warnings"].append(f"the bed conducts {have:.3g} W/(m K) with contact_radius_ratio {c['contact_radius_ratio']:g}; "
                                       f"material.powder_conductivity says {target:.3g}: leave contact_radius_ratio out to "
                                       "solve for it on this bed")
    for e in model.effects:
        merge_summary(summary, e.summary(case))
    t_figures = time.perf_counter()
    summary["figures"] = [str(p.relative_to(out)) for p in case_figures(case, series, skip_figures)]
    if scene.output.vtk:
        summary["vtk"] = [str(p.relative_to(out)) for p in vtk_series.write(case)]
    t_end = time.perf_counter()
    # where the time went: bed (made or read), prepare (model, limits, calibration), engine, analysis
    # (dump, timeseries, summary), figures (with the movie and the VTK series when asked)
    summary["timing"] = {"bed_s": model.timing.get("bed_s"), "prepare_s": model.timing.get("prepare_s"),
                         "engine_s": model.timing.get("engine_s", info["wall_time_s"]),
                         "analysis_s": t_figures - t_start, "figures_s": t_end - t_figures}
    return summary


def check_energy(energy: dict, scene: Scene, ts: Timestep, engine: str, model: Model | None = None) -> None:
    """A result whose energy does not add up is not a result: the run fails with the numbers. The
    mismatch is taken relative to the run's energy scale (the beam's A P t, the heat moved, the
    initial temperature spread), so that round-off on a run where almost nothing happened passes."""
    tol = engine_class(engine).balance_tolerance
    net = sum(energy[t] for t in SOURCES) - sum(energy[t] for t in LOSSES)
    effects = [REGISTRY[n] for n in scene.effects.enabled]
    most = sum(e.max_energy(scene) for e in effects)
    spread = float(np.sum(model.capacity) * np.ptp(model.t_initial)) if model is not None else 0.0
    content = 1e-9 * float(np.sum(model.capacity * model.t_initial)) if model is not None else 0.0  # round-off of T itself
    scale = max(sum(energy[t] for t in SOURCES), sum(abs(energy[t]) for t in LOSSES), abs(energy["stored_J"]), most, spread, content)
    if scale > 0 and abs(energy["stored_J"] - net) > tol * scale:
        raise RunError(f"the energy ledger does not close: stored {energy['stored_J']:.6g} J against {net:.6g} J absorbed "
                       f"minus lost (mismatch {abs(energy['stored_J'] - net) / scale:.3g} of the run's energy, above {tol:g} "
                       f"for the {engine} engine)")
    for e in effects:  # no source may deliver more than it can
        if e.ledger_term in SOURCES and energy[e.ledger_term] > e.max_energy(scene) * (1 + 1e-6) + 1e-300:
            raise RunError(f"{e.ledger_term} is {energy[e.ledger_term]:.6g} J, more than the effect {e.name!r} can deliver "
                           f"({e.max_energy(scene):.6g} J): its exposure is not resolved")
