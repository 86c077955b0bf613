"""Accuracy against cost for the Table 1 case: time step (0.5 and 1 m/s) and particle size.

Errors are against the finest rung: peak temperature rise and fused area."""
from __future__ import annotations

import pandas as pd

from _common import OUT, echo, run_with_step, table
from slswf import case, scene


def rung(s, dt, out):
    summ = run_with_step(s, dt, out) if dt is not None else case.run(s, out)
    assert summ["status"] == "ok", summ["error"]
    return {"dt_s": summ["timestep_s"], "v_dt_over_rl": summ["timestep_s"] * s.laser.speed / s.laser.radius,
            "steps": summ["steps"], "particles": summ["particles"], "wall_time_s": summ["wall_time_s"],
            "peak_K": summ["peak_temperature_K"], "fused_particles": summ["fused"]["particles"], "fused_area_mm2": summ["fused"]["area_m2"] * 1e6}


def with_errors(rows, base):
    ref = rows[-1]
    for r in rows:
        r["error_peak"] = abs(r["peak_K"] - ref["peak_K"]) / (ref["peak_K"] - base)
        r["error_fused"] = abs(r["fused_area_mm2"] - ref["fused_area_mm2"]) / ref["fused_area_mm2"]
    return rows


def main():
    OUT.mkdir(exist_ok=True)
    cols = ["dt_s", "v_dt_over_rl", "steps", "wall_time_s", "peak_K", "fused_particles", "fused_area_mm2", "error_peak", "error_fused"]
    all_rows = []
    for v in (0.5, 1.0):
        s = scene.load(None, [f"laser.speed={v}"])
        rows = [rung(s, dt, OUT / f"dt-v{v}-{dt:g}") for dt in (5e-4, 2e-4 / v, 1e-4 / v, 5e-5 / v, 1e-5 / v, 2e-6 / v)]
        rows = with_errors(rows, s.bed.temperature)
        echo(f"\nTable 1 case, {v} m/s, over the time step (first row: the paper's 0.5 ms, refused by slswf)")
        echo(table(rows, cols))
        all_rows += [{"study": f"timestep v={v}", **r} for r in rows]
    cols_r = ["particle_radius_um", "particles", "dt_s", "steps", "wall_time_s", "peak_K", "fused_particles", "fused_area_mm2", "error_peak", "error_fused"]
    rows = []
    for r_um in (50, 35, 25):
        s = scene.load(None, [f"bed.particle_radius={r_um * 1e-6}"])
        row = rung(s, None, OUT / f"radius-{r_um}")
        row["particle_radius_um"] = r_um
        rows.append(row)
    rows = with_errors(rows, 446.15)
    echo("\nTable 1 case, 0.5 m/s, over particle radius at a fixed 3 x 1 x 0.5 mm bed (auto step)")
    echo(table(rows, cols_r))
    all_rows += [{"study": "radius", **r} for r in rows]
    pd.DataFrame(all_rows).to_csv(OUT / "accuracy_vs_cost.csv", index=False)


if __name__ == "__main__":
    main()
