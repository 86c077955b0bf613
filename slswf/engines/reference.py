"""Engine `reference`: the seed paper's own equations (1)-(14) in vectorised numpy, independent of
LAMMPS. Grid (cell-list) contact search (eq. 1, 4), Hooke-damped normal and Coulomb tangential
forces (eq. 2-3, 5), wall forces (eq. 8), contact and wall conduction, convection and radiation
(eq. 6-10), the moving Gaussian absorbed over what each particle sees (eq. 12-13, the same exposure
as every engine), and the explicit update (eq. 14). It writes the same case folder, and doubles
as an oracle in tests."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from ..casefolder import write_json
from ..effects import LaserSource
from ..errors import RunError
from ..model import SIGMA_SB, Model
from ..stability import Timestep, temperature_bounds
from .lammps_engine import LEDGER_COLUMNS

ENGINE = "reference"
GRAVITY = 9.81


def cell_list_pairs(xyz: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i < j) with |p_i - p_j| <= r_i + r_j (eq. 1) by a uniform grid of cells of side 2 r_max:
    only the 13 forward neighbour cells and the own cell are searched."""
    n = len(radius)
    if n < 2:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    side = 2.0 * float(radius.max())
    lo = xyz.min(axis=0)
    cell = np.floor((xyz - lo) / side).astype(np.int64)
    dims = cell.max(axis=0) + 1
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.argsort(key, kind="stable")
    skey = key[order]
    n_cells = int(dims.prod())
    start = np.searchsorted(skey, np.arange(n_cells), side="left")
    count = np.searchsorted(skey, np.arange(n_cells), side="right") - start
    offsets = [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)]
    offsets = [o for o in offsets if o > (0, 0, 0)] + [(0, 0, 0)]
    ii, jj = [], []
    for o in offsets:
        nb = cell + np.array(o)
        ok = np.all((nb >= 0) & (nb < dims), axis=1)
        i_idx = np.flatnonzero(ok)
        nkey = (nb[ok, 0] * dims[1] + nb[ok, 1]) * dims[2] + nb[ok, 2]
        c = count[nkey]
        rep_i = np.repeat(i_idx, c)
        first = np.repeat(start[nkey], c)
        within = np.arange(len(rep_i)) - np.repeat(np.cumsum(c) - c, c)
        rep_j = order[first + within]
        if o == (0, 0, 0):
            keep = rep_i < rep_j
            rep_i, rep_j = rep_i[keep], rep_j[keep]
        ii.append(rep_i)
        jj.append(rep_j)
    i, j = np.concatenate(ii), np.concatenate(jj)
    d = np.linalg.norm(xyz[i] - xyz[j], axis=1)
    delta = radius[i] + radius[j] - d  # eq. 4
    touch = delta > 0
    pairs = np.stack([np.minimum(i, j), np.maximum(i, j)], axis=1)[touch]
    return pairs, delta[touch]


class ReferenceRunner:
    def __init__(self, model: Model, ts: Timestep, progress: bool = False):
        self.model, self.ts, self.progress = model, ts, progress
        self.low, self.high = temperature_bounds(model)

    def run(self, case: Path) -> dict:
        m, s, ts = self.model, self.model.scene, self.ts
        case = Path(case).resolve()
        eff = set(s.effects.enabled)
        n = m.bed.n
        xyz = m.bed.xyz.copy()
        r = m.bed.radius
        mass = m.bed.mass
        C = m.capacity
        T = m.t_initial.copy()
        vel = np.zeros_like(xyz)
        env = s.environment
        area = m.exposed_area
        laser = LaserSource(m) if "laser" in eff else None
        k_c, k_w = m.k_contact, m.k_plate
        pairs, delta = cell_list_pairs(xyz, r)
        write_json(case / "reference.json", {"engine": ENGINE, "equations": "seed paper (1)-(14)", "dt_s": ts.dt,
                                             "steps": ts.steps, "k_contact": k_c, "k_plate": k_w, "contacts": int(len(pairs))})
        peak, t_peak = T.copy(), np.zeros(n)
        t_fused = np.where(T >= s.material.sintering_temperature, 0.0, np.nan)
        acc = dict.fromkeys(("laser_absorbed_J", "convection_J", "radiation_J", "plate_J", "laser_transmitted_J"), 0.0)
        ledger = [self._row(0.0, T, acc)]
        dump = open(case / "dump.lammpstrj", "w") if s.output.dumps else None
        if dump:
            self._dump(dump, 0, xyz, T, r)
        t_wall = time.perf_counter()
        tol = 1e-6 * max(1.0, abs(self.high))
        for step in range(1, ts.steps + 1):
            if "mechanics" in eff and step > 1:
                pairs, delta = cell_list_pairs(xyz, r)
            q = np.zeros(n)
            if "conduction" in eff and len(pairs):  # eq. 6-7
                i, j = pairs[:, 0], pairs[:, 1]
                a = np.sqrt(delta * r[i] * r[j] / (r[i] + r[j]))
                qij = 2.0 * k_c * a * (T[j] - T[i])
                np.add.at(q, i, qij)
                np.add.at(q, j, -qij)
            if "plate" in eff:  # eq. 9
                dw = np.maximum(r - xyz[:, 2], 0.0)
                qp = 2.0 * k_w * np.sqrt(dw * r) * (env.plate_temperature - T)
                q += qp
                acc["plate_J"] -= qp.sum() * ts.dt
            if "convection" in eff:  # eq. 10
                qc = env.convection_coefficient * area * (env.chamber_temperature - T)
                q += qc
                acc["convection_J"] -= qc.sum() * ts.dt
            if "radiation" in eff:
                qr = s.material.emissivity * SIGMA_SB * area * (env.chamber_temperature**4 - T**4)
                q += qr
                acc["radiation_J"] -= qr.sum() * ts.dt
            if laser is not None:  # eq. 12-13
                ql = laser.absorbed((step - 0.5) * ts.dt)
                q += ql
                acc["laser_absorbed_J"] += ql.sum() * ts.dt
                acc["laser_transmitted_J"] += laser.transmitted * ts.dt
            if "mechanics" in eff:
                xyz, vel = self._move(xyz, vel, r, mass, pairs, delta, ts.dt)
            T = T + ts.dt * q / C  # eq. 14
            t_now = step * ts.dt
            if not np.all(np.isfinite(T)) or T.min() < self.low - tol or T.max() > self.high + tol:
                raise RunError(f"reference engine: temperature left [{self.low:.6g}, {self.high:.6g}] K at t = {t_now:.6g} s "
                               f"(min {T.min():.6g}, max {T.max():.6g}): numerically impossible; reduce the time step")
            hot = T > peak
            peak[hot], t_peak[hot] = T[hot], t_now
            newly = np.isnan(t_fused) & (T >= s.material.sintering_temperature)
            t_fused[newly] = t_now
            if step % ts.steps_per_output == 0:
                ledger.append(self._row(t_now, T, acc))
                if dump:
                    self._dump(dump, step, xyz, T, r)
        if dump:
            dump.close()
        wall = time.perf_counter() - t_wall
        pd.DataFrame(ledger, columns=LEDGER_COLUMNS).to_csv(case / "ledger.csv", index=False)
        pd.DataFrame({
            "id": np.arange(1, n + 1), "x_m": xyz[:, 0], "y_m": xyz[:, 1], "z_m": xyz[:, 2], "radius_m": r,
            "exposed_area_m2": area, "final_temperature_K": T, "peak_temperature_K": peak, "time_of_peak_s": t_peak,
            "time_fused_s": t_fused,
        }).to_csv(case / "particles.csv", index=False, float_format="%.10g")
        return {"wall_time_s": wall, "steps": ts.steps, "timestep_s": ts.dt, "particles": n, "ranks": 1, "rank": 0,
                "engine_version": f"slswf {__version__}"}

    def _row(self, t, T, acc) -> dict:
        m = self.model
        return {"time_s": t, **{k: acc[k] for k in ("laser_absorbed_J", "convection_J", "radiation_J", "plate_J")},
                "stored_J": float(np.sum(m.capacity * (T - m.t_initial))), "max_temperature_K": float(T.max()),
                "mean_temperature_K": float(T.mean()), "laser_transmitted_J": acc["laser_transmitted_J"]}

    def _move(self, xyz, vel, r, mass, pairs, delta, dt):
        """Eq. 2-3 (Hooke spring, viscous normal damping x m*, Coulomb sliding friction), eq. 8 walls,
        gravity, and the explicit update of eq. 14 (positions with the old velocities)."""
        from ..effects import contact_law

        law = {k: float(v) for k, v in contact_law(self.model).items()}
        kn, mu = law["kn"], law["friction"]
        e = law["restitution"]
        f = np.zeros_like(xyz)
        f[:, 2] -= mass * GRAVITY
        if len(pairs):
            i, j = pairs[:, 0], pairs[:, 1]
            d = xyz[i] - xyz[j]
            nrm = d / np.linalg.norm(d, axis=1)[:, None]
            m_eff = mass[i] * mass[j] / (mass[i] + mass[j])
            # damping coefficient c_n giving restitution e for a linear spring
            ln_e = math.log(max(e, 1e-6))
            c_n = 2.0 * (-ln_e) / math.sqrt(ln_e**2 + math.pi**2) * np.sqrt(kn / m_eff)
            dv = vel[i] - vel[j]
            vn = np.sum(dv * nrm, axis=1)
            fn_mag = kn * delta - c_n * m_eff * vn
            fn = fn_mag[:, None] * nrm
            vt = dv - vn[:, None] * nrm
            vt_norm = np.linalg.norm(vt, axis=1)
            ft = np.where(vt_norm[:, None] > 1e-12, -mu * np.abs(fn_mag)[:, None] * vt / np.maximum(vt_norm, 1e-300)[:, None], 0.0)
            np.add.at(f, i, fn + ft)
            np.add.at(f, j, -(fn + ft))
        b = self.model.scene.bed
        for axis, lo, hi in ((0, 0.0, b.length), (1, 0.0, b.width), (2, 0.0, None)):
            beta = np.maximum(r - (xyz[:, axis] - lo), 0.0)  # eq. 8, lower wall
            f[:, axis] += kn * beta
            if hi is not None:
                beta = np.maximum(r - (hi - xyz[:, axis]), 0.0)
                f[:, axis] -= kn * beta
        new_xyz = xyz + vel * dt
        new_vel = vel + f / mass[:, None] * dt
        return new_xyz, new_vel

    @staticmethod
    def _dump(fh, step, xyz, T, r):
        n = len(T)
        fh.write(f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS ff ff ff\n")
        lo, hi = xyz.min(axis=0), xyz.max(axis=0)
        for a in range(3):
            fh.write(f"{lo[a]:.16e} {hi[a]:.16e}\n")
        fh.write("ITEM: ATOMS id type radius x y z temperature\n")
        fh.write("".join(f"{k + 1} 1 {rk:.10g} {x:.10g} {y:.10g} {z:.10g} {t:.10g}\n"
                         for k, ((x, y, z), t, rk) in enumerate(zip(xyz, T, r))))
