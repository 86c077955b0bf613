"""Thermal radiation exchange with the chamber from the particles seen from above (seed paper
eq. 10): q_i = eps sigma A_i (T_a^4 - T_i^4)."""
from __future__ import annotations

import numpy as np

from ..core.constants import SIGMA_SB
from ..core.fields import Sourced, Spec
from ..core.text import fragment
from .base import Effect, Law, Limit, OnRank, StepState, thermal_limit

EMISSIVITY = Spec("emissivity of the bed top", ge=0, le=1, presets={"PA12": Sourced(0.92, "[C] pyrometer calibration, PA2200")})


class Radiation(Effect):
    name = "radiation"
    order = 40
    default = True
    doc = "radiation exchange with the chamber from the bed top (eq. 10)"
    fields = {"material.emissivity": EMISSIVITY}
    requires = ("material.emissivity",)
    ledger_term = "radiation_J"
    ledger_loss = True

    def fragment(self, model) -> str:
        return fragment("radiation", emissivity=f"{model.scene.material.emissivity:g}",
                        t_chamber=f"{model.scene.environment.chamber_temperature:g}")

    def coefficient(self, model) -> np.ndarray:
        return model.scene.material.emissivity * SIGMA_SB * model.exposed_area

    def conductance(self, model, ctx) -> np.ndarray:
        """Linearised at the hottest temperature the run can reach: d/dT of eps sigma A T^4."""
        return 4 * self.coefficient(model) * ctx.t_high**3

    def limits(self, model, ctx) -> list[Limit]:
        return thermal_limit(self.name, ctx.capacity, self.conductance(model, ctx),
                             f"min_i m_i c_p / (4 eps sigma A_i T^3), linearised at T = {ctx.t_high:.0f} K")

    def law(self, model) -> Law:
        c = OnRank(self.coefficient(model))
        ta4 = model.scene.environment.chamber_temperature ** 4

        def emitted(ci: np.ndarray, t: np.ndarray) -> np.ndarray:
            t2 = t**2
            return ci * (ta4 - t2 * t2)

        def rate(s: StepState) -> np.ndarray:
            return c.where_nonzero(s.rows, s.temperature, emitted)  # buried particles have A_i = 0

        return rate

    def boundary_temperatures(self, scene) -> list[float]:
        return [scene.environment.chamber_temperature]


EFFECT = Radiation()
