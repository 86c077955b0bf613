"""One case from scene to case folder: validate, bed, time step, run, analyse, report."""
from __future__ import annotations

import shutil
import traceback
from pathlib import Path

from . import __version__
from . import bed as bed_mod
from .analysis import Case
from .casefolder import SUMMARY, atomic_write, failed_summary, write_json
from .errors import RunError
from .model import Model
from .scene import Scene
from .stability import Timestep, choose
from .units import kelvin_to_celsius


def prepare(scene: Scene, bed: bed_mod.BedData | None = None, progress: bool = False,
            initial_temperature=None) -> tuple[Model, Timestep]:
    """Everything that can refuse the scene, before any file is written."""
    from .effects import enabled

    enabled(scene)  # unknown or unavailable effects
    bed = bed or bed_mod.build(scene, progress=progress)
    model = Model(scene, bed, initial_temperature)
    return model, choose(model)


def run(scene: Scene, out: Path, bed: bed_mod.BedData | None = None, progress: bool = False,
        prepared: tuple[Model, Timestep] | None = None, engine: str = "lammps") -> dict:
    """Run a case into `out` and return its summary. Bad input raises SceneError before `out` exists
    or is touched; a failed run leaves a summary with status "failed". Under MPI every rank calls
    this; rank 0 alone writes files."""
    from ._mpi import barrier, mpi_rank
    from .engines import runner_class

    Runner = runner_class(engine)

    model, ts = prepared or prepare(scene, bed, progress)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    root = mpi_rank() == 0
    if root:
        (out / SUMMARY).unlink(missing_ok=True)  # a rerun never leaves an old "ok" beside new files
        for stale in ("timeseries.csv", "ledger.csv", "particles.csv", "dump.lammpstrj", "run.json", "traceback.txt",
                      "in.lammps", "log.lammps", "in.liggghts", "log.liggghts", "reference.json"):
            (out / stale).unlink(missing_ok=True)
        shutil.rmtree(out / "figures", ignore_errors=True)
        atomic_write(out / "scene.toml", scene.to_toml())
        if model.bed.folder is not None:
            bed_mod.copy_into(model.bed, out)
    base = {"engine": engine, "engine_version": _lammps_package_version() if engine == "lammps" else None, "particles": model.bed.n, "timestep_s": ts.dt, "steps": ts.steps}
    try:
        info = Runner(model, ts, progress=progress).run(out)
        if not root:
            barrier()  # wait while rank 0 analyses
            return {"status": "worker", "rank": info["rank"]}
        write_json(out / "run.json", {**info, "engine": engine, "engine_version": info["engine_version"],
                                       "limits": [l.__dict__ for l in ts.limits]})
        summary = summarise(out, info, info["engine_version"], model, ts, engine)
    except Exception as e:  # a failed case is recorded, never half-reported
        if not root:
            barrier()
            return {"status": "worker", "error": str(e)}
        msg = str(e) if isinstance(e, RunError) else f"{type(e).__name__}: {e}"
        if not isinstance(e, RunError):
            (out / "traceback.txt").write_text(traceback.format_exc())
        summary = failed_summary(msg, **base)
    write_json(out / SUMMARY, summary)
    barrier()
    return summary


def _lammps_package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"lammps {version('lammps')}"
    except PackageNotFoundError:
        return "lammps"


def summarise(out: Path, info: dict, version: str, model: Model, ts: Timestep, engine: str = "lammps") -> dict:
    from . import report

    case = Case(out)
    series = case.timeseries()
    atomic_write(out / "timeseries.csv", series.to_csv(index=False, float_format="%.10g"))
    peak, t_peak = case.peak()
    scene = model.scene
    summary = {
        "status": "ok", "error": None, "engine": engine, "engine_version": version, "slswf_version": __version__,
        "particles": info["particles"], "ranks": info.get("ranks", 1), "timestep_s": ts.dt, "steps": ts.steps,
        "simulated_time_s": ts.steps * ts.dt, "wall_time_s": info["wall_time_s"],
        "peak_temperature_K": peak, "peak_temperature_C": kelvin_to_celsius(peak), "time_of_peak_s": t_peak,
        "fused": case.fused(), "energy": case.energy(),
        "laser_incident_J": scene.laser.power * min(scene.laser.scan_time, ts.steps * ts.dt) if scene.effects.laser else 0.0,
        "effects": list(scene.effects.enabled),
        "timestep_limit": {"effect": ts.binding.effect, "dt_max_s": ts.binding.dt_max} if ts.binding else None,
        "bed": model.bed.info.get("stats", {}) | {"effective_conductivity_W_mK": model.effective_conductivity(),
                                                   "contact_conductance_mean_W_K": float(model.contact_conductance.mean()) if len(model.pairs) else 0.0},
    }
    sint = case.sintering()
    if sint is not None:
        summary["sintering"] = sint
    summary["figures"] = [str(p.relative_to(out)) for p in report.case_figures(case, series)]
    return summary
