"""Particle-steps per second of the thermal run (all five thermal effects, frozen bed) against bed
size, on square-lattice beds 5 layers deep.

    python benchmarks/throughput.py [SIZES ...]                          # the installed slswf
    python benchmarks/throughput.py --baseline PYTHON [--repeats 3] [SIZES ...]

With --baseline, PYTHON is an interpreter with another version of slswf installed, e.g.
    git worktree add /tmp/old <commit> && python -m venv /tmp/old-venv && /tmp/old-venv/bin/pip install /tmp/old
Each measurement then runs in a fresh process, this interpreter and PYTHON interleaved, and the
table gives the medians and the ratio (one run, same machine: compare ratios, not absolute
figures). The measurement uses only calls both versions have (scene.load, bed.from_arrays,
case.run)."""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "out"
STEPS = 20


def lattice_case(n: int, out: Path, beam_radius: float | None = None):
    """(scene, bed) of the thermal run of about n particles: a lattice bed 5 layers deep, all five
    thermal effects, one output segment of STEPS steps; the beam's radius 1/12 of the bed's side
    (a third of the bed within its reach) unless given."""
    import numpy as np

    from slswf import bed as bed_mod
    from slswf import scene

    r, layers = 50e-6, 5
    d = 2 * r * 0.99
    side_n = max(2, int(round(math.sqrt(n / layers))))
    ix, iy, iz = np.meshgrid(np.arange(side_n), np.arange(side_n), np.arange(layers), indexing="ij")
    xyz = np.stack([(ix.ravel() + 0.5) * d, (iy.ravel() + 0.5) * d, r * 0.99 + iz.ravel() * d], axis=1)
    b = bed_mod.from_arrays(xyz, np.full(len(xyz), r), 1000.0, folder=out / f"bed-{n}")
    b.info = {"pour": {"kn": 0.3, "kt": 0.3 * 2 / 7, "restitution": 0.3, "friction": 0.5, "kr": 0.3 * 2 / 7, "rolling_friction": 0.1},
              "stats": {"particles": b.n, "packing_fraction": math.pi / 6}}
    side = side_n * d
    rl = side / 12 if beam_radius is None else beam_radius  # v dt = 0.4 r_l; the path (8 r_l) fits in the bed
    v = 0.4 * rl / 1e-5
    s = scene.load(None, [f"bed.length={side}", f"bed.width={side}", "bed.thickness=0.5e-3",
                          f"laser.path=[[{side / 2 + 4 * rl}, {side / 2}], [{side / 2 - 4 * rl}, {side / 2}]]",
                          "numerics.timestep=1e-5", "numerics.cooldown=0", f"laser.speed={v}", f"laser.radius={rl}",
                          "output.dumps=false", f"numerics.output_interval={STEPS * 1e-5}",  # one segment: compute, not output
                          "bed.max_particles=2000000"])
    return s, b


def measure(n: int, out: Path) -> dict:
    """One thermal run of about n particles in this process's slswf."""
    from slswf import case

    s, b = lattice_case(n, out)
    summ = case.run(s, out / f"throughput-{n}", bed=b)
    assert summ["status"] == "ok", summ["error"]
    return {"particles": summ["particles"], "steps": summ["steps"], "wall_time_s": summ["wall_time_s"],
            "particle_steps_per_s": summ["particles"] * summ["steps"] / summ["wall_time_s"],
            "us_per_particle_step": 1e6 * summ["wall_time_s"] / (summ["particles"] * summ["steps"])}


def in_process(python: str, n: int, out: Path) -> dict:
    """Measure in a fresh process of `python` (run from outside the source tree, so that it imports
    its own installed slswf)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out.mkdir(parents=True, exist_ok=True)
    res = subprocess.run([python, str(HERE / "throughput.py"), "--worker", str(n), "--out", str(out)],
                         env=env, capture_output=True, text=True, cwd=out)
    if res.returncode != 0:
        raise RuntimeError(f"{python}: {res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sizes", nargs="*", type=int, default=[1_000, 10_000, 100_000, 1_000_000])
    ap.add_argument("--baseline", help="a Python interpreter with another slswf installed, measured in the same run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.worker:
        print(json.dumps(measure(a.worker, a.out)))
        return
    import pandas as pd

    if a.baseline is None:
        rows = [measure(n, a.out) for n in a.sizes]
        print(pd.DataFrame(rows).to_string(index=False))
        pd.DataFrame(rows).to_csv(a.out / "throughput.csv", index=False)
        return
    trees = {"this": sys.executable, "baseline": a.baseline}
    rows = []
    for n in a.sizes:
        walls: dict[str, list[float]] = {k: [] for k in trees}
        for _ in range(a.repeats):
            for name, tree in trees.items():  # interleaved: the machine's load hits both alike
                got = in_process(tree, n, a.out / name)
                walls[name].append(got["wall_time_s"])
        n = got["particles"]
        med = {k: statistics.median(v) for k, v in walls.items()}
        row = {"particles": n, "steps": STEPS}
        for k in trees:
            row[f"{k}_wall_s"] = med[k]
            row[f"{k}_us_per_particle_step"] = 1e6 * med[k] / (n * STEPS)
        row["speedup"] = med["baseline"] / med["this"]
        rows.append(row)
        print(row, flush=True)
    table = pd.DataFrame(rows)
    print(table.to_string(index=False))
    table.to_csv(a.out / "throughput_vs_baseline.csv", index=False)


if __name__ == "__main__":
    main()
