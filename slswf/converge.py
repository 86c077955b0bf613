"""Accuracy against cost: a refinement ladder over one numeric scene field.

Each rung is a full case; errors are taken against the finest rung (the last value given, or the
smallest time step of the default ladder). Writes `converge.csv` and `error_vs_cost.png`."""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from . import case
from . import scene as scene_mod
from .casefolder import atomic_write
from .core.progress import bar as progress_bar
from .core.errors import SceneError
from .core.figures import subplots
from .sweeps import parse_list

COLUMNS = ["value", "wall_time_s", "steps", "particles", "peak_temperature_K", "fused_area_m2", "error_peak", "error_fused"]
DEFAULT_FRACTIONS = (0.9, 0.5, 0.25, 0.125, 0.0625)  # of the smallest stable limit, coarse to fine


def ladder(scene_path, overrides: list[str], vary: str | None) -> tuple[str, list]:
    if vary is None:
        s = scene_mod.load(scene_path, overrides)
        _, ts = case.prepare(s)
        lim = ts.binding.dt_max if ts.binding else ts.output_interval
        return "numerics.timestep", [f * lim for f in DEFAULT_FRACTIONS]
    if "=" not in vary:
        raise SceneError("--vary", "takes key.path=v1,v2,... (coarse to fine; the last is the reference)")
    key, vals = vary.split("=", 1)
    values = parse_list(vals, key.strip())
    words = [v for v in values if isinstance(v, bool) or not isinstance(v, (int, float))]
    if words:
        raise SceneError(key.strip(), f"--vary takes numbers only, a ladder from coarse to fine: {words[0]!r} is not one")
    if len(values) < 2:
        raise SceneError(key.strip(), "--vary needs at least two values, from coarse to fine (the last is the reference)")
    return key.strip(), values


def run(scene_path, overrides: list[str], key: str, values: list, out: Path, progress: bool = True) -> pd.DataFrame:
    scenes = [scene_mod.load(scene_path, overrides + [f"{key}={v!r}"]) for v in values]
    if any(s.layers.count > 1 for s in scenes):
        raise SceneError("layers.count", "slswf converge runs cases of one layer: set layers.count = 1 (a build's layers "
                                         "are each such a case)")
    prepared = [case.prepare(s, progress=progress) for s in scenes]  # refuses an unstable rung before any run
    out = Path(out)
    rows = []
    bar = progress_bar(len(values), f"converge {key}", "rung", enabled=progress)
    for k, (v, s, prep) in enumerate(zip(values, scenes, prepared)):
        summ = case.run(s, out / f"rung-{k}", prepared=prep)
        if summ["status"] != "ok":
            raise RuntimeError(f"rung {k} ({key} = {v}) failed: {summ['error']}")
        rows.append({"value": v, "wall_time_s": summ["wall_time_s"], "steps": summ["steps"], "particles": summ["particles"],
                     "peak_temperature_K": summ["peak_temperature_K"], "fused_area_m2": summ["fused"]["area_m2"]})
        bar.update(1)
    bar.close()
    table = pd.DataFrame(rows)
    ref = table.iloc[-1]
    base = scenes[0].bed.temperature
    table["error_peak"] = (table["peak_temperature_K"] - ref["peak_temperature_K"]).abs() / max(ref["peak_temperature_K"] - base, 1e-300)
    table["error_fused"] = (table["fused_area_m2"] - ref["fused_area_m2"]).abs() / max(ref["fused_area_m2"], 1e-300)
    table = table[COLUMNS]
    atomic_write(out / "converge.csv", table.to_csv(index=False, float_format="%.8g"))
    figure(table, key, out)
    return table


def figure(table: pd.DataFrame, key: str, out: Path) -> Path:
    fig, ax = subplots(figsize=(6, 4))
    coarse = table.iloc[:-1]
    for col, label in (("error_peak", "peak temperature rise"), ("error_fused", "fused area")):
        y = coarse[col].clip(lower=1e-6)
        ax.loglog(coarse["wall_time_s"], y, "o-", label=label)
        for _, r in coarse.iterrows():
            ax.annotate(f"{r['value']:.3g}", (r["wall_time_s"], max(r[col], 1e-6)), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set(xlabel="wall time (s)", ylabel="relative error vs finest rung", title=f"accuracy against cost: {key} (labels: value)")
    ax.legend(fontsize=8)
    p = out / "error_vs_cost.png"
    fig.savefig(p, dpi=130)
    return p
