"""Engine `lammps`: runs a case in-process through the `lammps` Python module, on one MPI rank
or on several (launched with mpiexec/srun; every rank runs this same code).

The deck is run in segments of the output interval. Effects LAMMPS cannot express with
per-particle data (laser exposure, convection and radiation over each particle's visible area)
and the monitor (peak temperature of every particle at every step, guards, the energy ledger)
run as `fix external` callbacks on each rank's own atoms; their heat enters LAMMPS' heat-flow
array before `fix heat/flow` integrates it. Bookkeeping lives in per-atom properties, so LAMMPS
reduces it over ranks and carries it with atoms that move.
"""
from __future__ import annotations

import os
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from ..deck import ledger_terms, run_deck
from ..effects import StepState, enabled
from ..errors import RunError
from ..model import Model
from ..stability import Timestep, temperature_bounds

ENGINE = "lammps"
LEDGER_COLUMNS = ["time_s", "laser_absorbed_J", "convection_J", "radiation_J", "plate_J", "stored_J", "max_temperature_K",
                  "mean_temperature_K", "laser_transmitted_J"]
LOSSES = ("convection_J", "radiation_J", "plate_J")  # reported as heat leaving the particles
BAD_NONFINITE, BAD_LOW, BAD_HIGH = 1.0, 2.0, 3.0


@contextmanager
def working_directory(path: Path):
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


class Runner:
    def __init__(self, model: Model, ts: Timestep, progress: bool = False):
        self.model, self.ts, self.progress = model, ts, progress
        self.low, self.high = temperature_bounds(model)
        self.t_sinter = model.scene.material.sintering_temperature
        self.effects = enabled(model.scene)
        self.terms = ledger_terms(model)
        self.last_step: dict[str, int] = {}
        self.sintering = model.scene.effects.sintering
        self.bonds: list[tuple[int, int, float]] = []  # (id_i, id_j, time formed)
        self._bonded: set[tuple[int, int]] = set()
        self.side: dict[str, float] = {}  # global side records (same on every rank), J
        self.lmp = None

    # -- per-step callbacks -------------------------------------------------------------------

    def _state(self, step: int, nlocal: int, tag) -> StepState:
        lmp = self.lmp
        temp = lmp.numpy.extract_atom("temperature")[:nlocal]
        hf = lmp.numpy.extract_atom("heatflow")[:nlocal]
        rows = np.asarray(tag[:nlocal], dtype=np.int64) - 1
        return StepState(rows=rows, temperature=temp, heatflow=hf, t_mid=(step - 0.5) * self.ts.dt, dt=self.ts.dt)

    def _fresh(self, key: str, step: int) -> bool:
        """A callback also fires during each segment's setup (no integration follows): count a step once."""
        if step <= self.last_step.get(key, 0):
            return False
        self.last_step[key] = step
        return True

    def _prop(self, name: str, nlocal: int) -> np.ndarray:
        return self.lmp.numpy.extract_atom(name)[:nlocal]

    def _hook_callback(self, effect, hook):
        prop = f"d_{effect.ledger_term}"

        def cb(caller, step, nlocal, tag, x, f):
            s = self._state(step, nlocal, tag)
            q = hook(s)
            s.heatflow += q
            if self._fresh(effect.name, step):
                self._prop(prop, nlocal)[:] += q * self.ts.dt
                for k, w in s.extra.items():
                    self.side[k] = self.side.get(k, 0.0) + w * self.ts.dt

        return cb

    def _monitor_callback(self):
        rates = [(f"d_{e.ledger_term}", e.ledger_rate(self.model)) for e in self.effects]
        rates = [(p, r) for p, r in rates if r is not None]
        tol = 1e-6 * max(1.0, abs(self.high))

        def cb(caller, step, nlocal, tag, x, f):
            if not self._fresh("monitor", step):
                return
            s = self._state(step, nlocal, tag)
            self._observe(s.temperature, nlocal, (step - 1) * self.ts.dt, tol)  # T now: start of this step
            for prop, rate in rates:
                self._prop(prop, nlocal)[:] += rate(s) * self.ts.dt

        return cb

    def _observe(self, temp: np.ndarray, nlocal: int, t: float, tol: float) -> None:
        bad = self._prop("d_bad", nlocal)
        bad[~np.isfinite(temp)] = BAD_NONFINITE
        with np.errstate(invalid="ignore"):
            bad[temp < self.low - tol] = BAD_LOW
            bad[temp > self.high + tol] = BAD_HIGH
        peak, t_peak, t_fused = (self._prop(n, nlocal) for n in ("d_tpeak", "d_tpeak_time", "d_tfused"))
        with np.errstate(invalid="ignore"):
            hotter = temp > peak
        if hotter.any():
            peak[hotter] = temp[hotter]
            t_peak[hotter] = t
            first = hotter & (t_fused < 0) & (temp >= self.t_sinter)
            t_fused[first] = t

    # -- the run ---------------------------------------------------------------------------------

    def run(self, case: Path) -> dict:
        """Run on every rank; rank 0 writes ledger.csv and particles.csv. Returns run info."""
        from .._mpi import new_lammps

        model, ts = self.model, self.ts
        case = Path(case).resolve()  # we chdir into it
        deck = run_deck(model, ts, __version__)
        rows_ledger: list[dict] = []
        t_wall = time.perf_counter()
        with working_directory(case):
            lmp = self.lmp = new_lammps(log="log.lammps")
            try:
                rank, ranks = lmp.extract_setting("world_rank"), lmp.extract_setting("world_size")
                version = str(lmp.version())
                if rank == 0:
                    (case / "in.lammps").write_text(deck)
                    if self.sintering:
                        from ..bed import data_box, write_data

                        b = model.bed
                        write_data(case / "bed.bpm.data", b.xyz, b.radius, b.density,
                                   data_box(model.scene.bed.length, model.scene.bed.width, b.xyz, b.radius), style="bpm/sphere")
                lmp.commands_string(deck)
                self._initialise()
                for e in self.effects:
                    hook = e.hook(model)
                    if hook is not None:
                        lmp.set_fix_external_callback(e.name, self._hook_callback(e, hook))
                lmp.set_fix_external_callback("monitor", self._monitor_callback())
                n_total = lmp.get_natoms()
                n_seg = ts.steps // ts.steps_per_output
                bar = _bar(self.progress and rank == 0, model.scene.name, n_seg)
                t0 = model.t_initial
                rows_ledger.append({**dict.fromkeys(LEDGER_COLUMNS, 0.0), "max_temperature_K": float(t0.max()),
                                    "mean_temperature_K": float(t0.mean())})
                for k in range(n_seg):
                    try:
                        lmp.command(f"run {ts.steps_per_output}" + (" pre no post no" if k else ""))
                    except Exception as e:  # LAMMPS errors: lost atoms, bad input it found itself
                        raise RunError(f"LAMMPS stopped: {str(e).splitlines()[0]}") from None
                    self._check(ts.steps_per_output * (k + 1))
                    if lmp.get_natoms() != n_total:
                        raise RunError(f"lost atoms: {n_total - lmp.get_natoms()} of {n_total} left the box")
                    t = (k + 1) * ts.steps_per_output * ts.dt
                    if self.sintering:
                        self._sinter(t)
                    row = self._ledger_row(t)
                    rows_ledger.append(row)
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix_str(f"t={t * 1e3:.2f} ms Tmax={row['max_temperature_K']:.1f} K")
                if bar is not None:
                    bar.close()
                # the last temperatures are seen by no further callback
                nlocal = lmp.extract_setting("nlocal")
                self._observe(self._prop("temperature", nlocal), nlocal, ts.steps * ts.dt, 1e-6 * max(1.0, abs(self.high)))
                self._check(ts.steps)
                per_atom = {name: self._gather(name) for name in ("temperature", "d_tpeak", "d_tpeak_time", "d_tfused")}
                xyz = np.ctypeslib.as_array(lmp.gather_atoms("x", 1, 3)).reshape(-1, 3).copy()
            finally:
                lmp.close()
                self.lmp = None
        wall = time.perf_counter() - t_wall
        if rank == 0:
            pd.DataFrame(rows_ledger, columns=LEDGER_COLUMNS).to_csv(case / "ledger.csv", index=False)
            if self.sintering:
                pd.DataFrame(self.bonds, columns=["id_i", "id_j", "time_s"]).to_csv(case / "bonds.csv", index=False)
            t_fused = per_atom["d_tfused"]
            pd.DataFrame({
                "id": np.arange(1, model.bed.n + 1), "x_m": xyz[:, 0], "y_m": xyz[:, 1], "z_m": xyz[:, 2],
                "radius_m": model.bed.radius, "exposed_area_m2": model.exposed_area,
                "final_temperature_K": per_atom["temperature"], "peak_temperature_K": per_atom["d_tpeak"],
                "time_of_peak_s": per_atom["d_tpeak_time"], "time_fused_s": np.where(t_fused < 0, np.nan, t_fused),
            }).to_csv(case / "particles.csv", index=False, float_format="%.10g")
        return {"wall_time_s": wall, "steps": ts.steps, "timestep_s": ts.dt, "particles": model.bed.n,
                "ranks": ranks, "rank": rank, "engine_version": version}

    def _sinter(self, t: float) -> None:
        """Create the bonds the paper's criteria allow now (every rank: same gathered data, same commands)."""
        from ..effects.sintering import new_bonds

        xyz = np.ctypeslib.as_array(self.lmp.gather_atoms("x", 1, 3)).reshape(-1, 3)
        vel = np.ctypeslib.as_array(self.lmp.gather_atoms("v", 1, 3)).reshape(-1, 3)
        pairs = new_bonds(self.model, xyz, vel, self._gather("temperature"), self._bonded)
        for n, (i, j) in enumerate(pairs):
            special = "yes" if n == len(pairs) - 1 else "no"  # rebuild the special lists once
            self.lmp.command(f"create_bonds single/bond 1 {i + 1} {j + 1} special {special}")
            self._bonded.add((i, j))
            self.bonds.append((i + 1, j + 1, t))

    def _initialise(self) -> None:
        """Per-particle start values on this rank's atoms (the deck set the uniform preheat)."""
        lmp, model = self.lmp, self.model
        nlocal = lmp.extract_setting("nlocal")
        rows = np.asarray(lmp.numpy.extract_atom("id")[:nlocal]) - 1
        if model.initial_velocity is not None:
            lmp.numpy.extract_atom("v")[:nlocal] = np.asarray(model.initial_velocity, float)[rows]
        t0 = model.t_initial[rows]
        self._prop("temperature", nlocal)[:] = t0
        self._prop("d_tpeak", nlocal)[:] = t0
        self._prop("d_tfused", nlocal)[:] = np.where(t0 >= self.t_sinter, 0.0, -1.0)

    def _gather(self, name: str) -> np.ndarray:
        """A per-atom quantity over all ranks, ordered by atom id (collective)."""
        lmp = self.lmp
        if name.startswith("d_"):
            return np.ctypeslib.as_array(lmp.gather(name, 1, 1)).copy()
        return np.ctypeslib.as_array(lmp.gather_atoms(name, 1, 1)).copy()

    def _check(self, step: int) -> None:
        """Raise the guard's error if any particle was flagged (collective: every rank takes part)."""
        if self.lmp.extract_compute("bad", 0, 0) <= 0:
            return
        bad, temp = self._gather("d_bad"), self._gather("temperature")
        i = int(np.flatnonzero(bad > 0)[0])
        t = step * self.ts.dt
        code = bad[i]
        if code == BAD_NONFINITE:
            msg = f"temperature of particle {i + 1} is {temp[i]} near t = {t:.6g} s: the run diverged (time step {self.ts.dt:.3g} s)"
        elif code == BAD_LOW:
            msg = (f"temperature of particle {i + 1} fell to {temp[i]:.6g} K near t = {t:.6g} s, below the coldest "
                   f"boundary {self.low:.6g} K: numerically impossible (maximum principle); reduce the time step")
        else:
            msg = (f"temperature of particle {i + 1} rose to {temp[i]:.6g} K near t = {t:.6g} s, above {self.high:.6g} K, "
                   f"what all the absorbed energy could make of the smallest particle: numerically impossible")
        raise RunError(msg)

    def _ledger_row(self, t: float) -> dict:
        """Cumulative energies now, summed over all ranks by LAMMPS (collective)."""
        lmp, model = self.lmp, self.model
        nlocal = lmp.extract_setting("nlocal")
        rows = np.asarray(lmp.numpy.extract_atom("id")[:nlocal]) - 1
        temp = self._prop("temperature", nlocal)
        self._prop("d_stored", nlocal)[:] = model.capacity[rows] * (temp - model.t_initial[rows])
        n = 1 + len(self.terms)  # compute reduce gives a scalar for one input, a vector for more
        sums = [lmp.extract_compute("ledger", 0, 0)] if n == 1 else [lmp.extract_compute("ledger", 0, 1)[i] for i in range(n)]
        row = dict.fromkeys(LEDGER_COLUMNS, 0.0)
        row["time_s"] = t
        row["stored_J"] = sums[0]
        for term, value in zip(self.terms, sums[1:]):
            row[term] = -value if term in LOSSES else value
        row["max_temperature_K"] = lmp.extract_compute("Tmax", 0, 0)
        row["mean_temperature_K"] = lmp.extract_compute("Tmean", 0, 0)
        row["laser_transmitted_J"] = self.side.get("laser_transmitted_J", 0.0)
        return row


def _bar(progress: bool, name: str, total: int):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=name, unit="output", bar_format="{l_bar}{bar}| {n}/{total} outputs [{elapsed}<{remaining}] {postfix}")
