"""Sintering bonds (seed paper section 2.5). LAMMPS' `fix bond/create` cannot test temperatures,
forces or speeds, so slswf checks the paper's three criteria itself between run segments and
creates BPM bonds (`create_bonds single/bond`); documented in fixes/sintering.lmp."""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from ..deck import fmt
from .base import Effect, Limit, fragment
from .mechanics import CONTACT_TIME_FRACTION, contact_law


def bond_stiffness(model) -> float:
    s = model.scene.sintering
    return s.bond_stiffness if s.bond_stiffness is not None else float(contact_law(model)["kn"])


class Sintering(Effect):
    name = "sintering"
    requires_bonds = True

    def fragment(self, model) -> str:
        s, m = model.scene.sintering, model.scene.material
        kb = bond_stiffness(model)
        r = float(model.bed.radius.mean())
        m_eff = float(model.bed.mass.mean()) / 2
        return fragment("sintering", t_sinter=f"{m.sintering_temperature:g}", f_crit=f"{s.critical_force:g}", v_crit=f"{s.critical_speed:g}",
                        kb=fmt(kb), kbend=fmt(kb * r * r), gamma=fmt(2 * 0.3 * math.sqrt(m_eff * kb)))

    def limit(self, model, ctx) -> list[Limit]:
        kb = bond_stiffness(model)
        t_c = math.pi * math.sqrt(float(model.bed.mass.min()) / 2 / kb)
        return [Limit(self.name, CONTACT_TIME_FRACTION * t_c, f"t_c/20 of the bond spring, t_c = {t_c:.3g} s")]


def new_bonds(model, xyz: np.ndarray, vel: np.ndarray, temp: np.ndarray, existing: set[tuple[int, int]]) -> list[tuple[int, int]]:
    """Pairs (i < j, 0-based) in contact that meet the paper's three criteria and have no bond yet."""
    s, ts = model.scene.sintering, model.scene.material.sintering_temperature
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
