"""Cost of each effect: the Table 1 case with each default effect off in turn and each optional
effect on in turn (the list comes from the effect registry), as wall-time ratios for the same
simulated time (same process, after a warm-up run; the variants interleaved, medians of --repeats).

    python benchmarks/effect_cost.py [--repeats 3] [--set key.path=value ...]"""
from __future__ import annotations

import statistics

import pandas as pd

from _common import OUT, echo, run_variants, table, variant_parser
from slswf.effects import REGISTRY


def variants() -> list[tuple[str, list[str]]]:
    out = [("default", [])]
    out += [(f"without {n}", [f"effects.{n}=false"]) for n, e in REGISTRY.items() if e.default]
    out += [(f"with {n}", [f"effects.{n}=true"]) for n, e in REGISTRY.items() if not e.default]
    optional = [n for n, e in REGISTRY.items() if not e.default]
    if len(optional) > 1:
        out.append(("with " + " and ".join(optional), [f"effects.{n}=true" for n in optional]))
    return out


def main(argv=None):
    a = variant_parser(__doc__).parse_args(argv)
    walls, last = run_variants(variants(), a.overrides, a.repeats, "effects")
    rows = [{"variant": label, "dt_s": summ["timestep_s"], "steps": summ["steps"], "wall_time_s": statistics.median(walls[label]),
             "peak_K": summ["peak_temperature_K"], "fused_particles": summ["fused"]["particles"]} for label, summ in last.items()]
    base = rows[0]["wall_time_s"]
    for r in rows:
        r["wall_ratio"] = r["wall_time_s"] / base
        r["us_per_step"] = 1e6 * r["wall_time_s"] / r["steps"]
    echo(f"Table 1 case ({next(iter(last.values()))['particles']} particles): cost of each effect for the same simulated time")
    echo(table(rows, ["variant", "dt_s", "steps", "wall_time_s", "wall_ratio", "us_per_step", "peak_K", "fused_particles"]))
    pd.DataFrame(rows).to_csv(OUT / "effect_cost.csv", index=False)


if __name__ == "__main__":
    main()
