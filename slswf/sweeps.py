"""Sweeps: one case folder per grid point, run in parallel over the cores, then `sweep.csv` and
comparison figures. Rerunning into the same folder skips finished cases (summary.json says ok and
the resolved scene is unchanged) and reruns failed or missing ones."""
from __future__ import annotations

import itertools
import os
import re
import signal
import sys
import threading
import tomllib
from concurrent.futures import BrokenExecutor, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Iterator

import pandas as pd

from . import bed as bed_mod
from . import case
from . import scene as scene_mod
from . import report, sweep_report
from .analysis import Case
from .casefolder import atomic_write, claim, exclusive, failed_summary, read_summary, write_json
from .core.errors import Interrupted, SceneError
from .core.signals import sigterm_raises
from .core.progress import bar as progress_bar
from .core.paths import check_path
from .effects import REGISTRY
from .engines import build_bed, preload_lammps
from .stability import check_scene

SWEEP_COLUMNS = ["power_W", "speed_m_s", "status", "peak_temperature_K", "peak_temperature_C", "fused_particles",
                 "fused_area_m2", "fused_width_m", "fused_depth_m", "energy_balance_error", "wall_time_s", "case_dir"]
EXTRA_COLUMNS = ["fused_length_m", "fused_taken_at_s", "time_of_peak_s", "laser_absorbed_J", "particles", "timestep_s",
                 "degraded_particles", "error"]

# a sweep with hatched scans: the tracks' overlap and joining, and the area energy density P/(v h_s);
# with several layers also interlayer_bonded_min (the fewest fused particles of a layer touching fused ones of the
# layer below, over the layers: 0 where some layer did not bond)
HATCH_COLUMNS = ["fused_tracks", "track_overlap_fraction", "tracks_joined", "area_energy_density_J_m2"]


@dataclass(frozen=True)
class Point:
    values: tuple[tuple[str, Any], ...]  # (key.path, value) in grid order

    @property
    def overrides(self) -> list[str]:
        return [f"{k}={_toml_value(v)}" for k, v in self.values]

    @property
    def folder_name(self) -> str:
        """E.g. power-2_speed-0.5: exact (a value is written in full where the short form would
        round it), so that two grid points never share a folder."""
        parts = []
        for k, v in self.values:
            leaf = k.split(".")[-1]
            parts.append(f"{leaf}-{_exact(v)}")
        name = "_".join(parts) or "base"
        return re.sub(r"[^A-Za-z0-9_.+-]", "_", name)


def _exact(v: Any) -> str:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    short = f"{v:g}"
    return short if float(short) == v else repr(float(v))


def _toml_value(v: Any) -> str:
    return repr(v) if isinstance(v, (int, float)) else f'"{v}"'


def parse_list(text: str, field: str) -> list[Any]:
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            raise SceneError(field, f"empty value in list {text!r}")
        try:
            out.append(tomllib.loads(f"v = {item}")["v"])
        except tomllib.TOMLDecodeError:
            out.append(item)
    return out


def grid(power: str | None, speed: str | None, extra: list[str]) -> list[Point]:
    """The grid points of the CLI's --power, --speed and --grid strings."""
    return points(axes(power, speed, extra))


def axes(power: str | None, speed: str | None, extra: list[str]) -> list[tuple[str, list[Any]]]:
    """(key.path, values) of the CLI's --power, --speed and --grid strings, in that order."""
    axes: list[tuple[str, list[Any]]] = []
    if power is not None:
        axes.append(("laser.power", parse_list(power, "--power")))
    if speed is not None:
        axes.append(("laser.speed", parse_list(speed, "--speed")))
    for g in extra:
        if "=" not in g:
            raise SceneError(g, "--grid takes key.path=v1,v2,...")
        k, vals = g.split("=", 1)
        axes.append((k.strip(), parse_list(vals, k.strip())))
    return axes


def points(axes: list[tuple[str, list[Any]]]) -> list[Point]:
    """Every combination of the axes' values, (key.path, values) in grid order; no axes: one point."""
    for k, values in axes:
        if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
            raise SceneError(k, f"give a list of values, not {values!r}")
    axes = [(k, list(values)) for k, values in axes]
    for k, values in axes:
        if not values:
            raise SceneError(k, "give at least one value")
    keys = [k for k, _ in axes]
    if len(set(keys)) != len(keys):
        raise SceneError(keys[0], "the same field appears twice in the grid")
    for k, values in axes:
        names = [_exact(v) for v in values]
        if len(set(names)) != len(names):
            field = {"laser.power": "--power", "laser.speed": "--speed"}.get(k, k)
            raise SceneError(field, f"the list {', '.join(map(str, values))} holds the same value twice")
    return [Point(tuple(zip(keys, combo))) for combo in itertools.product(*[v for _, v in axes])] or [Point(())]


def resolve(scene_path: str | None, base_overrides: list[str], points: list[Point]) -> list[scene_mod.Scene]:
    """Validate every grid point before anything runs: a bad value fails the whole sweep with exit 2."""
    return resolve_tables(scene_mod.apply_overrides(scene_mod.read(scene_path), base_overrides), points)


def resolve_tables(raw: dict[str, Any], points: list[Point]) -> list[scene_mod.Scene]:
    """The scene of every grid point from the base scene's tables (as read, before defaults)."""
    return [scene_mod.from_dict(scene_mod.set_values(raw, dict(p.values))) for p in points]


def check_stability(scenes: list[scene_mod.Scene], beds: dict[str, bed_mod.BedData]) -> None:
    """Refuse an unstable explicit time step at any grid point before the first case runs."""
    for s in scenes:
        if s.numerics.timestep != "auto":
            case.prepare(s, bed=beds[bed_mod.bed_key(s)])


def _run_one(scene_dict: dict, bed_folder: str, out: str, skip_figures: frozenset[str] = frozenset()) -> dict:
    try:
        scene = scene_mod.from_dict(scene_dict)
        bed = bed_mod.load(Path(bed_folder))
        return case.run(scene, Path(out), bed=bed, skip_figures=skip_figures)
    except Interrupted:  # a signal: the case wrote its own folder (with a checkpoint); the sweep stops (_run)
        raise
    except Exception as e:  # any failure is this case's record; the sweep goes on
        summary = failed_summary(str(e) if isinstance(e, SceneError) else f"{type(e).__name__}: {e}")
        write_json(Path(out) / "summary.json", summary)
        return summary


def _run_in_worker(scene_dict: dict, bed_folder: str, out: str, skip_figures: frozenset[str] = frozenset()) -> dict:
    """_run_one in a sweep's worker: within the case Ctrl-C interrupts it and SIGTERM stops it as in
    the sweep's own process (the case's run checkpoints and stops; before it, Interrupted); idle
    again, the worker ignores both (_warm_worker), and the pool's shutdown ends it."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # from the idle worker's SIG_IGN: sigterm_raises takes only the default
    try:
        with sigterm_raises(lambda _: "stopped by SIGTERM before or after the case's run: run the sweep again"):
            return _run_one(scene_dict, bed_folder, out, skip_figures)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _draw_missing_figures(folder: Path, scene: scene_mod.Scene, skip: frozenset[str]) -> None:
    """A case an earlier run of the sweep finished gets the figures that run left to the sweep's
    own and this one asks for (--all-case-figures); its summary.json `figures` lists them too."""
    summary = read_summary(folder) or {}
    have = {Path(f).name for f in summary.get("figures", [])}
    missing = set(sweep_report.SHOWN_FOR_EVERY_CASE) - skip - have
    if not scene.output.figures or not missing:
        return
    drawn = report.save_figures(Case(folder), pd.read_csv(folder / "timeseries.csv"), skip=frozenset(report.FIGURES) - missing)
    added = [str(p.relative_to(folder)) for p in drawn]
    write_json(folder / "summary.json", {**summary, "figures": summary.get("figures", []) + added})


def _finished(folder: Path, scene: scene_mod.Scene) -> bool:
    s = read_summary(folder)
    return bool(s) and s.get("status") == "ok" and _same_scene(folder, scene)


def _same_scene(folder: Path, scene: scene_mod.Scene) -> bool:
    try:
        return (folder / "scene.toml").read_text() == scene.to_toml()
    except (OSError, UnicodeDecodeError):
        return False


def run(scene_path: str | None, out: Path, points: list[Point], scenes: list[scene_mod.Scene], jobs: int | None = None,
        force: bool = False, progress: bool = True, all_case_figures: bool = False) -> pd.DataFrame:
    """Run the grid into `out` (a new, empty or slswf sweep folder; one sweep at a time). The cases
    draw only the figures that no sweep figure shows for every case (sweep_report.SHOWN_FOR_EVERY_CASE),
    or all of theirs with `all_case_figures`."""
    out = check_path(out, "--out")
    claim(out, "sweep")
    skip = frozenset() if all_case_figures else frozenset(sweep_report.SHOWN_FOR_EVERY_CASE)
    with exclusive(out):
        return _run(out, points, scenes, jobs, force, progress, skip)


def _run(out: Path, points: list[Point], scenes: list[scene_mod.Scene], jobs: int | None, force: bool, progress: bool,
         skip: frozenset[str]) -> pd.DataFrame:
    for s in scenes:  # what the scene alone shows wrong, at any grid point, before any bed is made
        check_scene(s)
    pending = [(p, s) for p, s in zip(points, scenes) if force or not _finished(out / p.folder_name, s)]
    waiting = {p.folder_name for p, _ in pending}
    for p, s in zip(points, scenes):
        if p.folder_name not in waiting:  # kept as it is, but for the figures this run asks for and it lacks
            _draw_missing_figures(out / p.folder_name, s, skip)
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(pending) or 1))
    if jobs == 1:
        beds, todo = _beds_and_folders(out, scenes, pending, progress)
        bar = progress_bar(len(points), "sweep", "case", enabled=progress, initial=len(points) - len(todo))
        for p, s, folder in todo:
            _run_one(s.to_dict(), str(beds[bed_mod.bed_key(s)].folder), str(folder), skip)
            bar.update(1)
        bar.close()
        return _table_and_figures(out, points, scenes)
    # SIGTERM (a time limit, `kill`, the process group stopped as one) stops the sweep as Ctrl-C
    # does: by its default action the sweep's process died and left its workers running on
    stop = "stopped by SIGTERM: the running cases write their checkpoints and stop"
    with sigterm_raises(lambda _: stop) as term, _workers_without_the_main_script(), \
            ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"), initializer=_warm_worker) as pool:
        try:
            for _ in range(jobs):  # start every worker now: their imports (2 s each) overlap making the bed below
                pool.submit(_ready)
            beds, todo = _beds_and_folders(out, scenes, pending, progress)
            if term.received:  # a SIGTERM whose exception was lost (raised in a finalizer while a bed was made)
                raise Interrupted(stop)
            bar = progress_bar(len(points), "sweep", "case", enabled=progress, initial=len(points) - len(todo))
            futs = {pool.submit(_run_in_worker, s.to_dict(), str(beds[bed_mod.bed_key(s)].folder), str(folder), skip): folder
                    for p, s, folder in todo}
            for fut in as_completed(futs):
                try:
                    fut.result()
                except Interrupted:  # a signal: the case wrote its folder; stop the sweep below (a rerun continues)
                    raise
                except Exception as e:  # a crashed worker still leaves a failed record
                    write_json(futs[fut] / "summary.json", failed_summary(f"{type(e).__name__}: {e}"))
                bar.update(1)
            bar.close()
            return _table_and_figures(out, points, scenes, pool)
        except (KeyboardInterrupt, Interrupted):  # Ctrl-C (the sweep's own, or one a worker's case sent back), SIGTERM
            term.ignore()  # a second SIGTERM, as a second Ctrl-C, while the workers stop
            with _no_second_interrupt():  # the terminal's Ctrl-C reaches every process: it comes more than once
                _stop_workers(pool)
                pool.shutdown(wait=True)
            raise


def _beds_and_folders(out: Path, scenes: list[scene_mod.Scene], pending: list[tuple[Point, scene_mod.Scene]],
                      progress: bool) -> tuple[dict[str, bed_mod.BedData], list]:
    """Each distinct bed, made once (or loaded from the cache) before any case runs; the
    refusal of an unstable explicit step at any grid point; then the case folders to run, claimed
    (a failure is recorded there too)."""
    beds: dict[str, bed_mod.BedData] = {}
    for s in scenes:
        key = bed_mod.bed_key(s)
        if key not in beds:
            beds[key] = build_bed(s, progress=progress)
    check_stability(scenes, beds)
    todo = [(p, s, claim(out / p.folder_name, "case", field=f"{out} case folder")) for p, s in pending]
    return beds, todo


@contextmanager
def _no_second_interrupt() -> Iterator[None]:
    """SIGINT ignored meanwhile (in the main thread, where Python takes signals)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Ctrl-C or SIGTERM in the sweep: no further case starts, and each worker gets SIGTERM, on
    which a case that is running writes a checkpoint at its next output and stops (a rerun goes on
    from it); an idle worker ignores it. The pool's shutdown then ends them, once their cases have
    stopped."""
    procs = list((getattr(pool, "_processes", None) or {}).values())  # no public list; gone after shutdown
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()


def _warm_worker() -> None:
    """A sweep worker's start: the imports a case needs (slswf, matplotlib, scipy, LAMMPS' module),
    done while the parent pours the bed rather than after it. An idle worker ignores Ctrl-C and
    SIGTERM: the sweep's process takes them and stops the pool, whose shutdown ends the worker (a
    worker waiting for work would die of Ctrl-C with a traceback on the terminal, and one killed
    by SIGTERM broke the pool, whose shutdown then waited for ever on a worker still sending its
    stopped case's result)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    preload_lammps()  # slswf, matplotlib and scipy came with this module's imports


def _ready() -> None:
    """A task that only makes the pool start a worker (whose initializer is `_warm_worker`)."""


def _table_and_figures(out: Path, points: list[Point], scenes: list[scene_mod.Scene], pool: ProcessPoolExecutor | None = None) -> pd.DataFrame:
    """sweep.csv, then the comparison figures (in the sweep's warm workers where it has them)."""
    table = collect(out, points, scenes)
    try:
        sweep_report.figures(out, table, pool)
    except BrokenExecutor:  # a worker died with its case (recorded as failed): draw them here
        sweep_report.figures(out, table)
    return table


@contextmanager
def _workers_without_the_main_script() -> Iterator[None]:
    """Spawned workers import the parent's __main__ again by its path, so a user's script that
    calls slswf.sweep() without an `if __name__ == "__main__":` guard would run again in every
    worker. The workers need only slswf (`_run_in_worker`), so they start without it."""
    main = sys.modules.get("__main__")
    hidden = {k: getattr(main, k) for k in ("__file__", "__spec__") if getattr(main, k, None) is not None}
    for k in hidden:  # a script by its path, or a module run with -m by its name
        setattr(main, k, None)
    try:
        yield
    finally:
        for k, v in hidden.items():
            setattr(main, k, v)


def row(folder: Path, scene: scene_mod.Scene, point: Point) -> dict:
    s = read_summary(folder) or failed_summary("no summary.json: the case did not finish")
    if s.get("status") == "ok" and not _same_scene(folder, scene):
        s = failed_summary("the case folder holds the result of another scene (scene.toml differs): rerun the sweep")
    fused = s.get("fused") or {}
    energy = s.get("energy") or {}
    r = {
        "power_W": scene.laser.power, "speed_m_s": scene.laser.speed, "status": s.get("status", "failed"),
        "peak_temperature_K": s.get("peak_temperature_K"), "peak_temperature_C": s.get("peak_temperature_C"),
        "fused_particles": fused.get("particles"), "fused_area_m2": fused.get("area_m2"),
        "fused_width_m": fused.get("width_m"), "fused_depth_m": fused.get("depth_m"),
        "energy_balance_error": energy.get("balance_error"), "wall_time_s": s.get("wall_time_s"),
        "case_dir": folder.name,
        "fused_length_m": fused.get("length_m"), "fused_taken_at_s": fused.get("taken_at_s"),
        "time_of_peak_s": s.get("time_of_peak_s"), "laser_absorbed_J": energy.get("laser_absorbed_J"),
        "particles": s.get("particles"), "timestep_s": s.get("timestep_s"), "degraded_particles": s.get("degraded_particles"),
        "error": s.get("error"),
    }
    if scene.laser.pattern == "hatch":
        r.update({"fused_tracks": fused.get("tracks"), "track_overlap_fraction": fused.get("track_overlap_fraction"),
                  "tracks_joined": fused.get("tracks_joined"),
                  "area_energy_density_J_m2": scene.laser.power / (scene.laser.speed * scene.laser.hatch_spacing)})
    if scene.layers.count > 1:
        bonded = fused.get("interlayer_bonded")
        r["interlayer_bonded_min"] = min(bonded) if s.get("status") == "ok" and bonded else None  # the weakest interface
    for col, path in effect_columns(scenes_of_sweep=[scene]).items():
        value = s
        for key in path:
            value = value.get(key) if isinstance(value, dict) else None
        r[col] = value
    for k, v in point.values:
        if k not in ("laser.power", "laser.speed"):
            r[k] = v
    return r


def effect_columns(scenes_of_sweep: list[scene_mod.Scene]) -> dict[str, tuple[str, ...]]:
    """sweep.csv columns of the effects enabled in any of the cases: column -> path in summary.json."""
    on = {n for s in scenes_of_sweep for n in s.effects.enabled}
    return {c: p for n, e in REGISTRY.items() if n in on for c, p in e.table_columns().items()}


def collect(out: Path, points: list[Point], scenes: list[scene_mod.Scene]) -> pd.DataFrame:
    rows = [row(out / p.folder_name, s, p) for p, s in zip(points, scenes)]
    grid_cols = [k for k, _ in points[0].values if k not in ("laser.power", "laser.speed")] if points else []
    scan = HATCH_COLUMNS if any(s.laser.pattern == "hatch" for s in scenes) else []
    scan = scan + (["interlayer_bonded_min"] if any(s.layers.count > 1 for s in scenes) else [])
    table = pd.DataFrame(rows, columns=SWEEP_COLUMNS + grid_cols + EXTRA_COLUMNS[:-1] + scan + list(effect_columns(scenes)) + ["error"])
    atomic_write(out / "sweep.csv", table.to_csv(index=False, float_format="%.8g"))
    return table
