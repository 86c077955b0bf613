"""Engine `reference`: the seed paper's own equations (1)-(14) in vectorised numpy, independent of
LAMMPS and of the effect modules' laws, so that it can check them: grid (cell-list) contact search
(eq. 1, 4), Hooke-damped normal and Coulomb tangential forces (eq. 2-3, 5), wall forces (eq. 8),
contact and wall conduction, convection and radiation (eq. 6-10), the moving Gaussian absorbed
over what each particle sees (eq. 12-13), and the explicit update (eq. 14).

What it shares with the other engines, and why: the bed and its geometry (the ray-cast exposure:
which particle each top-plane pixel sees, and each particle's visible area), the beam's scan (its
position at time t), the calibration of the contact conductance (`Model.k_contact`, `k_plate`:
parameters, not laws), the contact law's parameters of the bed, and the shared records (tracking,
guards, case-folder files). The heat and force laws are written out again here."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import __version__
from ..casefolder import write_json
from ..core.constants import GRAVITY, SIGMA_SB
from ..core.scan import BeamPath
from ..effects import REGISTRY
from ..effects.mechanics import contact_law
from ..model import Model
from ..stability import Timestep
from .base import Final, Segment, surface_absorption_only
from .records import DumpFiles, Guard, Tracker, fused_times, initial_segment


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


TERM = {n: e.ledger_term for n, e in REGISTRY.items()}  # each effect's ledger column, from the registry


class ReferenceEngine:
    name = "reference"
    supports = frozenset({"conduction", "laser", "convection", "radiation", "plate", "mechanics"})
    rank, ranks = 0, 1
    balance_tolerance = 1e-6  # the same: round-off
    checkpoints = False  # a numpy loop of seconds: a rerun starts again

    def __init__(self, model: Model, ts: Timestep):
        self.model, self.ts = model, ts
        self.tracker = Tracker(model)
        self.guard = Guard(model, ts.dt)

    @classmethod
    def refuse_scene(cls, scene) -> None:
        surface_absorption_only(cls.name, scene)

    @classmethod
    def refuse(cls, model: Model) -> None:
        pass

    def version(self) -> str:
        return f"slswf {__version__}"

    def barrier(self) -> None:
        pass

    def agree(self, ok: bool) -> bool:
        return ok

    def start(self, folder: Path) -> Segment:
        m, s, ts = self.model, self.model.scene, self.ts
        self.folder = Path(folder).resolve()
        self.eff = set(s.effects.enabled)
        self.xyz = m.bed.xyz.copy()
        self.T = m.t_initial.copy()
        self.vel = np.zeros_like(self.xyz) if m.initial_velocity is None else np.asarray(m.initial_velocity, float).copy()
        self.pairs, self.delta = cell_list_pairs(self.xyz, m.bed.radius)
        self.path = BeamPath(s.laser)
        own = m.owner
        self.lit = own >= 0
        self.own_lit = own[self.lit]
        self.xc, self.yc = m.grid.xc, m.grid.yc
        write_json(self.folder / "reference.json", {"engine": self.name, "equations": "seed paper (1)-(14)", "dt_s": ts.dt,
                                                     "steps": ts.steps, "k_contact": m.k_contact, "k_plate": m.k_plate,
                                                     "contacts": int(len(self.pairs))})
        self.track = self.tracker.initial(self.T)
        self.energy = dict.fromkeys((TERM[n] for n in ("laser", "convection", "radiation", "plate")), 0.0)
        self.per_particle = {t: np.zeros(m.bed.n) for t in self.energy}
        self.active = {TERM[n] for n in self.eff if TERM.get(n)}
        self.transmitted = self.reflected = self.outside = 0.0
        self.step = 0
        self.dump = DumpFiles(self.folder, m, self.ts)
        self.dump.write(0, np.arange(1, m.bed.n + 1), m.bed.radius, self.xyz, self.T)
        return initial_segment(m)

    def _beam(self, t0: float, t1: float, t_mid: float) -> np.ndarray:
        """Eq. 12-13: A x q0(r) = A 2P/(pi r_l^2) exp(-2 r^2/r_l^2) summed over each particle's pixels
        (W, mean over the step: a step the beam is on for only part of counts that part)."""
        s = self.model.scene
        n = self.model.bed.n
        self.transmitted_rate = self.reflected_rate = self.outside_rate = 0.0
        parts = self.path.pieces(t0, t1, t_mid)
        if not parts or s.laser.power == 0.0:
            return np.zeros(n)
        w2 = s.laser.radius**2
        h = self.model.grid.h
        per_pixel = 0.0
        for on, t in parts:  # one, but for a step across a jump shorter than the step
            bx, by = self.path.position(t)
            flux = 2.0 * s.laser.power / (math.pi * w2) * np.outer(np.exp(-2.0 * (self.xc - bx) ** 2 / w2), np.exp(-2.0 * (self.yc - by) ** 2 / w2))
            per_pixel = per_pixel + flux * h * h * on
        on = sum(f for f, _ in parts)
        self.transmitted_rate = float(per_pixel[~self.lit].sum())
        self.reflected_rate = (1.0 - s.material.absorptivity) * float(per_pixel[self.lit].sum())  # what the particles do not take in
        self.outside_rate = max(s.laser.power * on - float(per_pixel.sum()), 0.0)  # beyond the bed's edges
        return s.material.absorptivity * np.bincount(self.own_lit, weights=per_pixel[self.lit], minlength=n)

    def advance(self, steps: int) -> Segment:
        m, s, ts = self.model, self.model.scene, self.ts
        eff, env, r, C = self.eff, s.environment, m.bed.radius, m.capacity
        area = m.exposed_area
        for _ in range(steps):
            self.step += 1
            step = self.step
            if "mechanics" in eff and step > 1:
                self.pairs, self.delta = cell_list_pairs(self.xyz, r)
            T, xyz = self.T, self.xyz
            q = np.zeros(m.bed.n)
            if "conduction" in eff and len(self.pairs):  # eq. 6-7
                i, j = self.pairs[:, 0], self.pairs[:, 1]
                a = np.sqrt(self.delta * r[i] * r[j] / (r[i] + r[j]))
                qij = 2.0 * m.k_contact * a * (T[j] - T[i])
                np.add.at(q, i, qij)
                np.add.at(q, j, -qij)
            if "plate" in eff:  # eq. 9
                dw = np.maximum(r - xyz[:, 2], 0.0)
                qp = 2.0 * m.k_plate * np.sqrt(dw * r) * (env.plate_temperature - T)
                q += qp
                self.energy[TERM["plate"]] += qp.sum() * ts.dt
                self.per_particle[TERM["plate"]] += qp * ts.dt
            if "convection" in eff:  # eq. 10
                qc = env.convection_coefficient * area * (env.chamber_temperature - T)
                q += qc
                self.energy[TERM["convection"]] += qc.sum() * ts.dt
                self.per_particle[TERM["convection"]] += qc * ts.dt
            if "radiation" in eff:
                qr = s.material.emissivity * SIGMA_SB * area * (env.chamber_temperature**4 - T**4)
                q += qr
                self.energy[TERM["radiation"]] += qr.sum() * ts.dt
                self.per_particle[TERM["radiation"]] += qr * ts.dt
            if "laser" in eff:  # eq. 12-13
                ql = self._beam((step - 1) * ts.dt, step * ts.dt, (step - 0.5) * ts.dt)
                q += ql
                self.energy[TERM["laser"]] += ql.sum() * ts.dt
                self.per_particle[TERM["laser"]] += ql * ts.dt
                self.transmitted += self.transmitted_rate * ts.dt
                self.reflected += self.reflected_rate * ts.dt
                self.outside += self.outside_rate * ts.dt
            if "mechanics" in eff:
                self.xyz, self.vel = self._move(xyz, self.vel, r, m.bed.mass, self.pairs, self.delta, ts.dt)
            self.T = T + ts.dt * q / C  # eq. 14
            t_now = step * ts.dt
            self.guard.check(self.T, t_now)
            tr = self.track
            self.tracker.observe(self.T, t_now, tr["tpeak"], tr["tpeak_time"], tr["tfused"])
        self.dump.write(self.step, np.arange(1, m.bed.n + 1), r, self.xyz, self.T)
        return Segment(time=self.step * ts.dt, energies=dict(self.energy), stored=float(np.sum(C * (self.T - m.t_initial))),
                       t_max=float(self.T.max()), t_mean=float(self.T.mean()), side={"laser_transmitted_J": self.transmitted, "laser_reflected_J": self.reflected,
                                                                                  "laser_outside_J": self.outside})

    def finish(self) -> Final:
        tr = self.track
        return Final(xyz=self.xyz, temperature=self.T, peak=tr["tpeak"], time_of_peak=tr["tpeak_time"],
                     time_fused=fused_times(tr["tfused"]), energies={t: v for t, v in self.per_particle.items() if t in self.active})

    def close(self) -> None:
        if getattr(self, "dump", None):
            self.dump.close()
            self.dump = None

    def _move(self, xyz, vel, r, mass, pairs, delta, dt):
        """Eq. 2-3 (Hooke spring, viscous normal damping x m*, Coulomb sliding friction), eq. 8 walls,
        gravity, and the explicit update of eq. 14 (positions with the old velocities)."""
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
