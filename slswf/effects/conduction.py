"""Contact conduction between particles (seed paper eq. 6-7): H_ij = 2 k a_ij (T_j - T_i). On a frozen
bed slswf's callback applies it over the bed's fixed contact list (`ContactHeat`: one sparse
product per step, no contact forces); on a moving bed LAMMPS does (`pair granular ... heat radius
k`, the contacts as they are). The mapping of the solid conductivity to k is the model's
(`Model.k_contact`, docs/physics.md)."""
from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix

from ..core.errors import SceneError
from ..core.fields import Sourced, Spec
from ..core.text import fmt, fragment
from .base import Effect, Law, Limit, LimitContext, StepState, thermal_limit

CONDUCTIVITY = Spec(
    "solid conductivity, mapped to the contact conductance", unit="W/(m K)", dimension="conductivity", ge=0,
    presets={"PA12": Sourced(0.28, "[C] solid PA12, Yuan et al. 2013 via HSSSimulations.jl; seed paper Table 1")})
CONTACT_RADIUS_RATIO = Spec(
    "mean contact radius / particle radius of the bed's contacts; not given: solved for from powder_conductivity", gt=0, le=1)
POWDER_CONDUCTIVITY = Spec(
    "measured effective conductivity of the loose powder: when contact_radius_ratio is not given, it is solved for so that "
    "the bed's contact network conducts this (steady-state solve)", unit="W/(m K)", dimension="conductivity", gt=0,
    presets={"PA12": Sourced(0.118, "[C] loose PA2200 powder at 170 C (0.092 at 30 C), Yuan et al. 2013 as tabulated in "
                                    "HSSSimulations.jl")})
CONDUCTANCE_FIELDS = {"material.conductivity": CONDUCTIVITY, "material.contact_radius_ratio": CONTACT_RADIUS_RATIO,
                      "material.powder_conductivity": POWDER_CONDUCTIVITY}


def check_conductance_fields(scene) -> None:
    m = scene.material
    if m.contact_radius_ratio is None and m.powder_conductivity is None:
        raise SceneError("material.contact_radius_ratio", "missing: give it, or material.powder_conductivity to solve for it")


class ContactHeat:
    """sum_j H_ij (T_j - T_i) into each of a rank's particles over the frozen bed's contacts, H_ij as
    LAMMPS' `heat radius` gives it (Model.contact_conductance, from the same overlaps). Each rank
    takes the contacts of its own particles whole, its neighbours on other ranks read from its
    ghost copies (newton off for this heat: nothing waits in a ghost for a reverse communication).
    The operator (a sparse matrix of this rank's rows against the particles it can reach, the
    diagonal included) is built when the particles a rank holds change: on a frozen bed once per case."""

    def __init__(self, model):
        self.pairs, self.h, self.n = model.pairs, np.asarray(model.contact_conductance, float), model.bed.n
        self._rows: np.ndarray | None = None
        self._reach: np.ndarray | None = None
        self._op: csr_matrix | None = None
        self._rows_seen = self._reach_seen = None

    def operator(self, rows: np.ndarray, reach: np.ndarray) -> csr_matrix:
        if self._op is not None and rows is self._rows_seen and reach is self._reach_seen:
            return self._op  # the same arrays as the last step's: the same particles
        self._rows_seen, self._reach_seen = rows, reach
        if self._op is not None and np.array_equal(rows, self._rows) and np.array_equal(reach, self._reach):
            return self._op
        nl, na = len(rows), len(reach)
        where = np.full(self.n, -1, dtype=np.int64)
        where[reach[::-1]] = np.arange(na)[::-1]  # a particle's first entry: its own atom before any ghost copy
        local = np.zeros(self.n, dtype=bool)
        local[rows] = True
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        r_parts, c_parts, h_parts = [], [], []
        for a, b in ((i, j), (j, i)):  # each contact, once from each side that this rank owns
            mine = local[a]
            ra, cb = where[a[mine]], where[b[mine]]
            if np.any(cb < 0):
                k = int(np.flatnonzero(cb < 0)[0])
                raise RuntimeError(f"particle {int(b[mine][k]) + 1}, in contact with particle {int(a[mine][k]) + 1} of this "
                                   f"rank, is not within this rank's reach (no ghost copy): the communication cutoff is "
                                   f"too short")
            r_parts.append(ra)
            c_parts.append(cb)
            h_parts.append(self.h[mine])
        r, c, h = np.concatenate(r_parts), np.concatenate(c_parts), np.concatenate(h_parts)
        diag = np.bincount(r, weights=h, minlength=nl)
        self._op = csr_matrix((np.r_[h, -diag], (np.r_[r, np.arange(nl)], np.r_[c, np.arange(nl)])), shape=(nl, na))
        self._rows, self._reach = rows.copy(), reach.copy()
        return self._op

    def __call__(self, s: StepState) -> np.ndarray:
        reach = s.rows if s.reach_rows is None else s.reach_rows
        temp = s.temperature if s.reach_temperature is None else s.reach_temperature
        return self.operator(s.rows, reach) @ temp


class Conduction(Effect):
    name = "conduction"
    order = 10
    default = True
    doc = "contact conduction between particles (eq. 6-7)"
    fields = CONDUCTANCE_FIELDS
    requires = ("material.conductivity",)
    uses_contacts = True

    def check(self, scene) -> None:
        check_conductance_fields(scene)

    def pair_heat(self, model) -> str:
        return "" if model.contacts_in_callback else f" heat radius {fmt(model.k_contact)}"

    def law(self, model) -> Law | None:
        return ContactHeat(model) if model.contacts_in_callback else None

    def fragment(self, model) -> str:
        m = model.scene.material
        H = model.contact_conductance
        return fragment(
            "conduction", k_contact=f"{model.k_contact:.6g}", k_solid=f"{m.conductivity:g}",
            chi=f"{model.contact_radius_ratio:.4g}", h_mean=f"{float(np.mean(H)) if len(H) else 0.0:.4g}",
            contacts=str(len(H)), k_bed=f"{model.effective_conductivity():.3g}",
            how=("Applied every step by slswf's callback (fix slswf) over this fixed contact list." if model.contacts_in_callback
                 else "Applied by LAMMPS pair granular (below) to the contacts as they are."),
        )

    def conductance(self, model, ctx: LimitContext) -> np.ndarray:
        return model.sum_conductance()

    def limits(self, model, ctx: LimitContext) -> list[Limit]:
        return thermal_limit(self.name, ctx.capacity, self.conductance(model, ctx),
                             "min_i m_i c_p / sum_j H_ij (explicit Euler, no overshoot)")


EFFECT = Conduction()
