"""Convection to the chamber gas from the particles seen from above (seed paper eq. 10):
q_i = h A_i (T_a - T_i) over each particle's visible projected area A_i."""
from __future__ import annotations

import numpy as np

from ..core.fields import Spec
from ..core.text import fragment
from .base import Effect, Law, Limit, OnRank, StepState, thermal_limit

CONVECTION_COEFFICIENT = Spec("heat transfer coefficient of the bed top to the chamber gas", unit="W/(m2 K)",
                              dimension="htc", ge=0, default=10.0)


class Convection(Effect):
    name = "convection"
    order = 30
    default = True
    doc = "convection to the chamber gas from the bed top (eq. 10)"
    fields = {"environment.convection_coefficient": CONVECTION_COEFFICIENT}
    requires = ("environment.convection_coefficient",)
    ledger_term = "convection_J"
    ledger_loss = True

    def fragment(self, model) -> str:
        e = model.scene.environment
        return fragment("convection", h=f"{e.convection_coefficient:g}", t_chamber=f"{e.chamber_temperature:g}")

    def conductance(self, model, ctx) -> np.ndarray:
        return model.scene.environment.convection_coefficient * model.exposed_area

    def limits(self, model, ctx) -> list[Limit]:
        return thermal_limit(self.name, ctx.capacity, self.conductance(model, ctx), "min_i m_i c_p / (h A_i)")

    def law(self, model) -> Law:
        g = OnRank(model.scene.environment.convection_coefficient * model.exposed_area)
        ta = model.scene.environment.chamber_temperature

        def rate(s: StepState) -> np.ndarray:
            return g.where_nonzero(s.rows, s.temperature, lambda gi, t: gi * (ta - t))  # only particles seen from above

        return rate

    def boundary_temperatures(self, scene) -> list[float]:
        return [scene.environment.chamber_temperature]


EFFECT = Convection()
