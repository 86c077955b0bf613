"""Contact conduction between particles (seed paper eq. 6-7), done by LAMMPS `pair granular ... heat radius`."""
from __future__ import annotations

import numpy as np

from ..deck import fmt
from .base import Effect, Limit, fragment


class Conduction(Effect):
    name = "conduction"
    requires = ("material.conductivity", "material.contact_radius_ratio")
    uses_contacts = True

    def pair_heat(self, model) -> str:
        return f" heat radius {fmt(model.k_contact)}"

    def fragment(self, model) -> str:
        m = model.scene.material
        H = model.contact_conductance
        return fragment(
            "conduction", k_contact=f"{model.k_contact:.6g}", k_solid=f"{m.conductivity:g}",
            chi=f"{m.contact_radius_ratio:g}", h_mean=f"{float(np.mean(H)) if len(H) else 0.0:.4g}",
            contacts=str(len(H)), k_bed=f"{model.effective_conductivity():.3g}",
        )

    def limit(self, model, ctx) -> list[Limit]:
        s = model.sum_conductance()
        on = s > 0
        if not on.any():
            return []
        dt = float(np.min(model.capacity[on] / s[on]))
        return [Limit(self.name, dt, "min_i m_i c_p / sum_j H_ij (explicit Euler, no overshoot)")]
