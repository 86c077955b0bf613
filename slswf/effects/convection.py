"""Convection to the chamber gas from the particles seen from above (seed paper eq. 10)."""
from __future__ import annotations

import numpy as np

from .base import Effect, Limit, StepState, fragment


class Convection(Effect):
    name = "convection"
    requires = ("environment.convection_coefficient",)
    ledger_term = "convection_J"

    def fragment(self, model) -> str:
        e = model.scene.environment
        return fragment("convection", h=f"{e.convection_coefficient:g}", t_chamber=f"{e.chamber_temperature:g}")

    def conductance(self, model) -> np.ndarray:
        return model.scene.environment.convection_coefficient * model.exposed_area

    def limit(self, model, ctx) -> list[Limit]:
        g = self.conductance(model)
        on = g > 0
        if not on.any():
            return []
        return [Limit(self.name, float(np.min(model.capacity[on] / g[on])), "min_i m_i c_p / (h A_i)")]

    def hook(self, model):
        g = self.conductance(model)
        ta = model.scene.environment.chamber_temperature

        def rate(s: StepState) -> np.ndarray:
            return g[s.rows] * (ta - s.temperature)

        return rate
