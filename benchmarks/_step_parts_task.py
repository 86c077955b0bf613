"""The runner of step_parts.py: runs one prepared case folder like `python -m slswf.hpc.task`
(under mpiexec: every rank), with a wall clock around each part of the per-step callback, and
writes each rank's per-step medians to PARTS.<rank>.json.

    python benchmarks/_step_parts_task.py CASE_DIR PARTS [--empty]

--empty: after the first output segment the callback does nothing (no heat is added: a timing
probe of LAMMPS' own step, not a result). Steps of the first segment are left out (set-up and the
first call's one-off work)."""
from __future__ import annotations

import json
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

from slswf.engines.lammps import engine as lammps_engine
from slswf.engines.lammps.mpi import mpi_rank
from slswf.hpc import task

SKIP = 20  # steps: the first output segment of throughput.py's case


def instrument(empty: bool) -> dict[str, list[float]]:
    """Wrap LammpsEngine's per-step parts; returns {part: seconds per measured step}."""
    parts: dict[str, list[float]] = defaultdict(list)
    last_end = [0.0]
    step_of = lammps_engine.LammpsEngine._step

    def timed(name: str, f):
        def g(*a, **k):
            t = time.perf_counter()
            r = f(*a, **k)
            parts[name].append(time.perf_counter() - t)
            return r
        return g

    def step(self, step: int, nlocal: int) -> None:
        if not getattr(self, "_timed", False):  # wrap once, on the first call
            self._timed = True
            self.laws = [(timed(term or type(law).__name__, law), term, native) for law, term, native in self.laws]
            self.tracker.observe = timed("peak tracking", self.tracker.observe)
            self.guard.flag = timed("guard", self.guard.flag)
            if self.storage is not None:
                self.storage.step = timed("storage", self.storage.step)
        start = time.perf_counter()
        if step <= SKIP:
            step_of(self, step, nlocal)
            for v in parts.values():
                v.clear()
        elif not empty:
            step_of(self, step, nlocal)
        end = time.perf_counter()
        if step > SKIP:
            parts["callback"].append(end - start)
            if last_end[0]:
                parts["LAMMPS between callbacks"].append(start - last_end[0])
        last_end[0] = end

    lammps_engine.LammpsEngine._step = step
    return parts


def main(argv: list[str]) -> int:
    folder, out = Path(argv[0]), Path(argv[1])
    parts = instrument("--empty" in argv[2:])
    code = task.main([str(folder)])
    medians = {name: 1e3 * statistics.median(v) for name, v in parts.items() if v}
    out.with_name(f"{out.name}.{mpi_rank()}.json").write_text(json.dumps(medians))
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
