"""Thermal radiation exchange with the chamber from the particles seen from above (seed paper eq. 10)."""
from __future__ import annotations

import numpy as np

from ..model import SIGMA_SB
from .base import Effect, Limit, StepState, fragment


class Radiation(Effect):
    name = "radiation"
    requires = ("material.emissivity",)
    ledger_term = "radiation_J"

    def fragment(self, model) -> str:
        return fragment("radiation", emissivity=f"{model.scene.material.emissivity:g}", t_chamber=f"{model.scene.environment.chamber_temperature:g}")

    def coefficient(self, model) -> np.ndarray:
        return model.scene.material.emissivity * SIGMA_SB * model.exposed_area

    def limit(self, model, ctx) -> list[Limit]:
        c = self.coefficient(model)
        on = c > 0
        if not on.any():
            return []
        t_hi = ctx["t_high"]
        dt = float(np.min(model.capacity[on] / (4 * c[on] * t_hi**3)))
        return [Limit(self.name, dt, f"min_i m_i c_p / (4 eps sigma A_i T^3), linearised at T = {t_hi:.0f} K")]

    def hook(self, model):
        c = self.coefficient(model)
        ta4 = model.scene.environment.chamber_temperature ** 4

        def rate(s: StepState) -> np.ndarray:
            return c[s.rows] * (ta4 - s.temperature**4)

        return rate
