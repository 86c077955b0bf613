"""Conduction to the build plate (seed paper eq. 9): q_i = lambda_i (T_w - T_i), lambda_i = 2 k a_i. On a
moving bed LAMMPS applies it (`fix wall/gran ... heat radius`) and the law here only feeds the
ledger; on a frozen bed the law applies it (the overlaps the bed was made with) and no wall is
defined."""
from __future__ import annotations

import numpy as np

from ..core.fields import Spec
from ..core.text import fmt, fragment
from .base import Effect, Law, Limit, OnRank, StepState, thermal_limit
from .conduction import CONDUCTANCE_FIELDS, check_conductance_fields

PLATE_TEMPERATURE = Spec("build plate temperature", unit="K", dimension="temperature", gt=0, default=446.15)


class Plate(Effect):
    name = "plate"
    order = 50
    default = True
    doc = "conduction to the build plate (eq. 9)"
    fields = {"environment.plate_temperature": PLATE_TEMPERATURE, **CONDUCTANCE_FIELDS}
    requires = ("material.conductivity",)
    uses_plate_wall = True

    def check(self, scene) -> None:
        check_conductance_fields(scene)
    ledger_term = "plate_J"
    ledger_loss = True
    native_heat = True

    def native(self, model) -> bool:
        return not model.contacts_in_callback

    def wall_heat(self, model) -> str:
        return "" if model.contacts_in_callback else f" heat radius {fmt(model.k_plate)}"

    def fragment(self, model) -> str:
        how = ("Applied every step by slswf's callback (fix slswf) with the bed's overlaps." if model.contacts_in_callback
               else "Applied by LAMMPS fix wall/gran (below).")
        return fragment("plate", k_plate=f"{model.k_plate:.6g}", t_plate=f"{model.scene.environment.plate_temperature:g}", how=how)

    def conductance(self, model, ctx) -> np.ndarray:
        return model.plate_conductance

    def limits(self, model, ctx) -> list[Limit]:
        return thermal_limit(self.name, ctx.capacity, self.conductance(model, ctx), "min_i m_i c_p / lambda_cb,i")

    def law(self, model) -> Law:
        g = OnRank(model.plate_conductance)
        tw = model.scene.environment.plate_temperature
        k, r = model.k_plate, model.bed.radius

        def rate(s: StepState) -> np.ndarray:
            if s.xyz is None:  # a frozen bed: the overlaps the bed was made with (the bottom layer only)
                return g.where_nonzero(s.rows, s.temperature, lambda gi, t: gi * (tw - t))
            rr = r[s.rows]  # moving particles: the wall's current overlaps, as LAMMPS applies them
            return 2.0 * k * np.sqrt(np.maximum(rr - s.xyz[:, 2], 0.0) * rr) * (tw - s.temperature)

        return rate

    def boundary_temperatures(self, scene) -> list[float]:
        return [scene.environment.plate_temperature]


EFFECT = Plate()
