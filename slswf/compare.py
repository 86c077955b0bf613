"""Engines side by side on the same scene and the same bed: a table, differences against LAMMPS,
and overlay figures."""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from . import case
from .casefolder import atomic_write
from .core.errors import SceneError
from .core.figures import subplots
from .engines import ENGINES

COLUMNS = ["engine", "status", "peak_temperature_K", "fused_particles", "fused_area_m2", "laser_absorbed_J", "wall_time_s",
           "particle_steps_per_s", "error"]


def parse_engines(text: str) -> list[str]:
    names = [e.strip() for e in text.split(",") if e.strip()]
    for e in names:
        if e not in ENGINES:
            raise SceneError("--engines", f"unknown engine {e!r} (known: {', '.join(ENGINES)})")
    if not names:
        raise SceneError("--engines", "give at least one engine")
    return names


def run(scene, engines: list[str], out: Path, progress: bool = False) -> pd.DataFrame:
    if scene.layers.count > 1:
        raise SceneError("layers.count", "slswf compare runs cases of one layer (LIGGGHTS runs no build): set layers.count = 1")
    prepared = case.prepare(scene, progress=progress)  # one bed, one time step for every engine
    out = Path(out)
    rows = []
    for e in engines:
        s = case.run(scene, out / e, prepared=prepared, engine=e)
        ok = s["status"] == "ok"
        rows.append({
            "engine": e, "status": s["status"], "peak_temperature_K": s.get("peak_temperature_K"),
            "fused_particles": (s.get("fused") or {}).get("particles"), "fused_area_m2": (s.get("fused") or {}).get("area_m2"),
            "laser_absorbed_J": (s.get("energy") or {}).get("laser_absorbed_J"), "wall_time_s": s.get("wall_time_s"),
            "particle_steps_per_s": s["particles"] * s["steps"] / s["wall_time_s"] if ok else None, "error": s.get("error"),
        })
    table = pd.DataFrame(rows, columns=COLUMNS)
    if "lammps" in engines and (table["engine"] == "lammps").any():
        ref = table[table["engine"] == "lammps"].iloc[0]
        base = scene.bed.temperature
        if ref["status"] == "ok":
            table["peak_rise_diff_vs_lammps"] = (table["peak_temperature_K"] - ref["peak_temperature_K"]) / (ref["peak_temperature_K"] - base)
            table["fused_particles_diff_vs_lammps"] = (table["fused_particles"] - ref["fused_particles"]) / max(ref["fused_particles"], 1)
    atomic_write(out / "compare.csv", table.to_csv(index=False, float_format="%.8g"))
    figures(out, table, scene)
    return table


def figures(out: Path, table: pd.DataFrame, scene) -> None:
    fig, (a1, a2) = subplots(1, 2, figsize=(10, 3.8))
    styles = ["-", "--", ":", "-."]
    for k, r in enumerate(table[table["status"] == "ok"].itertuples()):
        ts = pd.read_csv(out / r.engine / "timeseries.csv")
        a1.plot(ts["time_s"] * 1e3, ts["max_temperature_K"] - 273.15, styles[k % 4], label=r.engine)
        a2.plot(ts["time_s"] * 1e3, ts["melt_area_m2"] * 1e6, styles[k % 4], label=r.engine)
    a1.set(xlabel="time (ms)", ylabel="maximum temperature (°C)", title="maximum temperature")
    a2.set(xlabel="time (ms)", ylabel="melt-pool area (mm²)", title="melt-pool size")
    for a in (a1, a2):
        a.legend(fontsize=8)
    fig.suptitle(f"{scene.name}: engines on the same bed", fontsize=9)
    fig.savefig(out / "compare.png", dpi=130)
