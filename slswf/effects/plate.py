"""Conduction to the build plate (seed paper eq. 9), done by LAMMPS `fix wall/gran ... heat radius`."""
from __future__ import annotations

import numpy as np

from ..deck import fmt
from .base import Effect, Limit, StepState, fragment


class Plate(Effect):
    name = "plate"
    requires = ("material.conductivity", "material.contact_radius_ratio")
    ledger_term = "plate_J"
    uses_plate_wall = True

    def wall_heat(self, model) -> str:
        return f" heat radius {fmt(model.k_plate)}"

    def fragment(self, model) -> str:
        return fragment("plate", k_plate=f"{model.k_plate:.6g}", t_plate=f"{model.scene.environment.plate_temperature:g}")

    def limit(self, model, ctx) -> list[Limit]:
        g = model.plate_conductance
        on = g > 0
        if not on.any():
            return []
        return [Limit(self.name, float(np.min(model.capacity[on] / g[on])), "min_i m_i c_p / lambda_cb,i")]

    def ledger_rate(self, model):
        g = model.plate_conductance
        tw = model.scene.environment.plate_temperature

        def rate(s: StepState) -> np.ndarray:
            return g[s.rows] * (tw - s.temperature)

        return rate
