"""Bed generation against bed size: the LAMMPS pour of a loose lattice (`bed.packing = "poured"`)
and the geometric deposition settled in LAMMPS (`"deposited"`), each from an empty cache: wall
time (placement and settle), simulated settle time, and the packing statistics (solid fraction,
mean coordination, mean overlap / r, and the radial distribution g(r): each deposited bed's RMS
difference from the poured bed of the same size, and the curves in out/bed_radial_distribution.csv
and .png). The beds are the Table 1 bed (3 x 1 x 0.5 mm, r = 50 um)
scaled in length and width. The C kernels (the deposition among them) are built first, as they
are once per machine, so that the first bed's placement does not include their build.

    python benchmarks/bed_generation.py [--scales 1,2,4,8] [--poured-scales 1] [--set key.path=value ...]"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from _common import OUT, echo, table
from slswf import scene
from slswf.core import native
from slswf.core.figures import save, subplots
from slswf.core.packing import difference
from slswf.engines.lammps.pour import build


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scales", default="1,2,4,8", help="length and width factors for the deposited beds")
    ap.add_argument("--poured-scales", default="1", help="the same for poured beds (10 s at 1, 52 s at 2, 284 s at 4)")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    a = ap.parse_args(argv)
    OUT.mkdir(exist_ok=True)
    echo("deposition in " + ("C (fixes/deposition.c)" if native.kernels() is not None else "Python (no C kernels)"))
    rows, curves, bins = [], {}, []
    for packing, scales in (("poured", a.poured_scales), ("deposited", a.scales)):
        for k in [float(x) for x in scales.split(",") if x]:
            s = scene.load(None, a.overrides + [f'bed.packing="{packing}"', f"bed.length={3e-3 * k}", f"bed.width={1e-3 * k}",
                                                 "bed.max_particles=2000000"])
            with tempfile.TemporaryDirectory() as cache:
                b = build(s, cache=Path(cache))
            st, g = b.info["stats"], b.info.get("generation_wall_s", {})
            rdf = b.info["radial_distribution"]
            curves[f"g_{packing}_{k:g}"] = rdf["g"]
            poured = curves.get(f"g_poured_{k:g}")
            rows.append({"packing": packing, "scale": k, "particles": b.n, "wall_s": g.get("total"), "placement_s": g.get("placement"),
                         "settle_s": g.get("settle"), "settled_at_s": b.info["settle_time_s"], "settled": b.info["settled"],
                         "packing_fraction": st["packing_fraction"], "coordination": st["mean_coordination"],
                         "overlap_over_r": st["mean_overlap_over_radius"],
                         "g_rms_vs_poured": difference(rdf, {**rdf, "g": poured}) if packing == "deposited" and poured else None})
            bins = rdf["r_over_diameter"]
            echo(table(rows[-1:], list(rows[-1])))
    echo("bed generation against size")
    echo(table(rows, list(rows[0])))
    pd.DataFrame(rows).to_csv(OUT / "bed_generation.csv", index=False)
    if curves:
        pd.DataFrame({"r_over_diameter": bins, **curves}).to_csv(OUT / "bed_radial_distribution.csv", index=False)
        fig, ax = subplots(figsize=(6.5, 4), margins=(0.7, 0.15, 0.5, 0.3))
        for name, g in curves.items():
            ax.plot(bins[1:], [np.nan if v is None else v for v in g[1:]], label=name[2:].replace("_", ", scale "))
        ax.axhline(1.0, color="grey", lw=0.6)
        ax.set(xlabel="centre distance / mean diameter", ylabel="g(r)", title="radial distribution past the contacts")
        ax.legend(fontsize=8)
        save(fig, OUT / "bed_radial_distribution.png")
        echo(f"radial distributions: {OUT / 'bed_radial_distribution.csv'} and .png")


if __name__ == "__main__":
    main()
