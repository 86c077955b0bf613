"""Sintering bonds (seed paper section 2.5). LAMMPS' `fix bond/create` cannot test temperatures,
forces or speeds, so slswf checks the paper's three criteria itself between run segments and
creates BPM bonds (`create_bonds single/bond`); documented in fixes/sintering.lmp."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..core.fields import Spec
from ..core.text import fmt, fragment
from .base import Effect, EngineAccess, Limit, fusion_temperature_of
from .mechanics import CONTACT_TIME_FRACTION, contact_law

BONDS = "bonds.csv"
TABLE = {
    # [A]: the paper gives no values; pour contacts carry ~1e-8 N
    "critical_force": Spec("bond only if the elastic normal contact force is at most this", unit="N", dimension="force", gt=0, default=1e-6),
    "critical_speed": Spec("and both particles are at most this fast", unit="m/s", dimension="speed", gt=0, default=1e-2),
    "bond_stiffness": Spec("bond spring; default: the contact stiffness kn", unit="N/m", dimension="stiffness", gt=0),
}


def bond_stiffness(model) -> float:
    s = model.scene.sintering
    return s.bond_stiffness if s.bond_stiffness is not None else float(contact_law(model)["kn"])


def new_bonds(model, xyz: np.ndarray, vel: np.ndarray, temp: np.ndarray, existing: set[tuple[int, int]]) -> list[tuple[int, int]]:
    """Pairs (i < j, 0-based) in contact that meet the paper's three criteria and have no bond yet.
    "Hot enough" is fused: the sintering temperature, or with melting the melt fraction reached."""
    s, ts = model.scene.sintering, fusion_temperature_of(model.effects, model.scene)
    hot = np.flatnonzero(temp >= ts)
    if len(hot) < 2:
        return []
    r = model.bed.radius
    tree = cKDTree(xyz[hot])
    cand = tree.query_pairs(2 * float(r.max()), output_type="ndarray")
    if not len(cand):
        return []
    i, j = hot[cand[:, 0]], hot[cand[:, 1]]
    d = np.linalg.norm(xyz[i] - xyz[j], axis=1)
    delta = r[i] + r[j] - d
    kn = float(contact_law(model)["kn"])
    fn = kn * np.maximum(delta, 0.0)  # the elastic normal force of eq. 2
    speed = np.linalg.norm(vel, axis=1)
    ok = (delta > 0) & (fn <= s.critical_force) & (speed[i] <= s.critical_speed) & (speed[j] <= s.critical_speed)
    out = []
    for a, b in zip(np.minimum(i, j)[ok], np.maximum(i, j)[ok]):
        key = (int(a), int(b))
        if key not in existing:
            out.append(key)
    return out


class Bonding:
    """The bonds of one run: tested and created after every segment, written to bonds.csv."""

    def __init__(self, model):
        self.model = model
        self.bonds: list[tuple[int, int, float]] = []  # (id_i, id_j, time formed)
        self._bonded: set[tuple[int, int]] = set()

    def __call__(self, engine: EngineAccess, t: float) -> None:
        """Every rank: the same gathered data, the same commands."""
        xyz, vel = engine.gather("x", 3), engine.gather("v", 3)
        pairs = new_bonds(self.model, xyz, vel, engine.gather("temperature"), self._bonded)
        for n, (i, j) in enumerate(pairs):
            special = "yes" if n == len(pairs) - 1 else "no"  # rebuild the special lists once
            engine.command(f"create_bonds single/bond 1 {i + 1} {j + 1} special {special}")
            self._bonded.add((i, j))
            self.bonds.append((i + 1, j + 1, t))

    def state(self) -> list:
        return [list(b) for b in self.bonds]

    def restore(self, engine: EngineAccess, state: list) -> None:
        """The bonds themselves are in the engine's restart; these are their records."""
        self.bonds = [(int(i), int(j), float(t)) for i, j, t in state]
        self._bonded = {(i - 1, j - 1) for i, j, _ in self.bonds}

    def write(self, folder: Path) -> None:
        pd.DataFrame(self.bonds, columns=["id_i", "id_j", "time_s"]).to_csv(Path(folder) / BONDS, index=False)


def read_bonds(folder: Path) -> pd.DataFrame | None:
    path = Path(folder) / BONDS
    return pd.read_csv(path) if path.exists() else None


def clusters(n: int, bonds: pd.DataFrame) -> np.ndarray:
    """Cluster label per particle from the bonds (connected components), -1 if unbonded."""
    i, j = bonds["id_i"].to_numpy() - 1, bonds["id_j"].to_numpy() - 1
    g = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    bonded = np.zeros(n, bool)
    bonded[i] = bonded[j] = True
    return np.where(bonded, labels, -1)


class Sintering(Effect):
    name = "sintering"
    order = 70
    default = False
    doc = "bonds between hot, slow, lightly loaded particles in contact (section 2.5)"
    tables = {"sintering": TABLE}
    atom_style = "bpm/sphere"
    ghost_velocities = True  # bond_style bpm/rotational refuses to run without them, on a frozen bed too
    outputs = (BONDS,)

    def fragment(self, model) -> str:
        s = model.scene.sintering
        kb = bond_stiffness(model)
        m_eff = float(model.bed.mass.mean()) / 2
        r = float(model.bed.radius.mean())
        return fragment("sintering", t_sinter=f"{fusion_temperature_of(model.effects, model.scene):g}", f_crit=f"{s.critical_force:g}", v_crit=f"{s.critical_speed:g}",
                        kb=fmt(kb), kbend=fmt(kb * r * r), gamma=fmt(2 * 0.3 * math.sqrt(m_eff * kb)))

    def limits(self, model, ctx) -> list[Limit]:
        kb = bond_stiffness(model)
        t_c = math.pi * math.sqrt(float(model.bed.mass.min()) / 2 / kb)
        return [Limit(self.name, CONTACT_TIME_FRACTION * t_c, f"t_c/20 of the bond spring, t_c = {t_c:.3g} s")]

    def between_segments(self, model) -> Bonding:
        return Bonding(model)

    def draw_fused_region(self, case, ax) -> str:
        """The bonds as lines between particle centres, coloured by cluster."""
        from matplotlib.collections import LineCollection  # deferred on purpose: only when a figure is drawn

        bonds = read_bonds(case.folder)
        if bonds is None or not len(bonds):
            return ""
        labels = clusters(len(case.particles), bonds)
        xyz = case.xyz * 1e3  # mm, the figure's unit
        i, j = bonds["id_i"].to_numpy() - 1, bonds["id_j"].to_numpy() - 1
        ax.add_collection(LineCollection(np.stack([xyz[i, :2], xyz[j, :2]], axis=1), array=labels[i].astype(float),
                                         cmap="tab20", linewidths=0.8))
        return f"{len(bonds)} bonds in {len(np.unique(labels[labels >= 0]))} clusters (lines)"

    def summary(self, case) -> dict:
        b = read_bonds(case.folder)
        if b is None:
            return {}
        labels = clusters(len(case.particles), b)
        sizes = np.bincount(labels[labels >= 0]) if (labels >= 0).any() else np.zeros(0, int)
        sizes = sizes[sizes > 0]
        bonded = labels >= 0
        fused = case.fused_mask()
        return {"sintering": {"bonds": int(len(b)), "bonded_particles": int(bonded.sum()), "clusters": int(len(sizes)),
                              "largest_cluster": int(sizes.max()) if len(sizes) else 0,
                              "bonded_not_fused": int((bonded & ~fused).sum()),
                              "fused_in_clusters": float((bonded & fused).sum() / max(fused.sum(), 1))}}


EFFECT = Sintering()
