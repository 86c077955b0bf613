"""Particle-steps per second of the thermal run (all five thermal effects, frozen bed) against
bed size, on square-lattice beds 5 layers deep."""
from __future__ import annotations

import sys

import pandas as pd

from _common import OUT, echo, lattice_bed, table
from slswf import case, scene


def main(sizes=(1_000, 10_000, 100_000, 1_000_000)):
    OUT.mkdir(exist_ok=True)
    rows = []
    for n in sizes:
        b, side = lattice_bed(n, folder=OUT / f"bed-{n}")
        steps = 20
        rl = side / 12  # the beam scales with the bed; v dt = 0.4 r_l; the path (8 r_l) fits in the bed
        v = 0.4 * rl / 1e-5
        s = scene.load(None, [f"bed.length={side}", f"bed.width={side}", "bed.thickness=0.5e-3",
                              f"laser.path=[[{side / 2 + 4 * rl}, {side / 2}], [{side / 2 - 4 * rl}, {side / 2}]]",
                              "numerics.timestep=1e-5", "numerics.cooldown=0", f"laser.speed={v}", f"laser.radius={rl}",
                              "output.dumps=false", f"numerics.output_interval={steps * 1e-5}",  # one segment: compute, not output
                              "bed.max_particles=2000000"])
        summ = case.run(s, OUT / f"throughput-{n}", bed=b)
        assert summ["status"] == "ok", summ["error"]
        rows.append({"particles": summ["particles"], "steps": summ["steps"], "wall_time_s": summ["wall_time_s"],
                     "particle_steps_per_s": summ["particles"] * summ["steps"] / summ["wall_time_s"],
                     "us_per_particle_step": 1e6 * summ["wall_time_s"] / (summ["particles"] * summ["steps"])})
        echo(rows[-1])
    echo(table(rows, ["particles", "steps", "wall_time_s", "particle_steps_per_s", "us_per_particle_step"]))
    pd.DataFrame(rows).to_csv(OUT / "throughput.csv", index=False)


if __name__ == "__main__":
    main(tuple(int(x) for x in sys.argv[1:]) or (1_000, 10_000, 100_000, 1_000_000))
