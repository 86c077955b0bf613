"""Cost of each effect: the Table 1 case with each effect off in turn, and with mechanics on,
as wall-time ratios for the same simulated time (one run of each, same process)."""
from __future__ import annotations

import pandas as pd

from _common import OUT, echo, table
from slswf import case, scene

EFFECTS = ["conduction", "laser", "convection", "radiation", "plate"]


def main():
    OUT.mkdir(exist_ok=True)
    variants = [("default (thermal, all five)", [])]
    variants += [(f"without {e}", [f"effects.{e}=false"]) for e in EFFECTS]
    variants += [("with mechanics", ["effects.mechanics=true"])]
    variants += [("with mechanics and sintering", ["effects.mechanics=true", "effects.sintering=true"])]
    rows = []
    case.run(scene.load(None), OUT / "effects-warmup")  # the first LAMMPS instance of a process pays its loading
    for label, ov in variants:
        s = scene.load(None, ov)
        summ = case.run(s, OUT / f"effects-{label.replace(' ', '_').replace('(', '').replace(')', '').replace(',', '')}")
        assert summ["status"] == "ok", summ["error"]
        rows.append({"variant": label, "dt_s": summ["timestep_s"], "steps": summ["steps"], "wall_time_s": summ["wall_time_s"],
                     "peak_K": summ["peak_temperature_K"], "fused_particles": summ["fused"]["particles"]})
    base = rows[0]["wall_time_s"]
    for r in rows:
        r["wall_ratio"] = r["wall_time_s"] / base
        r["us_per_step"] = 1e6 * r["wall_time_s"] / r["steps"]
    echo("Table 1 case (1662 particles, 6 ms simulated): cost of each effect")
    echo(table(rows, ["variant", "dt_s", "steps", "wall_time_s", "wall_ratio", "us_per_step", "peak_K", "fused_particles"]))
    pd.DataFrame(rows).to_csv(OUT / "effect_cost.csv", index=False)


if __name__ == "__main__":
    main()
