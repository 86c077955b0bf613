"""Parallel efficiency of the thermal run: one MPI rank against two (the mpich wheel's mpiexec), on
the lattice beds of throughput.py (all five thermal effects, frozen bed).

The step time is LAMMPS' own loop time per step (the callback included; setup, the first of the
run's SEGMENTS segments and slswf's preparation and analysis left out), from each case's
log.lammps. Efficiency = t_1 / (2 t_2). On this 2-core machine two ranks take both cores, so other
load on the machine lowers it: quote one run's figures as one run's.

    python benchmarks/ranks.py [SIZES ...]   (default 100000)"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys

from _common import OUT, echo, loop_ms_per_step, table
from conduction_matvec import SEGMENTS, lengthened
from slswf import case
from slswf.engines import mpiexec_path
from throughput import lattice_case


def step_times(s, b, folder) -> dict[int, float]:
    """{ranks: ms per step} of scene s: prepared and run on one rank in this process, then run
    again on two from a copy of that folder under mpiexec."""
    one = folder.with_name(folder.name + "-1rank")
    summ = case.run(s, one, bed=b, prepared=case.prepare(s, bed=b))
    assert summ["status"] == "ok", summ["error"]
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(one, folder)
    (folder / "summary.json").unlink()
    proc = subprocess.run([str(mpiexec_path()), "-n", "2", sys.executable, "-m", "slswf.hpc.task", str(folder)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    got = json.loads((folder / "summary.json").read_text())
    assert got["status"] == "ok" and got["ranks"] == 2, got
    return {1: loop_ms_per_step(one), 2: loop_ms_per_step(folder)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sizes", nargs="*", type=int, default=[100_000])
    a = ap.parse_args(argv)
    if mpiexec_path() is None:
        raise SystemExit("mpiexec of the mpich wheel not found: pip install 'lammps[mpi]'")
    OUT.mkdir(exist_ok=True)
    rows = []
    for n in a.sizes:
        s, b = lattice_case(n, OUT)
        ms = step_times(lengthened(s, SEGMENTS), b, OUT / f"ranks-{n}")
        rows.append({"particles": b.n, "step_ms_1_rank": ms[1], "step_ms_2_ranks": ms[2], "speedup": ms[1] / ms[2],
                     "efficiency": ms[1] / (2 * ms[2])})
        echo(table(rows[-1:], list(rows[-1])))
    echo("thermal step on 1 and 2 MPI ranks (steady state)")
    echo(table(rows, list(rows[0])))


if __name__ == "__main__":
    main()
