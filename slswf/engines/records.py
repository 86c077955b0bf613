"""Shared by every engine: what a run records, how it is guarded, and how it is written.

- `Tracker`: each particle's peak temperature and its time, and the first time it was fused,
  observed at every step on arrays the engine owns (numpy views of LAMMPS per-atom properties, or
  plain arrays).
- `Guard`: temperatures that are numerically impossible stop the run with a clear error.
- `ledger_row`, `write_ledger`, `write_particles`, `write_dump_frame`, `DumpFiles`: the case-folder
  files an engine's results become (the output contract, README "Output contract")."""
from __future__ import annotations

from pathlib import Path
from typing import IO

import numpy as np
import pandas as pd

from ..core import native
from ..core.csvtext import csv_text
from ..core.errors import RunError
from ..effects import LEDGER_COLUMNS, LEDGER_TERMS, LOSSES, SIDE_TERMS, fusion_temperature, record_cut
from ..model import Model
from ..stability import Timestep, temperature_bounds
from .base import Final, Segment

NOT_FUSED = -1.0  # the per-atom sentinel of "never fused" (NaN in particles.csv)
BAD_NONFINITE, BAD_LOW, BAD_HIGH, BAD_CEILING = 1.0, 2.0, 3.0, 4.0


def _native_ok(*arrays: np.ndarray) -> bool:
    """Arrays a native kernel can work on in place: contiguous float64, all of one length (the
    kernel takes the first's; numpy would raise on a mismatch, C would write past the end)."""
    return all(native.fits(a) and len(a) == len(arrays[0]) for a in arrays)


class Tracker:
    def __init__(self, model: Model):
        self.t_fuse = fusion_temperature(model.scene)
        self._lib = native.kernels()

    def initial(self, temperature: np.ndarray) -> dict[str, np.ndarray]:
        """Start values of the tracked per-particle quantities."""
        return {"tpeak": temperature.copy(), "tpeak_time": np.zeros_like(temperature),
                "tfused": np.where(temperature >= self.t_fuse, 0.0, NOT_FUSED)}

    def observe(self, temperature: np.ndarray, t: float, peak: np.ndarray, t_peak: np.ndarray, t_fused: np.ndarray) -> None:
        """Temperatures at time t: raise peaks, stamp their times and the first time fused (in place)."""
        if self._lib is not None and _native_ok(temperature, peak, t_peak, t_fused):
            self._lib.slswf_observe(temperature.ctypes.data, len(temperature), t, self.t_fuse, peak.ctypes.data,
                                    t_peak.ctypes.data, t_fused.ctypes.data)  # two passes, not six (fixes/step_kernels.c)
            return
        # whole-array masks, not index lists: while a bed heats most particles are hotter than
        # ever every step, and gathering them by index costs four times as much (1e5 particles)
        with np.errstate(invalid="ignore"):
            hotter = temperature > peak
        np.copyto(peak, temperature, where=hotter)
        np.copyto(t_peak, t, where=hotter)
        if temperature.max(initial=-np.inf) >= self.t_fuse:  # NaN is flagged by the guard, not fused
            with np.errstate(invalid="ignore"):
                np.copyto(t_fused, t, where=hotter & (t_fused < 0) & (temperature >= self.t_fuse))


class Guard:
    """Below the coldest initial or boundary temperature (maximum principle), above what all the
    absorbed energy could make of the smallest particle, or not finite: the run has diverged."""

    def __init__(self, model: Model, dt: float):
        self.low, self.high = temperature_bounds(model)
        self.tol = 1e-6 * max(1.0, abs(self.high))
        self.ceiling = model.scene.numerics.max_temperature
        self.dt = dt

    def flag(self, temperature: np.ndarray, bad: np.ndarray) -> bool:
        """Mark impossible temperatures with a code (in place); True when any is."""
        if not len(temperature):
            return False
        lo, hi = float(temperature.min()), float(temperature.max())  # NaN: both NaN, and every test below fails
        if lo >= self.low - self.tol and hi <= min(self.ceiling, self.high + self.tol):
            return False  # the usual step: two reductions instead of four masks
        bad[~np.isfinite(temperature)] = BAD_NONFINITE
        with np.errstate(invalid="ignore"):
            bad[temperature < self.low - self.tol] = BAD_LOW
            bad[temperature > self.ceiling] = BAD_CEILING
            bad[temperature > self.high + self.tol] = BAD_HIGH
        return True

    def codes(self, temperature: np.ndarray) -> np.ndarray:
        bad = np.zeros(len(temperature))
        self.flag(temperature, bad)
        return bad

    def check(self, temperature: np.ndarray, t: float) -> None:
        """Raise the error of the first flagged particle (index = particle - 1)."""
        self.raise_first(self.codes(temperature), temperature, t)

    def raise_first(self, bad: np.ndarray, temperature: np.ndarray, t: float) -> None:
        flagged = np.flatnonzero(bad > 0)
        if not len(flagged):
            return
        i = int(flagged[0])
        T, code = temperature[i], bad[i]
        if code == BAD_NONFINITE:
            msg = f"temperature of particle {i + 1} is {T} near t = {t:.6g} s: the run diverged (time step {self.dt:.3g} s)"
        elif code == BAD_LOW:
            msg = (f"temperature of particle {i + 1} fell to {T:.6g} K near t = {t:.6g} s, below the coldest "
                   f"boundary {self.low:.6g} K: numerically impossible (maximum principle); reduce the time step")
        elif code == BAD_CEILING:
            msg = (f"temperature of particle {i + 1} rose to {T:.6g} K near t = {t:.6g} s, above numerics.max_temperature "
                   f"= {self.ceiling:g} K, where no polymer stays condensed and the model means nothing: lower the power "
                   f"density (laser.power, laser.radius, laser.speed), or raise numerics.max_temperature")
        else:
            msg = (f"temperature of particle {i + 1} rose to {T:.6g} K near t = {t:.6g} s, above {self.high:.6g} K, "
                   f"what all the absorbed energy could make of the smallest particle: numerically impossible")
        raise RunError(msg)


def ledger_row(seg: Segment) -> dict[str, float]:
    """One ledger.csv row: losses reported as heat leaving the particles (positive)."""
    unknown = set(seg.energies) - set(LEDGER_TERMS) | set(seg.side) - set(SIDE_TERMS)
    if unknown:
        raise ValueError(f"the engine reports energies the registry does not know: {sorted(unknown)}")
    row = dict.fromkeys(LEDGER_COLUMNS, 0.0)
    row["time_s"] = seg.time
    for term in LEDGER_TERMS:
        value = seg.energies.get(term, 0.0)
        row[term] = -value if term in LOSSES else value
    row["stored_J"] = seg.stored
    row["max_temperature_K"] = seg.t_max
    row["mean_temperature_K"] = seg.t_mean
    for term in SIDE_TERMS:
        row[term] = seg.side.get(term, 0.0)
    return row


def initial_segment(model: Model) -> Segment:
    t0 = model.t_initial
    return Segment(time=0.0, energies={}, stored=0.0, t_max=float(t0.max()), t_mean=float(t0.mean()))


def write_ledger(folder: Path, rows: list[dict[str, float]]) -> None:
    pd.DataFrame(rows, columns=list(LEDGER_COLUMNS)).to_csv(Path(folder) / "ledger.csv", index=False)


def write_particles(folder: Path, model: Model, final: Final) -> None:
    """particles.csv: the contract's columns, then each ledger term per particle (J, losses
    positive, where the engine has them) and the effects' per-atom properties."""
    columns = {
        "id": np.arange(1, model.bed.n + 1), "x_m": final.xyz[:, 0], "y_m": final.xyz[:, 1], "z_m": final.xyz[:, 2],
        "radius_m": model.bed.radius, "exposed_area_m2": model.exposed_area,
        "final_temperature_K": final.temperature, "peak_temperature_K": final.peak,
        "time_of_peak_s": final.time_of_peak, "time_fused_s": final.time_fused,
    }
    for term in LEDGER_TERMS:
        if term in final.energies:
            columns[term] = -final.energies[term] if term in LOSSES else final.energies[term]
    columns.update(final.props)
    (Path(folder) / "particles.csv").write_text(csv_text(columns))


def fused_times(t_fused: np.ndarray) -> np.ndarray:
    return np.where(t_fused < 0, np.nan, t_fused)


def _frame_header(fh: IO[str], step: int, n: int, lo: np.ndarray, hi: np.ndarray, columns: str) -> None:
    """A LAMMPS text dump frame's header: its step, atom count, box and columns."""
    fh.write(f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS ff ff ff\n")
    fh.write("".join(f"{lo[a]:.16e} {hi[a]:.16e}\n" for a in range(3)))
    fh.write(f"ITEM: ATOMS {columns}\n")


def write_dump_frame(fh: IO[str], step: int, ids: np.ndarray, radius: np.ndarray, xyz: np.ndarray, temperature: np.ndarray) -> None:
    """One frame of the contract's dump (LAMMPS text dump: id type radius x y z temperature), as
    written by engines whose own output is not a LAMMPS dump."""
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    _frame_header(fh, step, len(ids), lo, hi, "id type radius x y z temperature")
    fh.write("".join(f"{int(k)} 1 {rk:.10g} {x:.10g} {y:.10g} {z:.10g} {t:.10g}\n"
                     for k, (x, y, z), t, rk in zip(ids, xyz, temperature, radius)))


def write_melt_frame(fh: IO[str], step: int, ids: np.ndarray, xyz: np.ndarray, temperature: np.ndarray, threshold: float) -> None:
    """One frame of the melt record (melt.lammpstrj: id x y z temperature of the particles at or
    above `threshold`), as LAMMPS writes it with dump_modify thresh."""
    on = temperature >= threshold
    ids, xyz, temperature = ids[on], xyz[on], temperature[on]
    order = np.argsort(ids, kind="stable")
    _frame_header(fh, step, len(ids), np.zeros(3), np.zeros(3), "id x y z temperature")
    fh.write("".join(f"{int(k)} {x:.10g} {y:.10g} {z:.10g} {t:.10g}\n" for k, (x, y, z), t in zip(ids[order], xyz[order], temperature[order])))


class DumpFiles:
    """The contract's dump (every particle, every ts.steps_per_dump steps and at the run's end) and
    the melt record (every output), for engines whose own output is not a LAMMPS dump."""

    def __init__(self, folder: Path, model: Model, ts: Timestep):
        self.ts, self.threshold = ts, record_cut(model.scene)
        self.melt: IO[str] | None = open(Path(folder) / "melt.lammpstrj", "w")
        self.dump: IO[str] | None = open(Path(folder) / "dump.lammpstrj", "w") if model.scene.output.dumps else None

    def write(self, step: int, ids: np.ndarray, radius: np.ndarray, xyz: np.ndarray, temperature: np.ndarray) -> None:
        """The output at `step` (every output of the run, the first and the last included)."""
        if self.melt is not None:
            write_melt_frame(self.melt, step, ids, xyz, temperature, self.threshold)
        if self.dump is not None and (step % self.ts.steps_per_dump == 0 or step >= self.ts.steps):
            write_dump_frame(self.dump, step, ids, radius, xyz, temperature)

    def close(self) -> None:
        for fh in (self.melt, self.dump):
            if fh is not None:
                fh.close()
        self.melt = self.dump = None
