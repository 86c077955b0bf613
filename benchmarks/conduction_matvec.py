"""The thermal step against the hardware's limit for its largest part: the LAMMPS thermal run (all
five thermal effects, frozen lattice bed, as in throughput.py) per step, against the conduction of
the same contact list as one scipy.sparse matrix-vector product per step, in the same process.

The step is measured in steady state: LAMMPS' own loop times (the callback runs inside the loop)
of a run of SEGMENTS segments of STEPS steps, the first segment left out (its setup and the first
callback's one-off work), from the case's log.lammps. Both ways of conducting heat on a frozen bed
are measured: `numerics.frozen_contacts = "slswf"` (the default: the callback's sparse product
over the fixed contacts, pair zero, no wall) and "lammps" (pair granular and wall/gran compute the
contacts' forces and heat every step, as slswf 0.1 did).

    python benchmarks/conduction_matvec.py [SIZES ...] [--beam-radius M] [--repeats K]   (default 10000 100000, 3 repeats)"""
from __future__ import annotations

import argparse
import shutil
import statistics
import time

import numpy as np
from scipy.sparse import coo_matrix

from _common import OUT, echo, loop_ms_per_step, table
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


def lengthened(s, k: int):
    """The scene with its scan k times longer in steps (k output segments): the beam k times
    slower, the same step and output interval."""
    return s.model_copy(update={"laser": s.laser.model_copy(update={"speed": s.laser.speed / k})})


SEGMENTS = 8  # of STEPS steps: 7 x 20 steps measured, a second or more at 1e5 particles


def step_ms(s, b, out, name, prepared=None) -> float:
    """Steady-state ms per step of scene s (see the module's docstring)."""
    sk = lengthened(s, SEGMENTS)
    shutil.rmtree(out / name, ignore_errors=True)
    summ = case.run(sk, out / name, bed=b, prepared=prepared or case.prepare(sk, bed=b))
    assert summ["status"] == "ok", summ["error"]
    return loop_ms_per_step(out / name)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sizes", nargs="*", type=int, default=[10_000, 100_000])
    ap.add_argument("--beam-radius", type=float, default=None,
                    help="m; default 1/12 of the bed's side (a third of the bed under the beam's reach); 200e-6 is the "
                         "seed paper's beam")
    ap.add_argument("--repeats", type=int, default=3,
                    help="step and matvec measured this many times, one after the other; the table gives medians (default 3)")
    a = ap.parse_args(argv)
    OUT.mkdir(exist_ok=True)
    rows = []
    for n in a.sizes:
        s, b = lattice_case(n, OUT, a.beam_radius)
        pair = s.model_copy(update={"numerics": s.numerics.model_copy(update={"frozen_contacts": "lammps"})})
        case.run(s, OUT / f"matvec-warm-{n}", bed=b)  # the first LAMMPS instance pays its loading
        model, _ = case.prepare(s, bed=b)
        prepared = case.prepare(lengthened(s, SEGMENTS), bed=b)
        steps, products = [], []
        for _ in range(a.repeats):  # each step beside a matvec measured just after it: a change of load falls on both
            steps.append(step_ms(s, b, OUT, f"matvec-slswf-{n}", prepared))
            mv, contacts = matvec_ms(model)
            products.append(mv)
            echo(f"{b.n} particles: step {steps[-1]:.3f} ms, matvec {mv:.3f} ms ({steps[-1] / mv:.1f}x)")
        slow = step_ms(pair, b, OUT, f"matvec-pair-{n}")
        fast, mv = statistics.median(steps), statistics.median(products)
        each = [x / y for x, y in zip(steps, products)]
        rows.append({"particles": b.n, "contacts": contacts, "beam_radius_m": s.laser.radius, "repeats": a.repeats,
                     "step_ms_slswf": fast, "step_ms_pair_granular": slow, "matvec_ms": mv, "ratio_slswf": fast / mv,
                     "ratio_min": min(each), "ratio_max": max(each), "ratio_pair_granular": slow / mv,
                     "particle_steps_per_s": b.n / (fast / 1e3), "matvec_contact_steps_per_s": contacts / (mv / 1e3)})
        echo(table(rows[-1:], list(rows[-1])))
    echo("thermal step (all five effects, steady state) against a scipy.sparse conduction matvec on the same contacts "
         "(medians of the repeats; ratio of the medians, and the lowest and highest of the repeats' own)")
    echo(table(rows, list(rows[0])))


if __name__ == "__main__":
    main()
