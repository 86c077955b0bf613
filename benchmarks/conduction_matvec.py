"""The thermal step against the hardware's limit for its largest part: the LAMMPS thermal run (all
five thermal effects, frozen lattice bed, as in throughput.py) per step, against the conduction of
the same contact list as one scipy.sparse matrix-vector product per step, in the same process.

    python benchmarks/conduction_matvec.py [SIZES ...]   (default 10000 100000)"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.sparse import coo_matrix

from _common import OUT, echo, table
from slswf import case
from throughput import STEPS, lattice_case


def matvec_ms(model, repeats: int = 200) -> tuple[float, int]:
    """ms per product of the conduction Laplacian (H_ij on every contact) with the temperatures."""
    i, j = model.pairs[:, 0], model.pairs[:, 1]
    h = np.asarray(model.contact_conductance, float)
    n = model.bed.n
    a = coo_matrix((np.r_[h, h], (np.r_[i, j], np.r_[j, i])), shape=(n, n)).tocsr()
    lap = a - coo_matrix((np.asarray(a.sum(axis=1)).ravel(), (np.arange(n), np.arange(n))), shape=(n, n)).tocsr()
    t = np.random.default_rng(0).uniform(440, 460, n)
    lap @ t  # warm
    t0 = time.perf_counter()
    for _ in range(repeats):
        q = lap @ t
    return 1e3 * (time.perf_counter() - t0) / repeats, len(i)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sizes", nargs="*", type=int, default=[10_000, 100_000])
    a = ap.parse_args(argv)
    OUT.mkdir(exist_ok=True)
    rows = []
    for n in a.sizes:
        s, b = lattice_case(n, OUT)
        model, ts = case.prepare(s, bed=b)
        case.run(s, OUT / f"matvec-warm-{n}", bed=b, prepared=(model, ts))  # the first LAMMPS instance pays its loading
        summ = case.run(s, OUT / f"matvec-{n}", bed=b, prepared=(model, ts))
        engine_ms = 1e3 * summ["wall_time_s"] / summ["steps"]
        mv, contacts = matvec_ms(model)
        rows.append({"particles": b.n, "contacts": contacts, "steps": summ["steps"], "engine_ms_per_step": engine_ms,
                     "matvec_ms": mv, "ratio": engine_ms / mv,
                     "engine_particle_steps_per_s": b.n / (engine_ms / 1e3), "matvec_contact_steps_per_s": contacts / (mv / 1e3)})
        echo(table(rows[-1:], list(rows[-1])))
    echo(f"thermal step (all five effects, {STEPS} steps) against a scipy.sparse conduction matvec on the same contacts")
    echo(table(rows, list(rows[0])))


if __name__ == "__main__":
    main()
