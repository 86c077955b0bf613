"""Where a thermal step's time goes on one MPI rank and on two: a wall clock around each part of
slswf's per-step callback (each law, the peak tracking, the guard), the whole callback, and the
time between two callbacks (LAMMPS' own step: zeroing forces, communication, fix heat/flow, and on
two ranks the wait for the other rank), per rank; and LAMMPS' step with a callback that does
nothing. The case is ranks.py's (a lattice bed, all five thermal effects, a frozen bed); every run,
on one rank too, goes through mpiexec, from a copy of one prepared folder, interleaved.

Each figure is the median over the steps of a run (the first output segment left out), then the
median over the repeats. A part that halves on two ranks scales; one that does not is a fixed cost
per rank (or memory bandwidth the two cores share), and it is what keeps the efficiency below 1.

    python benchmarks/step_parts.py [SIZE] [--repeats K]   (default 100000, 3 repeats)"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
from pathlib import Path

import pandas as pd
from _common import OUT, echo, run_copy_under_mpiexec, table
from conduction_matvec import SEGMENTS, lengthened
from slswf import case
from slswf.engines import mpiexec_path
from throughput import lattice_case

RUNNER = Path(__file__).resolve().parent / "_step_parts_task.py"


def measure(prepared: Path, ranks: int, empty: bool, into: Path) -> list[dict[str, float]]:
    """Each rank's per-step medians (ms) of one run of the prepared case folder on `ranks` ranks."""
    run_copy_under_mpiexec(prepared, into, ranks, [str(RUNNER)], (str(into / "parts"), *(["--empty"] if empty else [])))
    return [json.loads((into / f"parts.{r}.json").read_text()) for r in range(ranks)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("size", nargs="?", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3, help="interleaved runs of each configuration; medians (default 3)")
    a = ap.parse_args(argv)
    if mpiexec_path() is None:
        raise SystemExit("mpiexec of the mpich wheel not found: pip install 'lammps[mpi]'")
    OUT.mkdir(exist_ok=True)
    s, b = lattice_case(a.size, OUT)
    s = lengthened(s, SEGMENTS)
    prepared = OUT / f"parts-{a.size}"
    shutil.rmtree(prepared, ignore_errors=True)
    summ = case.run(s, prepared, bed=b)
    assert summ["status"] == "ok", summ["error"]
    configs = [(1, False), (2, False), (1, True), (2, True)]
    runs: dict[tuple[int, bool], list[list[dict[str, float]]]] = {c: [] for c in configs}
    for k in range(a.repeats):
        for ranks, empty in configs:
            runs[(ranks, empty)].append(measure(prepared, ranks, empty, OUT / f"parts-{a.size}-{ranks}{'-empty' if empty else ''}"))
        two = " and ".join(f"{r['callback']:.3f}" for r in runs[(2, False)][-1])
        echo(f"round {k + 1} of {a.repeats}: callback {runs[(1, False)][-1][0]['callback']:.3f} ms on one rank, {two} ms on two")

    (OUT / f"parts-{a.size}.json").write_text(json.dumps({f"{r} ranks{' empty' if e else ''}": v for (r, e), v in runs.items()}, indent=1))

    def med(ranks: int, empty: bool, rank: int, part: str) -> float:
        return statistics.median(run[rank].get(part, float("nan")) for run in runs[(ranks, empty)])

    names = [p for p in runs[(1, False)][0][0] if p not in ("callback", "LAMMPS between callbacks")]
    rows = []
    for part in names + ["callback", "LAMMPS between callbacks"]:
        one, two = med(1, False, 0, part), [med(2, False, r, part) for r in (0, 1)]
        rows.append({"part": part, "1 rank ms": one, "rank 0 of 2 ms": two[0], "rank 1 of 2 ms": two[1], "1 rank / slower of 2": one / max(two)})
    one, two = med(1, True, 0, "LAMMPS between callbacks"), [med(2, True, r, "LAMMPS between callbacks") for r in (0, 1)]
    rows.append({"part": "LAMMPS, callback doing nothing", "1 rank ms": one, "rank 0 of 2 ms": two[0], "rank 1 of 2 ms": two[1],
                     "1 rank / slower of 2": one / max(two)})
    echo(f"per-step medians, {b.n} particles, {a.repeats} interleaved repeats (a ratio of 2 halves on two ranks)")
    echo(table(rows, list(rows[0])))
    pd.DataFrame(rows).to_csv(OUT / "step_parts.csv", index=False)


if __name__ == "__main__":
    main()
