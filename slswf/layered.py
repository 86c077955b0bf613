"""A build of several layers (`layers.count` > 1): layer by layer, a case of its own in
`<out>/layer_<k>/` (scan, then `layers.interlayer_time` of cooling; the last layer the scene's
cool-down), then a blade spreads the next layer over it (slswf/engines/lammps/recoat.py) and the
next case starts from the temperatures the last one ended with, the new powder at the preheat.
The build folder then holds what one case folder holds, over the whole build: particles.csv
(every particle's peak over all layers, its first fused time, its energies summed, its powder
`layer`), ledger.csv and timeseries.csv on one clock, tracks.csv layer by layer, run.json (the
layers' start times), summary.json (with `layers` and `fused.layers`, `fused.interlayer_bonded`)
and figures/tracks_cross_section.png. The layers' own folders keep their dumps and figures.

The recoat itself takes no simulated time: `interlayer_time` is the cooling between a layer's
scan and the next layer's; the new powder arrives at the preheat temperature."""
from __future__ import annotations

import json
import signal
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from . import __version__
from . import bed as bed_mod
from . import tracks, vtk_series
from .analysis import Case
from .casefolder import (SUMMARY, atomic_write, claim, exclusive, failed_summary, merge_summary, read_summary, remove_layer_folders,
                         remove_ours, write_json)
from .core.csvtext import csv_text
from .core.errors import Interrupted, SceneError
from .core.signals import sigterm_raises
from .core.figures import save
from .core.geometry import touching_pairs
from .core.paths import check_path
from .core.units import kelvin_to_celsius
from .effects import LEDGER_TERMS, SIDE_TERMS
from .engines import build_bed, remove_checkpoint, spread_layer, spread_speed_limit as speed_limit
from .report import FIGURES
from .scene import Scene, from_dict

BUILD_FILES = ["particles.csv", "ledger.csv", "timeseries.csv", "tracks.csv", "run.json", "scene.toml"]


def layer_scene(scene: Scene, k: int, contact_radius_ratio: float | None = None) -> Scene:
    """Layer k's case: one layer, cooling `interlayer_time` after its scan (the last: the cool-down),
    with the contact radius ratio the first layer's bed was calibrated to, where given (the layers
    below keep the conductances they had)."""
    d = scene.to_dict()
    d["layers"]["count"] = 1
    if k < scene.layers.count:
        d["numerics"]["cooldown"] = scene.layers.interlayer_time
    if contact_radius_ratio is not None:
        d["material"]["contact_radius_ratio"] = contact_radius_ratio
    d["name"] = f"{scene.name}-layer{k}"[:64]
    return from_dict(d)


def check_blade(scene: Scene, bed: bed_mod.BedData) -> float:
    """The fastest blade the bed's contacts take (m/s); SceneError if the scene's is faster."""
    fastest = speed_limit(bed)
    if scene.layers.recoater_speed > fastest:
        raise SceneError("layers.recoater_speed", f"{scene.layers.recoater_speed:g} m/s: a blade faster than {fastest:.3g} m/s "
                                                  "drives the powder it meets more than 0.2 radii into it with this bed's contact "
                                                  "stiffness; lower the speed")
    return fastest


def run(scene: Scene, out: Path, *, run_case: Callable[..., dict], prepare: Callable, bed: bed_mod.BedData | None = None,
        progress: bool = False, engine: str = "lammps", stale: list[str] | None = None) -> dict:
    """Run the build into `out` and return its summary (status "failed" with the layer that failed).
    `stale`: the files a single case run into `out` before would have left (removed first)."""
    out = check_path(out, "--out").resolve()
    t0 = time.perf_counter()
    first = layer_scene(scene, 1)
    current = bed or build_bed(first, progress=progress)
    bed_s = time.perf_counter() - t0
    prepared = prepare(first, bed=current, progress=progress, engine=engine)  # refusals before the folder is touched
    check_blade(scene, current)
    claim(out, "case")
    with exclusive(out):
        same = _same_build(out, scene)  # (before its scene.toml is removed below)
        done = _kept_layers(out, scene, engine) if same else []
        remove_ours(out, [SUMMARY] + BUILD_FILES + list(stale or []))  # nothing of an earlier run beside the build's files
        remove_layer_folders(out, keep=len(done) + 1 if same else 0)  # the next one may hold a checkpoint
        remove_checkpoint(out)
        vtk_series.remove(out)
        if (out / "figures").is_dir() and not (out / "figures").is_symlink():
            remove_ours(out / "figures", FIGURES, prune=True)  # emptied: gone (made again if this run draws)
        atomic_write(out / "scene.toml", scene.to_toml())
        # SIGTERM or a batch system's SIGUSR1 between the layers' runs (a spread, a preparation, the
        # merge) stops the build as it stops a layer, where it would have killed it without a word
        with sigterm_raises(lambda name: f"build stopped by {name} between layers: {_again(scene)}", (signal.SIGTERM, signal.SIGUSR1)):
            return _layers(scene, out, done, current, prepared, run_case=run_case, prepare=prepare, progress=progress, engine=engine,
                           t0=t0, bed_s=bed_s)


def _again(scene: Scene) -> str:
    return f"run the same command again to continue the build of {scene.layers.count} layers (the layers it finished are kept)"


def _layers(scene: Scene, out: Path, done: list, current: bed_mod.BedData, prepared, *, run_case: Callable[..., dict],
            prepare: Callable, progress: bool, engine: str, t0: float, bed_s: float) -> dict:
    """The layers, from the first one `done` does not hold, then the build's files."""
    chi = None
    stages: list[dict] = []
    start = 0.0
    for k in range(1, scene.layers.count + 1):
        s_k = layer_scene(scene, k, chi)
        t_spread = 0.0
        if k <= len(done):  # finished by an earlier run of this build, which stopped or failed later on
            summary, current = done[k - 1]
            stages.append(_stage(k, start, current, summary, 0.0) | {"resumed": True})
            chi = _chi(scene, k, summary, chi)
            start += float(summary["simulated_time_s"])
            continue
        if k > 1:
            try:  # a spread or a layer that cannot start fails the build, with a summary that says where
                parts = pd.read_csv(out / f"layer_{k - 1}" / "particles.csv")
                t_s = time.perf_counter()
                current = spread_layer(scene, current, parts[["x_m", "y_m", "z_m"]].to_numpy(), k)
                t_spread = time.perf_counter() - t_s
                fresh = np.full(current.n - len(parts), scene.bed.temperature)
                temperature = np.r_[parts["final_temperature_K"].to_numpy(), fresh]
                prepared = prepare(s_k, bed=current, progress=progress, initial_temperature=temperature, engine=engine)
            except Interrupted:  # a signal (SIGTERM while the layer was spread): a stop, not a failure
                raise
            except Exception as e:
                failed = failed_summary(f"layer {k}: spreading or preparing it: {type(e).__name__}: {e}", engine=engine, layers=stages)
                write_json(out / SUMMARY, failed)
                return failed
        try:
            summary = run_case(s_k, out / f"layer_{k}", bed=current, prepared=prepared, engine=engine, progress=progress)
        except Interrupted as e:  # the layer stopped by a signal (with its checkpoint), or finished: the build stops
            done_k = (read_summary(out / f"layer_{k}") or {}).get("status") == "ok"
            where = f"after layer {k} of {scene.layers.count}" if done_k else f"in layer {k} of {scene.layers.count}"
            raise Interrupted(f"build stopped {where} ({e}): {_again(scene)}") from None
        stages.append(_stage(k, start, current, summary, t_spread))
        chi = _chi(scene, k, summary, chi)
        if summary.get("status") != "ok":
            failed = failed_summary(f"layer {k}: {summary.get('error')}", engine=engine, layers=stages)
            write_json(out / SUMMARY, failed)
            return failed
        start += float(summary["simulated_time_s"])
    result = merge(out, scene, stages, engine, time.perf_counter() - t0, bed_s)
    write_json(out / SUMMARY, result)
    return result


def _stage(k: int, start: float, bed: bed_mod.BedData, summary: dict, spread_wall: float) -> dict:
    """Layer k's entry in the build's run.json `layers` and summary.json."""
    return {"layer": k, "folder": f"layer_{k}", "t_start_s": start, "particles": bed.n, "timestep_s": summary.get("timestep_s"),
            "simulated_time_s": summary.get("simulated_time_s"), "wall_time_s": summary.get("wall_time_s"),
            "spread_wall_s": spread_wall, "spread": bed.info.get("spread")}


def _chi(scene: Scene, k: int, summary: dict, chi: float | None) -> float | None:
    """The contact radius ratio the later layers take: the one layer 1's bed was calibrated to."""
    if k == 1 and (scene.effects.conduction or scene.effects.plate):
        return (summary.get("bed") or {}).get("contact_radius_ratio")
    return chi


def _same_build(out: Path, scene: Scene) -> bool:
    """`out` holds a build of this scene that did not finish (its scene.toml the same, its
    summary.json absent or not ok): a run of it again goes on where it stopped."""
    try:
        same = (out / "scene.toml").read_text() == scene.to_toml()
    except (OSError, UnicodeDecodeError):
        return False
    return same and (read_summary(out) or {}).get("status") != "ok"


def finished_layers(out: Path, scene: Scene, engine: str) -> list[tuple[dict, bed_mod.BedData]]:
    """(summary, bed) of each layer, from the first, that an earlier run of this same build
    finished, where that build did not finish (stopped by a signal, killed, or failed at a later
    layer): a rerun goes on after them instead of running them again. A layer counts when its
    summary is ok, from the same engine, its scene.toml the one this build gives it, and its bed
    and the files the next layer and the merge read are whole (_layer_files_whole). A build that
    finished runs again from the start, as a case does."""
    return _kept_layers(out, scene, engine) if _same_build(out, scene) else []


def _kept_layers(out: Path, scene: Scene, engine: str) -> list[tuple[dict, bed_mod.BedData]]:
    """finished_layers of a folder already known to hold an unfinished build of `scene`."""
    done: list[tuple[dict, bed_mod.BedData]] = []
    chi = None
    for k in range(1, scene.layers.count + 1):
        folder = out / f"layer_{k}"
        summary = read_summary(folder) or {}
        try:
            same = (folder / "scene.toml").read_text() == layer_scene(scene, k, chi).to_toml()
            if not same or summary.get("status") != "ok" or summary.get("engine") != engine:
                break
            bed = bed_mod.load(folder)
            whole = _layer_files_whole(folder, bed.n)
        except (OSError, UnicodeDecodeError, bed_mod.CorruptBed):
            break
        if not whole:
            break
        done.append((summary, bed))
        chi = _chi(scene, k, summary, chi)
    return done


def _layer_files_whole(folder: Path, n: int) -> bool:
    """The files of a finished layer that the next layer and the merge read, readable: particles.csv
    with a row per particle of the layer's bed, ledger.csv and timeseries.csv with rows, run.json."""
    try:
        parts = pd.read_csv(folder / "particles.csv")
        ok = len(parts) == n and {"x_m", "y_m", "z_m", "final_temperature_K", "peak_temperature_K"} <= set(parts.columns)
        ok = ok and not parts[["x_m", "y_m", "z_m", "final_temperature_K"]].isna().to_numpy().any()
        ok = ok and all(len(pd.read_csv(folder / name)) > 0 for name in ("ledger.csv", "timeseries.csv"))
        json.loads((folder / "run.json").read_text())
    except (OSError, ValueError, UnicodeDecodeError, pd.errors.ParserError):  # (EmptyDataError is a ValueError)
        return False
    return ok


def merge(out: Path, scene: Scene, stages: list[dict], engine: str, wall: float, bed_s: float) -> dict:
    """The build folder's files from its layers' case folders."""
    t_merge = time.perf_counter()
    n_final = stages[-1]["particles"]
    peak = np.full(n_final, -np.inf)
    t_peak = np.zeros(n_final)
    t_fused = np.full(n_final, np.nan)
    energies: dict[str, np.ndarray] = {}
    ledgers, series = [], []
    carry: dict[str, float] = {}
    for st in stages:
        folder, t0 = out / st["folder"], st["t_start_s"]
        p = pd.read_csv(folder / "particles.csv")
        n = len(p)
        hotter = p["peak_temperature_K"].to_numpy() > peak[:n]
        peak[:n][hotter] = p["peak_temperature_K"].to_numpy()[hotter]
        t_peak[:n][hotter] = p["time_of_peak_s"].to_numpy()[hotter] + t0
        first = np.isnan(t_fused[:n]) & p["time_fused_s"].notna().to_numpy()
        t_fused[:n][first] = p["time_fused_s"].to_numpy()[first] + t0
        for c in p.columns:
            if c.endswith("_J"):
                energies.setdefault(c, np.zeros(n_final))[:n] += p[c].to_numpy()
        led = pd.read_csv(folder / "ledger.csv")
        ts = pd.read_csv(folder / "timeseries.csv")
        if ledgers:  # its first row is the previous layer's last
            led, ts = led.iloc[1:].copy(), ts.iloc[1:].copy()
        led["time_s"] += t0
        ts["time_s"] += t0
        for c in [*LEDGER_TERMS, *SIDE_TERMS, "stored_J"]:
            if c in led:
                led[c] += carry.get(c, 0.0)
        if "laser_absorbed_J" in ts:
            ts["laser_absorbed_J"] += carry.get("laser_absorbed_J", 0.0)
        carry = {c: float(led[c].iloc[-1]) for c in led.columns if c.endswith("_J")}
        ts.insert(len(ts.columns), "layer", st["layer"])
        ledgers.append(led)
        series.append(ts)
    last = pd.read_csv(out / stages[-1]["folder"] / "particles.csv")
    totals = [st["particles"] for st in stages]  # particles after each layer's spread: the first of layer k+1 is totals[k-1]
    layer_of = np.searchsorted(totals, np.arange(n_final), side="right") + 1
    parts = last[["id", "x_m", "y_m", "z_m", "radius_m", "exposed_area_m2", "final_temperature_K"]].copy()
    parts["peak_temperature_K"], parts["time_of_peak_s"], parts["time_fused_s"] = peak, t_peak, t_fused
    for c, v in energies.items():
        parts[c] = v
    parts["layer"] = layer_of
    atomic_write(out / "particles.csv", csv_text(parts))
    atomic_write(out / "ledger.csv", pd.concat(ledgers).to_csv(index=False))
    layer1 = json.loads((out / stages[0]["folder"] / "run.json").read_text())
    write_json(out / "run.json", {"engine": engine, "timestep_s": layer1["timestep_s"], "layers": stages, "wall_time_s": wall})
    case = Case(out)
    case.add_effect_columns()
    fused_t = case.particles["time_fused_s"].to_numpy()
    series = pd.concat(series)
    series["fused_particles"] = [int((fused_t <= t + 1e-12).sum()) for t in series["time_s"]]
    series["fused_area_m2"] = case.stamps.areas_by(fused_t, [float(t) + 1e-12 for t in series["time_s"]])
    atomic_write(out / "timeseries.csv", series.to_csv(index=False, float_format="%.10g"))
    atomic_write(out / "tracks.csv", case.tracks.to_csv(index=False, float_format="%.10g"))
    pk, t_pk = case.peak()
    fused = case.fused() | tracks.summary(case.tracks) | by_layer(case, layer_of, scene.layers.count)
    summaries = [json.loads((out / st["folder"] / SUMMARY).read_text()) for st in stages]
    figures = []
    if scene.output.figures:
        (out / "figures").mkdir(exist_ok=True)
        fig = tracks.draw_cross_section(case, case.tracks)
        figures.append(str(save(fig, out / "figures" / "tracks_cross_section.png").relative_to(out)))
        figures += [f"{st['folder']}/{f}" for st, s in zip(stages, summaries) for f in s.get("figures", [])]
    starts = np.asarray([st["t_start_s"] for st in stages])
    fused_in = tracks.layer_index(starts, fused_t)
    warnings = case.warnings()
    for st in stages[1:]:
        sp = st["spread"] or {}
        if sp.get("layer_thickness_m", 0.0) < 0.5 * scene.layers.thickness:
            warnings.append(f"layer {st['layer']}: the blade left a layer {sp.get('layer_thickness_m', 0.0) * 1e6:.0f} um thick "
                            f"({sp.get('new_particles', 0)} particles) for layers.thickness {scene.layers.thickness * 1e6:.0f} um: "
                            "a gap of a few particle diameters holds few of them; raise layers.thickness")
        if sp.get("settled") is False:
            warnings.append(f"layer {st['layer']}: the spread layer was still moving when its settle stopped "
                            f"({sp.get('settle_time_s', 0.0) * 1e3:.0f} ms after the blade; fastest particle "
                            f"{sp.get('settle_v_max_m_s', float('nan')):.2g} m/s): it is heated as it was then")
    summary = {
        "status": "ok", "error": None, "engine": engine, "engine_version": summaries[-1].get("engine_version"), "slswf_version": __version__,
        "particles": n_final, "timestep_s": min(st["timestep_s"] for st in stages), "steps": sum(s["steps"] for s in summaries),
        "simulated_time_s": float(case.ledger["time_s"].iloc[-1]), "wall_time_s": wall,
        "peak_temperature_K": pk, "peak_temperature_C": kelvin_to_celsius(pk), "time_of_peak_s": t_pk,
        "fused": fused, "energy": case.energy(), "degraded_particles": case.degraded(), "warnings": warnings,
        "effects": list(scene.effects.enabled), "figures": figures,
        "layers": [{**st, "peak_temperature_K": s.get("peak_temperature_K"), "fused_particles": int((fused_in == i).sum()),
                    "laser_penetration_depth_m": s.get("laser_penetration_depth_m")}
                   for i, (st, s) in enumerate(zip(stages, summaries))],
    }
    # where the time went, over the layers: the first bed, the spreads, and each layer's case
    timing = {k: sum(float((s.get("timing") or {}).get(k) or 0.0) for s in summaries)
              for k in ("prepare_s", "engine_s", "analysis_s", "figures_s")}
    summary["timing"] = {"bed_s": bed_s, "spread_s": sum(st["spread_wall_s"] for st in stages),
                         **timing, "merge_s": time.perf_counter() - t_merge}
    for e in case.effects:
        extra = e.summary(case)
        if "laser_incident_J" in extra:  # over every layer's scan, not one
            extra["laser_incident_J"] = sum(s.get("laser_incident_J", 0.0) for s in summaries)
        # each layer's own (summary.layers): over the build, the energy of the layers below would
        # count as deposited as deep below the last surface as they now lie
        extra.pop("laser_penetration_depth_m", None)
        merge_summary(summary, extra)
    return summary


def by_layer(case: Case, layer_of: np.ndarray, count: int) -> dict:
    """fused.layers: fused particles of each powder layer; fused.interlayer_bonded: for layers 2, 3,
    ..., its fused particles that touch a fused particle of the layer below."""
    m = case.fused_mask()
    per = [int((m & (layer_of == k)).sum()) for k in range(1, count + 1)]
    idx = np.flatnonzero(m)
    pairs = touching_pairs(case.xyz[idx], case.radius[idx])
    i, j = idx[pairs[:, 0]], idx[pairs[:, 1]]
    a, b = layer_of[i], layer_of[j]
    bonded = [len(set(i[(a == k) & (b == k - 1)]) | set(j[(b == k) & (a == k - 1)])) for k in range(2, count + 1)]
    return {"layers": per, "interlayer_bonded": bonded}
