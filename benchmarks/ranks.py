"""Parallel efficiency of the thermal run: one MPI rank against two (the mpich wheel's mpiexec), on
the lattice beds of throughput.py (all five thermal effects, frozen bed).

The step time is LAMMPS' own loop time per step (the callback included; setup, the first of the
run's SEGMENTS segments and slswf's preparation and analysis left out), from each case's
log.lammps. Efficiency = t_1 / (2 t_2). On this 2-core machine two ranks take both cores, so other
load on the machine lowers it, and by much: an MPI rank waiting for the other spins, so a rank
that shares its core with anything stalls both. The repeats show the spread; quote one run's figures
as one run's. `efficiency_fastest` takes the fastest repeat of each (other load only adds time).

    python benchmarks/ranks.py [SIZES ...] [--repeats K]   (default 100000, 3 repeats)"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics

from _common import OUT, echo, loop_ms_per_step, run_copy_under_mpiexec, table
from conduction_matvec import SEGMENTS, lengthened
from slswf import case
from slswf.engines import mpiexec_path
from throughput import lattice_case


def step_times(s, b, folder, repeats: int) -> dict[int, list[float]]:
    """{ranks: ms per step of each repeat} of scene s: its case folder made once in this process,
    then run `repeats` times from a copy under mpiexec on one rank and on two, interleaved (one
    rank, two ranks, one rank, ...), so that a change in the machine's load falls on both and both
    run in a fresh process alike (a one-rank run in this process, which had made the bed and the
    folder, varied more than the two-rank runs: 1.8-3.2 against 1.3-1.5 ms a step in one run)."""
    made = folder.with_name(folder.name + "-case")
    shutil.rmtree(made, ignore_errors=True)
    summ = case.run(s, made, bed=b, prepared=case.prepare(s, bed=b))
    assert summ["status"] == "ok", summ["error"]
    runs = {1: folder.with_name(folder.name + "-1rank"), 2: folder}
    out: dict[int, list[float]] = {1: [], 2: []}
    for _ in range(repeats):
        for ranks, into in runs.items():
            run_copy_under_mpiexec(made, into, ranks, ["-m", "slswf.hpc.task"])
            got = json.loads((into / "summary.json").read_text())
            assert got["status"] == "ok" and got["ranks"] == ranks, got
            out[ranks].append(loop_ms_per_step(into))
        echo(f"{b.n} particles: 1 rank {out[1][-1]:.3f} ms, 2 ranks {out[2][-1]:.3f} ms per step")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sizes", nargs="*", type=int, default=[100_000])
    ap.add_argument("--repeats", type=int, default=3, help="interleaved runs on 1 and 2 ranks; the table gives medians (default 3)")
    a = ap.parse_args(argv)
    if mpiexec_path() is None:
        raise SystemExit("mpiexec of the mpich wheel not found: pip install 'lammps[mpi]'")
    OUT.mkdir(exist_ok=True)
    rows = []
    for n in a.sizes:
        s, b = lattice_case(n, OUT)
        ms = step_times(lengthened(s, SEGMENTS), b, OUT / f"ranks-{n}", a.repeats)
        t1, t2 = statistics.median(ms[1]), statistics.median(ms[2])
        each = [x / (2 * y) for x, y in zip(ms[1], ms[2])]
        best1, best2 = min(ms[1]), min(ms[2])
        rows.append({"particles": b.n, "repeats": a.repeats, "step_ms_1_rank": t1, "step_ms_2_ranks": t2, "speedup": t1 / t2,
                     "efficiency": t1 / (2 * t2), "efficiency_min": min(each), "efficiency_max": max(each),
                     "efficiency_fastest": best1 / (2 * best2)})
        echo(table(rows[-1:], list(rows[-1])))
    echo("thermal step on 1 and 2 MPI ranks (steady state; medians of interleaved repeats, efficiency of the medians, "
         "the lowest and highest of the repeats' own, and of the fastest run on each: the machine's other load only ever "
         "adds time, so the fastest runs are the nearest to what the code itself costs)")
    echo(table(rows, list(rows[0])))


if __name__ == "__main__":
    main()
