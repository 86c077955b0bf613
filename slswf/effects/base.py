"""What an effect declares (shared/DESIGN.md principle 2): the scene fields it needs, its LAMMPS
fragment (a template in fixes/), its limit on the time step, its terms in the energy ledger, and,
where LAMMPS cannot express it, a per-step hook run through `fix external`."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np

if TYPE_CHECKING:
    from ..model import Model


@dataclass(frozen=True)
class Limit:
    effect: str
    dt_max: float  # s
    reason: str


@dataclass
class StepState:
    """What a per-step hook sees: local rows (bed indices), temperatures, the heat-flow array to add to."""

    rows: np.ndarray
    temperature: np.ndarray
    heatflow: np.ndarray
    t_mid: float  # midpoint of the step being integrated, s
    dt: float
    extra: dict = field(default_factory=dict)  # side rates (W) a hook reports for the record, not the balance


# A hook returns the heat rate (W) of each local particle this step; the engine adds it to the
# particles' heat flow (for `hook`) and to the effect's term of the energy ledger.
Hook = Callable[[StepState], np.ndarray]


def fragment(name: str, **values: str) -> str:
    """The effect's LAMMPS fragment from fixes/<name>.lmp, filled with validated, formatted values."""
    from ..datafiles import read

    text = read("fixes", f"{name}.lmp")
    return text.format(**values).rstrip() + "\n"


class Effect:
    name: str = ""
    requires: tuple[str, ...] = ()
    ledger_term: str | None = None  # summary.json energy field it fills (losses are positive)
    uses_contacts: bool = False  # needs the granular pair style
    uses_plate_wall: bool = False
    requires_bonds: bool = False  # needs atom_style bpm/sphere

    def limit(self, model: "Model", dt_context: dict) -> list[Limit]:
        return []

    def fragment(self, model: "Model") -> str:
        return ""

    def pair_heat(self, model: "Model") -> str:
        return ""

    def wall_heat(self, model: "Model") -> str:
        return ""

    def hook(self, model: "Model") -> Hook | None:
        """Per-step heat this effect adds through `fix external`; None when LAMMPS does it all."""
        return None

    def ledger_rate(self, model: "Model") -> Hook | None:
        """For terms LAMMPS applies natively: the same rate evaluated for the ledger only."""
        return None
