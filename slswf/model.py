"""Derived per-particle physics of a (scene, bed): heat capacities, contact and plate conductances
(the mapping of the solid conductivity to the contacts the bed has), what the beam sees, and the
enabled effects. Pure numpy, shared by the deck writer, the stability module and the engines."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from . import effects as effect_registry
from .bed import BedData
from .core.errors import SceneError
from .core.geometry import Grid, kept, ray_cast, read_only
from .core.network import slab_conductivity
from .scene import Scene


BEAM_PIXELS = 4  # at least this many pixels per beam radius, or the beam's energy is not resolved


def exposure_grid(scene: Scene, r_min: float) -> Grid:
    """The top-plane pixels of the ray casting: 10 per radius of the smallest particle and, with the
    laser on, of the beam (a beam narrower than a pixel would hit one pixel centre or none, and
    the energy it deposits would be wrong). Refused when the bed is too large to resolve the beam."""
    beam = scene.laser.radius if scene.effects.laser else None
    grid = Grid.for_bed(scene.bed.length, scene.bed.width, min(r_min, beam) if beam else r_min)
    if beam and grid.h > beam / BEAM_PIXELS:
        raise SceneError("laser.radius", f"{beam:g} m is too narrow for a {scene.bed.length:g} x {scene.bed.width:g} m bed: "
                                         f"its pixels would be {grid.h:.3g} m (at most {Grid.MAX_PIXELS} of them); "
                                         f"widen the beam or shrink the bed")
    return grid


@dataclass
class Model:
    scene: Scene
    bed: BedData
    initial_temperature: np.ndarray | None = None  # per particle (K); default: the bed's preheat
    initial_velocity: np.ndarray | None = None  # (N, 3) m/s; default: at rest (tests of the mechanics)
    timing: dict = field(default_factory=dict)  # wall seconds of the stages before the run (summary.json timing)

    @cached_property
    def t_initial(self) -> np.ndarray:
        if self.initial_temperature is None:
            return np.full(self.bed.n, self.scene.bed.temperature)
        t = np.asarray(self.initial_temperature, float)
        if t.shape != (self.bed.n,) or not np.all(np.isfinite(t)) or t.min() <= 0:
            raise ValueError("initial_temperature must be one finite positive value per particle")
        return t

    @cached_property
    def effects(self) -> list[effect_registry.Effect]:
        """The enabled effects, in registry order."""
        return effect_registry.enabled(self.scene)

    @property
    def frozen(self) -> bool:
        """No enabled effect moves the particles: neighbour lists are built once, no atom changes
        rank, and LAMMPS' per-atom arrays stay where they are within a run."""
        return not any(e.moves_atoms for e in self.effects)

    @property
    def contacts_in_callback(self) -> bool:
        """On a frozen bed (numerics.frozen_contacts = "slswf", the default) slswf's per-step callback
        conducts heat over the bed's fixed contacts and to the plate; LAMMPS then computes no contact
        forces (pair zero keeps the ghost atoms, no plate wall)."""
        return self.frozen and self.scene.numerics.frozen_contacts == "slswf"

    @property
    def atom_style(self) -> str:
        styles = {e.atom_style for e in self.effects if e.atom_style}
        if len(styles) > 1:
            raise ValueError(f"effects need different atom styles: {sorted(styles)}")
        return styles.pop() if styles else "sphere"

    @cached_property
    def capacity(self) -> np.ndarray:
        """C_i = m_i c_p (J/K)."""
        return self.bed.mass * self.scene.material.specific_heat

    @cached_property
    def min_capacity(self) -> np.ndarray:
        """The smallest heat capacity (J/K) of each particle over the enabled effects (m c_p unless
        an effect, e.g. a melt with a lower c_p, can give less): what the limits and guards use."""
        cap = self.capacity
        for e in self.effects:
            c = e.capacity(self)
            if c is not None:
                cap = np.minimum(cap, c)
        return cap

    @cached_property
    def _contacts(self):
        return self.bed.contacts()

    @property
    def pairs(self) -> np.ndarray:
        return self._contacts[0]

    @cached_property
    def contact_radius_lammps(self) -> np.ndarray:
        """a_ij = sqrt(delta R*) as LAMMPS computes it for a Hooke contact."""
        pairs, delta = self._contacts
        ri, rj = self.bed.radius[pairs[:, 0]], self.bed.radius[pairs[:, 1]]
        return np.sqrt(delta * ri * rj / (ri + rj))

    def _k_contact(self, chi: float) -> float:
        """The conductivity given to `heat radius` so that the mean contact radius is chi R.

        LAMMPS conducts H = 2 k a with a = sqrt(delta R*) from the bed's overlaps, which depend on
        the numerical pour stiffness. We keep each contact's relative a but scale the mean to
        chi x R (R = 2R*, the particle radius for equal spheres): k = k_s chi mean(2R*)/mean(a).
        """
        m = self.scene.material
        a = self.contact_radius_lammps
        if len(a) == 0 or m.conductivity is None:
            return 0.0
        pairs = self.pairs
        ri, rj = self.bed.radius[pairs[:, 0]], self.bed.radius[pairs[:, 1]]
        target = chi * float(np.mean(2 * ri * rj / (ri + rj)))
        return m.conductivity * target / float(np.mean(a))

    def network_conductivity(self, chi: float | None = None) -> float:
        """The bed's effective conductivity (W/(m K)) from a steady-state solve on its contact
        network, heat flowing vertically between planes at 20 % and 80 % of the way from the lowest
        particle centre to the surface (the mean centre height of the particles seen from above)."""
        chi = self.contact_radius_ratio if chi is None else chi
        z = self.bed.xyz[:, 2]
        z0 = float(z.min())
        h_top = float(self.bed.info.get("stats", {}).get("surface_height_m", z.max()))
        H = 2.0 * self._k_contact(chi) * self.contact_radius_lammps
        return slab_conductivity(z, self.pairs, H, self.scene.bed.length * self.scene.bed.width,
                                 z0 + 0.2 * (h_top - z0), z0 + 0.8 * (h_top - z0))

    @cached_property
    def contact_radius_ratio(self) -> float:
        """chi: the scene's, or, when the scene gives material.powder_conductivity instead, the one
        that makes this bed's network conductivity equal it (the network is linear in chi)."""
        m = self.scene.material
        if m.contact_radius_ratio is not None:
            return m.contact_radius_ratio
        if m.powder_conductivity is None or m.conductivity is None:
            return 0.0
        per_unit = self.network_conductivity(1.0)
        if per_unit <= 0:
            raise SceneError("material.powder_conductivity", "the bed's contacts do not connect its bottom to its top: "
                                                             "nothing to calibrate; give material.contact_radius_ratio")
        chi = m.powder_conductivity / per_unit
        if chi > 1.0:
            raise SceneError("material.powder_conductivity", f"{m.powder_conductivity:g} W/(m K) needs a mean contact radius of "
                                                             f"{chi:.2f} particle radii on this bed (above 1); its network reaches "
                                                             f"{per_unit:.3g} W/(m K) at most")
        return chi

    @cached_property
    def calibration(self) -> dict:
        """How the contact conductance was set (summary.json `bed`)."""
        m = self.scene.material
        return {"contact_radius_ratio": self.contact_radius_ratio,
                "contact_radius_ratio_from": "scene" if m.contact_radius_ratio is not None else "material.powder_conductivity",
                "powder_conductivity_W_mK": m.powder_conductivity, "network_conductivity_W_mK": self.network_conductivity()}

    @cached_property
    def k_contact(self) -> float:
        return self._k_contact(self.contact_radius_ratio)

    @cached_property
    def contact_conductance(self) -> np.ndarray:
        """H_ij (W/K) per contact, as LAMMPS will apply it."""
        return 2.0 * self.k_contact * self.contact_radius_lammps

    @cached_property
    def plate_contact_radius(self) -> np.ndarray:
        """a_i = sqrt(delta_w R_i) for particles touching the plate (0 elsewhere)."""
        return np.sqrt(self.bed.plate_overlaps() * self.bed.radius)

    @cached_property
    def k_plate(self) -> float:
        m = self.scene.material
        a = self.plate_contact_radius
        on = a > 0
        if not on.any() or m.conductivity is None:
            return 0.0
        return m.conductivity * self.contact_radius_ratio * float(np.mean(self.bed.radius[on])) / float(np.mean(a[on]))

    @cached_property
    def plate_conductance(self) -> np.ndarray:
        return 2.0 * self.k_plate * self.plate_contact_radius

    @cached_property
    def grid(self) -> Grid:
        return exposure_grid(self.scene, float(self.bed.radius.min()))

    @cached_property
    def owner(self) -> np.ndarray:
        """Which particle each top-plane pixel sees (-1: the plate); read-only, shared by the models
        of one process on the same bed and grid (a sweep's cases: it was most of a Table 1 case's
        preparation, 0.17 of 0.25 s)."""
        return kept("ray_cast", self.grid, self.bed.xyz, self.bed.radius, lambda: read_only(ray_cast(self.grid, self.bed.xyz, self.bed.radius)))

    @cached_property
    def exposed_area(self) -> np.ndarray:
        """Projected area of each particle that is visible from above (m2); sums to the bed top."""
        o = self.owner.ravel()
        counts = np.bincount(o[o >= 0], minlength=self.bed.n)
        return counts * self.grid.h**2

    def sum_conductance(self) -> np.ndarray:
        """Sum over contacts of H_ij for each particle (W/K)."""
        out = np.zeros(self.bed.n)
        H = self.contact_conductance
        np.add.at(out, self.pairs[:, 0], H)
        np.add.at(out, self.pairs[:, 1], H)
        return out

    def effective_conductivity(self) -> float:
        """Mean-field bed conductivity phi Z H/(2 pi R) from the contact network (W/(m K))."""
        st = self.bed.info.get("stats", {})
        if not len(self.pairs) or "packing_fraction" not in st:
            return 0.0
        z = 2.0 * len(self.pairs) / self.bed.n
        return st["packing_fraction"] * z * float(np.mean(self.contact_conductance)) / (2 * math.pi * float(np.mean(self.bed.radius)))
