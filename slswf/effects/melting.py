"""Melting: latent heat by an enthalpy formulation, exact in energy.

Each particle carries its specific enthalpy h (J/kg, zero at the melting onset T_on). With c_s the
solid and c_l the liquid specific heat, L the latent heat released linearly over [T_on, T_end]
(dT = T_end - T_on), h(T) is piecewise linear with three slopes:

    T <= T_on:          h = c_s (T - T_on)
    T_on < T < T_end:   h = (c_s + L/dT) (T - T_on)           (melt fraction f = (T - T_on)/dT)
    T >= T_end:         h = c_s dT + L + c_l (T - T_end)

Every step, after all heat is in, h += dt q/m and T = T(h): a step that crosses the whole range
still conserves energy, and there is no overshoot beyond what the enthalpy allows. In LAMMPS the
storage model rewrites the heat flow so that `fix heat/flow` (which integrates with c_s) lands on
T(h). Melting and solidification follow the same curve (no crystallisation hysteresis). The melt
fraction is a function of T, so its peak is f(peak temperature), tracked at every step.

Fused, with melting on: the peak melt fraction reached `material.fused_melt_fraction` (default
1.0, fully molten: viscous sintering of polymer particles needs them liquid; see docs/physics.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import SceneError
from ..core.fields import Sourced, Spec
from ..core.text import fragment
from .base import Effect, StepState

FIELDS = {
    "material.latent_heat": Spec(
        "latent heat of fusion, released linearly over [melting_onset, melting_end]", unit="J/kg", dimension="specific_energy", ge=0,
        presets={"PA12": Sourced(112e3, "[K] 112 +/- 17 J/g for laser-sintering PA12 powder (Degussa/Evonik patent EP 0911142); "
                                        "95-129 kJ/kg across SLS powders")}),
    "material.melting_onset": Spec(
        "start of the melting range (melt fraction 0)", unit="K", dimension="temperature", gt=0,
        presets={"PA12": Sourced(448.15, "[C] 175 C: the PA2200 DSC melt ratio starts there (HSSSimulations.jl, PA2200 material); "
                                          "DSC onsets 171-176 C")}),
    "material.melting_end": Spec(
        "end of the melting range (melt fraction 1)", unit="K", dimension="temperature", gt=0,
        presets={"PA12": Sourced(460.15, "[K] 187 C: DSC melting peaks of PA12 powder end at 186-190 C")}),
    "material.specific_heat_liquid": Spec(
        "specific heat above the melting range; default: material.specific_heat", unit="J/(kg K)", dimension="specific_heat", gt=0,
        presets={"PA12": Sourced(2040.0, "[A] 1.2 x the preset solid value (1700), the ratio of MercuryDPM's polymer melting model; "
                                         "literature melt values 2.3-2.7 kJ/(kg K) [K]")}),
    "material.fused_melt_fraction": Spec(
        "with melting on, a particle is fused once its melt fraction reaches this", gt=0, le=1, default=1.0),
}


@dataclass(frozen=True)
class Enthalpy:
    """The enthalpy curve of one material (per unit mass, zero at the onset)."""

    c_solid: float
    c_liquid: float
    latent: float
    t_on: float
    t_end: float

    @classmethod
    def of(cls, material) -> "Enthalpy":
        cl = material.specific_heat_liquid if material.specific_heat_liquid is not None else material.specific_heat
        return cls(material.specific_heat, cl, material.latent_heat, material.melting_onset, material.melting_end)

    @property
    def c_range(self) -> float:
        return self.c_solid + self.latent / (self.t_end - self.t_on)

    @property
    def h_end(self) -> float:
        return self.c_range * (self.t_end - self.t_on)

    def h(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        return np.where(t <= self.t_on, self.c_solid * (t - self.t_on),
                        np.where(t < self.t_end, self.c_range * (t - self.t_on), self.h_end + self.c_liquid * (t - self.t_end)))

    def temperature(self, h: np.ndarray) -> np.ndarray:
        h = np.asarray(h, float)
        return np.where(h <= 0.0, self.t_on + h / self.c_solid,
                        np.where(h < self.h_end, self.t_on + h / self.c_range, self.t_end + (h - self.h_end) / self.c_liquid))

    def melt_fraction(self, t: np.ndarray) -> np.ndarray:
        return np.clip((np.asarray(t, float) - self.t_on) / (self.t_end - self.t_on), 0.0, 1.0)


class EnthalpyStorage:
    """The storage model of one run: enthalpy per particle in the per-atom property d_enthalpy."""

    def __init__(self, model):
        self.curve = Enthalpy.of(model.scene.material)
        self.cp_engine = model.scene.material.specific_heat  # what fix heat/flow integrates with
        self.mass = model.bed.mass
        self.h0 = self.curve.h(model.t_initial)

    def initial(self, rows: np.ndarray, temperature: np.ndarray) -> dict[str, np.ndarray]:
        return {"enthalpy": self.curve.h(temperature)}

    def step(self, s: StepState) -> None:
        m = s.mass if s.mass is not None else self.mass[s.rows]
        h = s.props["enthalpy"]
        h += s.dt * s.heatflow / m
        s.heatflow[:] = m * self.cp_engine * (self.curve.temperature(h) - s.temperature) / s.dt

    def stored(self, s: StepState) -> np.ndarray:
        m = s.mass if s.mass is not None else self.mass[s.rows]
        return m * (s.props["enthalpy"] - self.h0[s.rows])


class Melting(Effect):
    name = "melting"
    order = 80
    default = False
    doc = "latent heat of fusion by an enthalpy model; fused = melt fraction reached"
    fields = FIELDS
    requires = ("material.latent_heat", "material.melting_onset", "material.melting_end")
    properties = ("enthalpy",)

    def check(self, scene) -> None:
        m = scene.material
        if not m.melting_end > m.melting_onset:
            raise SceneError("material.melting_end", f"must be above material.melting_onset ({m.melting_end:g} K <= {m.melting_onset:g} K)")

    def fragment(self, model) -> str:
        c = Enthalpy.of(model.scene.material)
        return fragment("melting", latent=f"{c.latent:g}", t_on=f"{c.t_on:g}", t_end=f"{c.t_end:g}", c_solid=f"{c.c_solid:g}",
                        c_liquid=f"{c.c_liquid:g}", f_fused=f"{model.scene.material.fused_melt_fraction:g}")

    def storage(self, model) -> EnthalpyStorage:
        return EnthalpyStorage(model)

    def capacity(self, model) -> np.ndarray:
        c = Enthalpy.of(model.scene.material)
        return model.bed.mass * min(c.c_solid, c.c_liquid)

    def fusion_temperature(self, scene) -> float:
        m = scene.material
        return m.melting_onset + m.fused_melt_fraction * (m.melting_end - m.melting_onset)

    # outputs
    def particle_columns(self, case) -> dict[str, np.ndarray]:
        return {"peak_melt_fraction": Enthalpy.of(case.scene.material).melt_fraction(case.particles["peak_temperature_K"])}

    def timeseries_columns(self) -> tuple[str, ...]:
        return ("molten_particles",)

    def frame_fields(self, case, frame) -> dict[str, np.ndarray]:
        return {"melt_fraction": Enthalpy.of(case.scene.material).melt_fraction(frame.temperature)}

    def frame_columns(self, case, frame) -> dict[str, float]:
        """Particles whose melt fraction is at least the fused one now (-1 where the folder holds
        neither a melt record nor a full frame of that output)."""
        if frame is None:
            return {"molten_particles": -1}
        return {"molten_particles": int((frame.temperature >= self.fusion_temperature(case.scene)).sum())}

    def table_columns(self) -> dict[str, tuple[str, ...]]:
        return {"fully_molten_particles": ("melt", "fully_molten_particles"), "max_melt_fraction": ("melt", "max_melt_fraction")}

    def summary(self, case) -> dict:
        c = Enthalpy.of(case.scene.material)
        f_peak = c.melt_fraction(case.particles["peak_temperature_K"].to_numpy())
        f_end = c.melt_fraction(case.particles["final_temperature_K"].to_numpy())
        r = case.particles["radius_m"].to_numpy()
        mass = case.scene.material.density * 4.0 / 3.0 * np.pi * r**3
        return {"melt": {"fully_molten_particles": int((f_peak >= 1.0).sum()),
                         "partly_molten_particles": int(((f_peak > 0.0) & (f_peak < 1.0)).sum()),
                         "max_melt_fraction": float(f_peak.max()) if len(f_peak) else 0.0},
                "energy": {"latent_J": float(np.sum(mass * c.latent * f_end))}}


EFFECT = Melting()
