"""Engine `lammps`: runs a case in-process through the `lammps` Python module.

The deck is run in segments of the output interval. Effects LAMMPS cannot express with
per-particle data (laser exposure, convection and radiation over each particle's visible area)
and the monitor (peak temperature of every particle at every step, guards) run as `fix external`
callbacks; their heat enters LAMMPS' heat-flow array before `fix heat/flow` integrates it.
"""
from __future__ import annotations

import math
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from ..deck import run_deck
from ..effects import StepState, enabled
from ..errors import RunError
from ..model import Model
from ..stability import Timestep, temperature_bounds

ENGINE = "lammps"
LEDGER_COLUMNS = ["time_s", "laser_absorbed_J", "convection_J", "radiation_J", "plate_J", "stored_J", "max_temperature_K",
                  "mean_temperature_K", "laser_transmitted_J"]


def lammps_version() -> str:
    from .._mpi import new_lammps

    lmp = new_lammps()
    try:
        return str(lmp.version())
    finally:
        lmp.close()


@contextmanager
def working_directory(path: Path):
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


@dataclass
class Monitor:
    """Per-step bookkeeping shared by the callbacks of one run."""

    model: Model
    ts: Timestep
    low: float
    high: float
    peak: np.ndarray = field(init=False)
    t_peak: np.ndarray = field(init=False)
    added: dict[str, float] = field(default_factory=dict)  # cumulative J per ledger term (heat into particles)
    error: str | None = None
    last_step: dict[str, int] = field(default_factory=dict)

    def __post_init__(self):
        self.peak = self.model.t_initial.copy()
        self.t_peak = np.zeros(self.model.bed.n)
        self.t_sinter = self.model.scene.material.sintering_temperature
        self.t_fused = np.where(self.peak >= self.t_sinter, 0.0, np.nan)  # first time at or above T_s

    def observe(self, rows: np.ndarray, temp: np.ndarray, t: float) -> None:
        if self.error:
            return
        bad = ~np.isfinite(temp)
        if bad.any():
            i = int(rows[np.argmax(bad)])
            self.error = f"temperature of particle {i + 1} is {temp[bad][0]} at t = {t:.6g} s: the run diverged (time step {self.ts.dt:.3g} s)"
            return
        lo, hi = float(temp.min()), float(temp.max())
        tol = 1e-6 * max(1.0, abs(self.high))
        if lo < self.low - tol:
            i = int(rows[np.argmin(temp)])
            self.error = (f"temperature of particle {i + 1} fell to {lo:.6g} K at t = {t:.6g} s, below the coldest "
                          f"boundary {self.low:.6g} K: numerically impossible (maximum principle); reduce the time step")
            return
        if hi > self.high + tol:
            i = int(rows[np.argmax(temp)])
            self.error = (f"temperature of particle {i + 1} rose to {hi:.6g} K at t = {t:.6g} s, above {self.high:.6g} K, "
                          f"what all the absorbed energy could make of the smallest particle: numerically impossible")
            return
        hotter = temp > self.peak[rows]
        if hotter.any():
            r = rows[hotter]
            self.peak[r] = temp[hotter]
            self.t_peak[r] = t
            first = np.isnan(self.t_fused[r]) & (temp[hotter] >= self.t_sinter)
            self.t_fused[r[first]] = t


class Runner:
    def __init__(self, model: Model, ts: Timestep, progress: bool = False):
        self.model, self.ts, self.progress = model, ts, progress
        low, high = temperature_bounds(model)
        self.mon = Monitor(model, ts, low, high)
        self.effects = enabled(model.scene)
        self.lmp = None

    def _state(self, step: int, nlocal: int, tag) -> StepState:
        lmp = self.lmp
        temp = lmp.numpy.extract_atom("temperature")[:nlocal]
        hf = lmp.numpy.extract_atom("heatflow")[:nlocal]
        rows = np.asarray(tag[:nlocal], dtype=np.int64) - 1
        return StepState(rows=rows, temperature=temp, heatflow=hf, t_mid=(step - 0.5) * self.ts.dt, dt=self.ts.dt)

    def _fresh(self, key: str, step: int) -> bool:
        """A callback also fires during each segment's setup (no integration follows): count a step once."""
        if step <= self.mon.last_step.get(key, 0):
            return False
        self.mon.last_step[key] = step
        return True

    def _make_hook_callback(self, effect, hook):
        term = effect.ledger_term

        def cb(caller, step, nlocal, tag, x, f):
            s = self._state(step, nlocal, tag)
            watt = hook(s)
            if term and self._fresh(effect.name, step):
                self.mon.added[term] = self.mon.added.get(term, 0.0) + watt * self.ts.dt
                for k, w in s.extra.items():
                    self.mon.added[k] = self.mon.added.get(k, 0.0) + w * self.ts.dt

        return cb

    def _monitor_callback(self):
        rates = [(e.ledger_term, e.ledger_rate(self.model)) for e in self.effects]
        rates = [(t, r) for t, r in rates if r is not None]

        def cb(caller, step, nlocal, tag, x, f):
            if not self._fresh("monitor", step):
                return
            s = self._state(step, nlocal, tag)
            # temperatures now are those at the start of this step, time (step - 1) dt
            self.mon.observe(s.rows, s.temperature, (step - 1) * self.ts.dt)
            for term, rate in rates:
                self.mon.added[term] = self.mon.added.get(term, 0.0) + rate(s) * self.ts.dt
            if self.mon.error:
                self.lmp.set_internal_variable("slswf_halt", 1.0)

        return cb

    def run(self, case: Path) -> dict:
        from .._mpi import new_lammps

        model, ts = self.model, self.ts
        deck = run_deck(model, ts, __version__)
        (case / "in.lammps").write_text(deck)
        capacity = model.capacity
        rows_ledger: list[dict] = []
        t_wall = time.perf_counter()
        with working_directory(case):
            lmp = self.lmp = new_lammps(log="log.lammps")
            try:
                lmp.commands_string(deck)
                if model.initial_temperature is not None:  # per-particle start (tests, restarts)
                    nlocal = lmp.extract_setting("nlocal")
                    rows = np.asarray(lmp.numpy.extract_atom("id")[:nlocal]) - 1
                    lmp.numpy.extract_atom("temperature")[:nlocal] = model.t_initial[rows]
                for e in self.effects:
                    hook = e.hook(model)
                    if hook is not None:
                        lmp.set_fix_external_callback(e.name, self._make_hook_callback(e, hook))
                lmp.set_fix_external_callback("monitor", self._monitor_callback())
                n_total = lmp.get_natoms()
                n_seg = ts.steps // ts.steps_per_output
                bar = _bar(self.progress, model.scene.name, n_seg)
                rows_ledger.append(self._ledger_row(0.0, capacity))
                for k in range(n_seg):
                    lmp.command(f"run {ts.steps_per_output}" + (" pre no post no" if k else ""))
                    if self.mon.error:
                        raise RunError(self.mon.error)
                    if lmp.get_natoms() != n_total:
                        raise RunError(f"lost atoms: {n_total - lmp.get_natoms()} of {n_total} left the box at t = {(k + 1) * ts.steps_per_output * ts.dt:.6g} s")
                    t = (k + 1) * ts.steps_per_output * ts.dt
                    row = self._ledger_row(t, capacity)
                    rows_ledger.append(row)
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix_str(f"t={t * 1e3:.2f} ms Tmax={row['max_temperature_K']:.1f} K")
                if bar is not None:
                    bar.close()
                # the last temperatures are seen by no further callback
                nlocal = lmp.extract_setting("nlocal")
                tag = lmp.numpy.extract_atom("id")[:nlocal]
                s = self._state(ts.steps + 1, nlocal, tag)
                self.mon.observe(s.rows, s.temperature, ts.steps * ts.dt)
                if self.mon.error:
                    raise RunError(self.mon.error)
                xyz = np.empty((model.bed.n, 3))
                xyz[s.rows] = lmp.numpy.extract_atom("x")[:nlocal]
                final_t = np.empty(model.bed.n)
                final_t[s.rows] = s.temperature
            finally:
                lmp.close()
                self.lmp = None
        wall = time.perf_counter() - t_wall
        pd.DataFrame(rows_ledger, columns=LEDGER_COLUMNS).to_csv(case / "ledger.csv", index=False)
        particles = pd.DataFrame({
            "id": np.arange(1, model.bed.n + 1), "x_m": xyz[:, 0], "y_m": xyz[:, 1], "z_m": xyz[:, 2],
            "radius_m": model.bed.radius, "exposed_area_m2": model.exposed_area,
            "final_temperature_K": final_t, "peak_temperature_K": self.mon.peak, "time_of_peak_s": self.mon.t_peak,
            "time_fused_s": self.mon.t_fused,
        })
        particles.to_csv(case / "particles.csv", index=False, float_format="%.10g")
        return {"wall_time_s": wall, "steps": ts.steps, "timestep_s": ts.dt, "particles": model.bed.n}

    def _ledger_row(self, t: float, capacity: np.ndarray) -> dict:
        lmp = self.lmp
        nlocal = lmp.extract_setting("nlocal")
        temp = lmp.numpy.extract_atom("temperature")[:nlocal]
        tag = np.asarray(lmp.numpy.extract_atom("id")[:nlocal]) - 1
        t0 = self.model.t_initial[tag]
        added = self.mon.added
        return {
            "time_s": t,
            "laser_absorbed_J": added.get("laser_absorbed_J", 0.0),
            "convection_J": -added.get("convection_J", 0.0),
            "radiation_J": -added.get("radiation_J", 0.0),
            "plate_J": -added.get("plate_J", 0.0),
            "stored_J": float(np.sum(capacity[tag] * (temp - t0))),
            "max_temperature_K": float(temp.max()),
            "mean_temperature_K": float(temp.mean()),
            "laser_transmitted_J": added.get("laser_transmitted_J", 0.0),
        }


def _bar(progress: bool, name: str, total: float):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=name, unit="output", bar_format="{l_bar}{bar}| {n}/{total} outputs [{elapsed}<{remaining}] {postfix}")
